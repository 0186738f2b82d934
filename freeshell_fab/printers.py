"""One path from a job to every printer: the destination interface, what it reports, and the one
place that writes the command finishing a stopped job.

A :class:`Printer` takes the plates of a job. :class:`SerialPrinter` streams them over a serial
port (:func:`~freeshell_fab.printer.stream_gcode`, one after the other);
:class:`~freeshell_fab.network.Fleet` uploads them to network printers (each kind a client in
:mod:`freeshell_fab.network`), one printer or several. Each has:

=====================================  =====================================================
``label``, ``baud``                    what is shown (never a credential); the serial speed
                                       (bit/s), None for a network printer
``check(bed)``                         reachable and ready (PrinterError); one line found
``print_plates(plates, progress,       every plate; ``progress`` gets :class:`SendStatus`,
log, bed, next_plate)``                ``log`` (:class:`SessionLog`) the session; returns a
                                       :class:`PlateResult` per plate or raises
                                       :class:`~freeshell_fab.errors.PrintStopped`
``send_args()``                        the ``send`` options that reach the printer again
``summary(results)``                   the session's figures for ``job.json``
=====================================  =====================================================

:func:`resume_command` turns a stop into the ``freeshell-fab send`` commands that print what is
left: the stopped plate from its line, then the plates never started.

Example
-------
Usage (``plate.gcode`` is yours)::

    printer = SerialPrinter("mock://", 115200)
    results = printer.print_plates([PrintFile(Path("plate.gcode"))], progress=print, log=SessionLog())
    results[0].status                     # 'completed'
    printer.summary(results)["lines_acked"]
"""

from __future__ import annotations

import shlex
import tempfile
import threading
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from pydantic import BaseModel, Field

from freeshell_fab.errors import PrinterError, PrintStopped
from freeshell_fab.fileio import write_text_atomic
from freeshell_fab.printer.report import StreamReport

#: ``next_plate(plate index, printer label or None)``: asked before a plate goes to a printer
#: whose bed still holds the last one; False leaves it there
NextPlate = Callable[[int, "str | None"], bool]


@dataclass(frozen=True)
class PrintFile:
    """One plate to print: a ``.gcode`` file, or plate ``index`` of a Bambu ``.gcode.3mf``
    (``Metadata/plate_<index>.gcode``)."""

    path: Path
    index: int = 1

    @property
    def name(self) -> str:
        return self.path.name if self.index == 1 else f"{self.path.name} plate {self.index}"

    @property
    def in_archive(self) -> bool:
        """True for a plate of a ``.gcode.3mf`` (``send --plate`` names it)."""
        return self.path.name.lower().endswith(".3mf")


@dataclass(frozen=True)
class BedSize:
    """The bed the G-code was made for (mm), from the printer profile."""

    x_mm: float
    y_mm: float
    z_mm: float


@dataclass
class SendStatus:
    """How the job goes, for the progress bar: the printer's own state word, percent of the whole
    job (0..100), seconds left, layer and layers (when reported), which plate of how many, the
    lines acknowledged of the plate's total (serial only), temperatures ``{"T": (C, target C)}``."""

    state: str
    percent: float = 0.0
    eta_s: float | None = None
    layer: int | None = None
    layers: int | None = None
    plate: int = 1
    plates: int = 1
    lines_done: int | None = None
    lines_total: int | None = None
    temperatures: dict = field(default_factory=dict)

    def text(self) -> str:
        """One line: ``plate 2/3, layer 4/40, 12 min left`` (a network printer's state first)."""
        layer = f"layer {self.layer}/{self.layers}"
        what = layer if self.lines_total is not None else self.state + (f" {layer}" if self.layers else "")
        eta = f", {self.eta_s / 60:.0f} min left" if self.eta_s is not None else ""
        return (f"plate {self.plate}/{self.plates}, " if self.plates > 1 else "") + what + eta


class PlateResult(BaseModel):
    """How one plate went: where, under which name, how many bytes (SHA-256), the outcome:
    ``completed``, ``failed``, ``cancelled``, ``running`` (no longer followed) or ``not sent``;
    a streamed plate's StreamReport (``stream``, not part of the dump)."""

    plate: str
    destination: str
    status: str = "not sent"
    remote_file: str | None = None
    bytes: int = 0
    sha256: str | None = None
    seconds: float = 0.0
    error: str | None = None
    stream: StreamReport | None = Field(default=None, exclude=True)


