"""What every network printer does, and the loop that prints one plate on one of them.

A client (:mod:`~freeshell_fab.network.octoprint`, :mod:`~freeshell_fab.network.moonraker`,
:mod:`~freeshell_fab.network.bambu`, :mod:`~freeshell_fab.network.prusalink`) is a small state
machine behind :class:`RemotePrinter`:

``check(bed)``      reachable, authenticated, idle, bed as the profile's (where reported)
``start(plate)``    upload the file and start it; returns the name it has on the printer
``poll()``          one :class:`~freeshell_fab.printers.SendStatus` (state, percent, time left, layer)
``outcome(s)``      None while the job runs; ``completed``, ``failed: <cause>`` or ``cancelled``
``cancel()``        ask the printer to cancel the job it runs

:func:`print_plate` runs check -> start -> poll until an outcome, and logs each step in the
job's :class:`~freeshell_fab.printers.SessionLog` (never a credential). Every failure is a PrinterError whose one line starts
with the destination's label.

Example
-------
The loop on a printer kept in memory, which finishes its job at the second poll:

>>> class Shelf(RemotePrinter):
...     label = "shelf://memory"
...     def check(self, bed):
...         return "idle"
...     def start(self, plate, data):
...         self.polls = 0
...         return plate.path.name
...     def poll(self):
...         self.polls += 1
...         return SendStatus(state="printing" if self.polls < 2 else "done", percent=50.0 * self.polls)
...     def outcome(self, status):
...         return "completed" if status.state == "done" else None
...     def cancel(self):
...         pass
>>> _ = Path("home.gcode").write_text("G28\\n")
>>> log = SessionLog()
>>> result = print_plate(Shelf(), PrintFile(Path("home.gcode")), progress=lambda status: None, log=log, poll_s=0)
>>> result.status, result.remote_file, result.bytes
('completed', 'home.gcode', 4)
>>> for line in log.text().splitlines():   # each line after the seconds since the log began
...     print(line.split(None, 1)[1])
shelf://memory check: idle
shelf://memory started home.gcode (4 bytes, sha256 8080cd1d636d28b2...)
shelf://memory printing 50.0%
shelf://memory done 100.0%
shelf://memory home.gcode: completed
"""

from __future__ import annotations

import hashlib
import threading
import time
from abc import ABC, abstractmethod
from typing import Callable

from freeshell_fab.errors import PrinterError, PrintStopped
from freeshell_fab.printers import BedSize, PlateResult, PrintFile, SendStatus, SessionLog

POLL_S = 1.0
#: seconds a printer may take to show a job it accepted as running
START_GRACE_S = 30.0


class RemotePrinter(ABC):
    """A network printer (see the module docstring for the protocol)."""

    label: str
    #: file names the printer takes
    suffixes: tuple[str, ...] = (".gcode",)

    @abstractmethod
    def check(self, bed: BedSize | None) -> str:
        """Raise PrinterError unless reachable, authenticated, idle (and the bed fits ``bed``);
        returns what was found, one line."""

    @abstractmethod
    def start(self, plate: PrintFile, data: bytes) -> str:
        """Upload ``data`` (the plate's file) and start it; returns its name on the printer."""

    @abstractmethod
    def poll(self) -> SendStatus:
        """The printer's current report on the job."""

    @abstractmethod
    def outcome(self, status: SendStatus) -> str | None:
        """None while the job started by :meth:`start` runs (or has yet to show), else
        ``completed``, ``cancelled`` or ``failed: <cause>``."""

    @abstractmethod
    def cancel(self) -> None:
        """Ask the printer to cancel the job it runs."""

    def close(self) -> None:  # noqa: B027 - a default, not abstract: HTTP clients hold no connection
        """Release connections (MQTT sessions); nothing for HTTP clients."""


def print_plate(printer: RemotePrinter, plate: PrintFile, progress: Callable[[SendStatus], None],
                log: SessionLog, bed: BedSize | None = None, stop: threading.Event | None = None,
                detach: threading.Event | None = None, poll_s: float = POLL_S) -> PlateResult:
    """Check the printer, upload and start ``plate``, follow it until it ends.

    ``progress`` gets every :class:`SendStatus`; ``stop`` set by another thread cancels the
    remote job (a Ctrl-C the user confirmed). Returns the PlateResult of a completed job; raises
    PrintStopped (``.results``: this PlateResult) when the check, the upload or the job fails
    or is cancelled; ``detach`` set stops following and leaves the job running (PrintStopped)."""
    result = PlateResult(plate=plate.name, destination=printer.label)
    started = time.monotonic()
    ended = "failed"  # how the job ended when an error stops following it
    try:
        found = printer.check(bed)
        log(printer.label, f"check: {found}")
        data = plate.path.read_bytes()
        result.bytes, result.sha256 = len(data), hashlib.sha256(data).hexdigest()
        result.remote_file = printer.start(plate, data)
        log(printer.label, f"started {result.remote_file} ({result.bytes} bytes, sha256 {result.sha256[:16]}...)")
        last = None
        while True:
            if stop is not None and stop.is_set():
                ended = "cancelled"
                printer.cancel()
                log(printer.label, "cancel requested by the user")
                raise PrinterError(f"{printer.label}: the print of {plate.name} was cancelled on request")
            if detach is not None and detach.is_set():
                ended = "running"
                log(printer.label, "stopped following; the job goes on")
                raise PrinterError(f"{printer.label}: stopped following {plate.name}; the printer goes on with it")
            status = printer.poll()
            if (status.state, round(status.percent)) != last:
                log(printer.label, f"{status.state} {status.percent:.1f}%"
                    + (f" layer {status.layer}/{status.layers}" if status.layers else "")
                    + (f" {status.eta_s:.0f} s left" if status.eta_s is not None else ""))
                last = (status.state, round(status.percent))
            progress(status)
            outcome = printer.outcome(status)
            if outcome == "completed":
                result.status = "completed"
                log(printer.label, f"{plate.name}: completed")
                return result
            if outcome is not None:
                ended = "cancelled" if outcome == "cancelled" else "failed"
                raise PrinterError(f"{printer.label}: the print of {plate.name} {outcome}"
                                   if outcome == "cancelled" else f"{printer.label}: {outcome}")
            time.sleep(poll_s)
    except PrinterError as error:
        result.status = ended if result.remote_file else "not sent"
        result.error = str(error)
        log(printer.label, f"stopped: {error}")
        raise PrintStopped(str(error), results=[result]) from None
    finally:
        result.seconds = round(time.monotonic() - started, 3)
        printer.close()