class SessionLog:
    """The record of a job's session with its printers (thread-safe): timed lines of what was
    said to network printers (``log(label, message)``) and whole sections (a streamed plate's
    compact log). With ``path``, :meth:`save` writes it there atomically (never a credential)."""

    def __init__(self, path: Path | None = None) -> None:
        self.path = path
        self._parts: list[str] = []
        self._lock = threading.Lock()
        self._t0 = time.monotonic()

    def __call__(self, label: str, message: str) -> None:
        with self._lock:
            self._parts.append(f"{time.monotonic() - self._t0:9.3f} {label} {message}\n")

    def section(self, text: str) -> None:
        """Add a block of lines (ending in a newline) as it is."""
        with self._lock:
            self._parts.append(text)

    def text(self) -> str:
        with self._lock:
            return "".join(self._parts)

    def save(self) -> None:
        """Write :meth:`text` to ``path`` (nothing without one)."""
        if self.path is not None:
            write_text_atomic(self.path, self.text())


class Printer(ABC):
    """Where a job's plates go (see the module docstring)."""

    label: str
    baud: int | None = None

    @abstractmethod
    def check(self, bed: BedSize | None = None) -> str:
        """Raise PrinterError unless the printer can take a job; returns what was found, one line."""

    @abstractmethod
    def print_plates(self, plates: Sequence[PrintFile], progress: Callable[[SendStatus], None], log: SessionLog,
                     bed: BedSize | None = None, next_plate: NextPlate | None = None) -> list[PlateResult]:
        """Print every plate; PrintStopped (with every plate's result) when one does not finish."""

    @abstractmethod
    def send_args(self) -> list[str]:
        """The options of ``freeshell-fab send`` that reach this printer again (no credential)."""

    @abstractmethod
    def summary(self, results: Sequence[PlateResult]) -> dict[str, Any]:
        """The session's figures for ``job.json`` from the plates' results."""


class SerialPrinter(Printer):
    """A Marlin-style printer on a serial port or pyserial URL (``mock://`` the simulated one),
    streamed line by line. ``window``, ``resume_from_line`` and ``full_log`` (the every-line log
    of ``send --log``) are :func:`~freeshell_fab.printer.stream_gcode`'s; ``resume_from_line``
    applies to the first plate."""

    def __init__(self, port: str, baud: int | None = None, window: int | None = None,
                 resume_from_line: int | None = None, full_log: Path | None = None):
        self.label, self.baud = port, baud
        self.window, self.resume_from_line, self.full_log = window, resume_from_line, full_log

    def check(self, bed: BedSize | None = None) -> str:
        """Nothing to ask before the stream: opening the port resets many boards, so the link
        is checked by the stream's own handshake (M115)."""
        return f"{self.label} at {self.baud or 115200} baud, checked when the stream opens"

    def print_plates(self, plates: Sequence[PrintFile], progress: Callable[[SendStatus], None], log: SessionLog,
                     bed: BedSize | None = None, next_plate: NextPlate | None = None) -> list[PlateResult]:
        """Stream the plates in order; ``next_plate(k, None)`` is asked before every plate after
        the first (False stops there). The session goes into ``log``, saved after each plate: the
        compact log of a lone plate, the full log of each plate (headed by it) when there are several."""
        from freeshell_fab.printer import stream_gcode

        count = len(plates)
        results = [PlateResult(plate=p.name, destination=self.label) for p in plates]
        for index, plate in enumerate(plates):
            head = f"plate {index + 1} of {count}" if count > 1 else ""
            if index and next_plate is not None and not next_plate(index, None):
                log.save()
                raise PrintStopped(f"stopped before plate {index + 1} of {count} (plate {index} is printed); "
                                   "clear the bed", plate=index + 1, results=results)

            def on_status(status: Any, index: int = index) -> None:
                progress(SendStatus(state=status.state, percent=(100.0 * index + status.percent) / count,
                                    eta_s=status.eta_s, layer=status.layer, layers=status.layers, plate=index + 1,
                                    plates=count, lines_done=status.lines_done, lines_total=status.lines_total,
                                    temperatures=status.temperatures))

            started = time.monotonic()
            with tempfile.TemporaryDirectory(prefix="freeshell-session-") as scratch:
                # one plate: its compact log, kept in memory so a full disk stops no print; several:
                # every line of each (a file: it is long), so each plate's log shows that all its
                # commands reached the printer once and in order
                full, compact = Path(scratch) / "printer.log", []

                title = f"# {head}: {plate.path.name}\n" if head else ""
                try:
                    results[index].stream = stream_gcode(
                        plate.path, self.label, baud=self.baud, progress=on_status,
                        log_path=full if head else self.full_log, on_compact_log=None if head else compact.append,
                        window=self.window, resume_from_line=self.resume_from_line if index == 0 else None)
                except PrinterError as error:
                    result = results[index]
                    result.status, result.error = "failed", f"{head}: {error}" if head else str(error)
                    result.seconds = round(time.monotonic() - started, 3)
                    result.stream = error.report if isinstance(error, PrintStopped) else None
                    text = _session_text(full if head else None, compact)
                    if text is not None:
                        log.section(title + text)
                    else:  # the streamer stopped before it had a session to log
                        log.section(f"# {head + ': ' if head else ''}{self.label} at {self.baud} baud: {error}\n")
                    log.save()
                    raise PrintStopped(result.error, plate=index + 1 if head else None,
                                       line=error.line if isinstance(error, PrintStopped) else None,
                                       results=results, report=result.stream) from None
                log.section(title + (_session_text(full if head else None, compact) or ""))
            log.save()  # after every plate, so the log is whole wherever the job stops
            results[index].status = "completed"
            results[index].seconds = round(time.monotonic() - started, 3)
        return results

    def send_args(self) -> list[str]:
        return ["--port", self.label, *(["--baud", str(self.baud)] if self.baud else [])]

    def summary(self, results: Sequence[PlateResult]) -> dict[str, Any]:
        """The StreamReports of the printed plates added up (counts and lists; the rest is the
        last plate's), then the stopped plate's own report; ``plates`` when several all printed."""
        totals: dict[str, Any] = {}
        for result in results:
            if result.status != "completed" or result.stream is None:
                continue
            for key, value in result.stream.model_dump(mode="json").items():
                if isinstance(value, (int, float)) and not isinstance(value, bool):
                    totals[key] = totals.get(key, 0) + value
                elif isinstance(value, list):
                    totals[key] = totals.get(key, []) + value
                else:
                    totals[key] = value
        stopped = next((r.stream for r in results if r.status == "failed" and r.stream is not None), None)
        if stopped is not None:
            return {**totals, **stopped.model_dump(mode="json")}
        if len(results) > 1 and all(r.status == "completed" for r in results):
            totals["plates"] = len(results)
        return totals


def _session_text(full: Path | None, compact: list[str]) -> str | None:
    """A plate's session as streamed: the full log file ``full`` (several plates; gone when the
    disk refused it) or else the compact log text the streamer handed over, None when neither."""
    if full is not None:
        return full.read_text(encoding="utf-8") if full.exists() else None
    return compact[0] if compact else None


def resume_command(printer: Printer, plates: Sequence[PrintFile], stop: PrintStopped) -> str:
    """The ``freeshell-fab send`` commands (``; `` between them) that print what a stopped job
    left: every plate not completed, in order, the stopped one from ``stop.line``.

    >>> stop = PrintStopped("lost", plate=1, line=120, results=[PlateResult(plate="plate1.gcode", destination="mock://", status="failed"),
    ...                                                         PlateResult(plate="plate2.gcode", destination="mock://")])
    >>> resume_command(SerialPrinter("mock://", 115200), [PrintFile(Path("plate1.gcode")), PrintFile(Path("plate2.gcode"))], stop)
    'freeshell-fab send plate1.gcode --port mock:// --baud 115200 --resume-from-line 120; freeshell-fab send plate2.gcode --port mock:// --baud 115200'
    """
    done = {i for i, r in enumerate(stop.results) if r.status == "completed"}
    stopped = next((i for i, r in enumerate(stop.results) if r.status not in ("completed", "not sent")), None)
    commands = []
    for index, plate in enumerate(plates):
        if index in done:
            continue
        words = ["freeshell-fab", "send", str(plate.path), *printer.send_args()]
        if plate.in_archive:
            words += ["--plate", str(plate.index)]
        if index == stopped and stop.line is not None:
            words += ["--resume-from-line", str(stop.line)]
        commands.append(shlex.join(words))
    return "; ".join(commands)
