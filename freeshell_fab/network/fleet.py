"""Several printers at once: each plate to the next idle printer, all followed together.

A fleet comes from ``--port`` given more than once, or from ``--fleet fleet.toml``::

    [[printer]]
    name = "left"                       # shown in messages (default: the port)
    port = "octoprint://192.168.1.20"
    api_key_env = "LEFT_OCTOPRINT_KEY"  # the environment variable holding its key

    [[printer]]
    port = "bambu://192.168.1.40?serial=00M09A350100123"
    access_code_env = "X1_ACCESS_CODE"

    [[printer]]
    port = "prusalink://192.168.1.50"
    password_env = "MK4_PASSWORD"       # or api_key_env

A printer's credential is ``api_key_env`` / ``access_code_env`` / ``password_env`` (an
environment variable), else ``--api-key`` / ``--access-code`` / ``--password``, else the kind's
``FREESHELL_*`` variable. The file holds no secret itself.

:meth:`Fleet.print_plates` checks every printer (reachable, authenticated, idle, bed), gives
each idle one a plate, and when one finishes it takes the next plate; printers that are busy,
down or refuse the key are left out with a warning. Each printer runs in its own thread; the
caller's thread only waits, so Ctrl-C reaches it: ``ask_cancel()`` decides whether the remote
jobs are cancelled or left running.

Example
-------
A fleet file and the environment variable holding the key (nothing is contacted until
``check`` or ``print_plates``):

>>> _ = Path("fleet.toml").write_text('''
... [[printer]]
... name = "left"
... port = "octoprint://192.168.1.20"
... api_key_env = "LEFT_OCTOPRINT_KEY"
...
... [[printer]]
... port = "moonraker://192.168.1.21"
... ''')
>>> fleet = Fleet.from_options([], fleet_file=Path("fleet.toml"), env={"LEFT_OCTOPRINT_KEY": "0123456789ABCDEF"})
>>> fleet.names
['left', 'moonraker://192.168.1.21']

Every printer must take the job's file kind (exit 2 before the first stage otherwise):

>>> fleet.check_file_kind("plate.gcode.3mf", "x1")
Traceback (most recent call last):
...
freeshell_fab.errors.DestinationError: octoprint://192.168.1.20 prints .gcode files but the x1 profile writes plate.gcode.3mf; use a Marlin/Klipper printer profile (e.g. --profile mk4-pla)
"""

from __future__ import annotations

import os
import queue
import threading
import tomllib
from pathlib import Path
from typing import Callable, Sequence

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from freeshell_fab.errors import DestinationError, PrinterError, PrintStopped
from freeshell_fab.network.destination import Destination, is_network_port, parse_destination
from freeshell_fab.network.remote import RemotePrinter, print_plate
from freeshell_fab.printers import BedSize, NextPlate, PlateResult, Printer, PrintFile, SendStatus, SessionLog

#: what each kind of destination prints, and the printer profiles that make it
FILE_KINDS = {"octoprint": ".gcode", "moonraker": ".gcode", "bambu": ".gcode.3mf", "prusalink": ".gcode"}
_NETWORK = "octoprint://, moonraker://, bambu://, prusalink://"


class FleetPrinter(BaseModel):
    """One ``[[printer]]`` table of a fleet file."""

    model_config = ConfigDict(extra="forbid")
    name: str | None = None
    port: str
    api_key_env: str | None = None
    access_code_env: str | None = None
    password_env: str | None = None


class FleetFile(BaseModel):
    """A fleet file: at least one ``[[printer]]``."""

    model_config = ConfigDict(extra="forbid")
    printer: list[FleetPrinter] = Field(min_length=1)


def open_printer(destination: Destination) -> RemotePrinter:
    """The client for ``destination``'s kind."""
    if destination.kind == "octoprint":
        from freeshell_fab.network.octoprint import OctoPrint
        return OctoPrint(destination)
    if destination.kind == "moonraker":
        from freeshell_fab.network.moonraker import Moonraker
        return Moonraker(destination)
    if destination.kind == "prusalink":
        from freeshell_fab.network.prusalink import PrusaLinkPrinter
        return PrusaLinkPrinter(destination)
    from freeshell_fab.network.bambu import Bambu
    return Bambu(destination)


class Fleet(Printer):
    """The destinations of one job, in the order given (the first idle one gets the first plate):
    the :class:`~freeshell_fab.printers.Printer` of every network printer, one or several."""

    def __init__(self, destinations: Sequence[Destination], names: Sequence[str] | None = None,
                 ask_cancel: Callable[[], bool] = lambda: False, warn: Callable[[str], None] = lambda message: None):
        """``ask_cancel()`` (after Ctrl-C): True cancels the remote jobs, False leaves them
        running; ``warn(line)``: a printer left out of the job."""
        self.destinations = list(destinations)
        self.names = list(names) if names else [d.label for d in self.destinations]
        self.ask_cancel, self.warn = ask_cancel, warn

    @classmethod
    def from_options(cls, ports: Sequence[str], fleet_file: Path | None = None, api_key: str | None = None,
                     access_code: str | None = None, env: dict[str, str] | None = None,
                     password: str | None = None, **callbacks) -> "Fleet":
        """The fleet named by ``--port`` (repeated) and ``--fleet FILE``; every port must be a
        network printer (DestinationError otherwise, exit 2)."""
        env = dict(os.environ) if env is None else env
        destinations, names = [], []
        for port in ports:
            if not is_network_port(port):
                raise DestinationError(f"--port {port}: several printers must all be network printers "
                                       f"({_NETWORK}); send to a serial port on its own")
            destinations.append(parse_destination(port, api_key, access_code, env, password))
            names.append(destinations[-1].label)
        for entry in load_fleet(fleet_file).printer if fleet_file is not None else []:
            if not is_network_port(entry.port):
                raise DestinationError(f"{fleet_file}: printer {entry.name or entry.port}: port {entry.port!r} "
                                       f"is not a network printer ({_NETWORK})")
            key = _from_env(fleet_file, entry, "api_key_env", env) or api_key
            code = _from_env(fleet_file, entry, "access_code_env", env) or access_code
            secret = _from_env(fleet_file, entry, "password_env", env) or password
            destinations.append(parse_destination(entry.port, key, code, env, secret))
            names.append(entry.name or destinations[-1].label)
        return cls(destinations, names, **callbacks)

    @property
    def label(self) -> str:
        """The destinations' labels, comma separated (no credential)."""
        return ", ".join(d.label for d in self.destinations)

    def check_file_kind(self, file_name: str, printer_name: str | None = None) -> None:
        """DestinationError (exit 2) unless every destination prints ``file_name``'s kind:
        ``.gcode.3mf`` for bambu://, plain ``.gcode`` for OctoPrint, Moonraker and PrusaLink.
        ``printer_name`` (the profile's printer) makes the message say what to change."""
        is_3mf = file_name.lower().endswith(".3mf")
        for destination in self.destinations:
            wants = FILE_KINDS[destination.kind]
            if is_3mf != (wants == ".gcode.3mf"):
                fix = (f"the {printer_name} profile writes {file_name}; " if printer_name else f"{file_name}: ")
                fix += ("use a Bambu profile (e.g. --profile x1-pla)" if wants == ".gcode.3mf"
                        else "use a Marlin/Klipper printer profile (e.g. --profile mk4-pla)")
                raise DestinationError(f"{destination.label} prints {wants} files but {fix}")

    def check(self, bed: BedSize | None = None) -> str:
        """Check every printer (nothing is uploaded); returns ``name: ready`` or ``name: cause``
        for each, one line. Raises the first PrinterError when none is ready."""
        return "; ".join(f"{name}: {cause or 'ready'}" for name, cause in self.check_each(bed))

    def check_each(self, bed: BedSize | None = None) -> list[tuple[str, str | None]]:
        """Check every printer (nothing is uploaded); returns (name, None when ready or the
        one-line cause). Raises the first PrinterError when none is ready."""
        found = []
        for name, destination in zip(self.names, self.destinations):
            printer = open_printer(destination)
            try:
                printer.check(bed)
                found.append((name, None))
            except PrinterError as error:
                found.append((name, str(error)))
            finally:
                printer.close()
        if all(cause is not None for _, cause in found):
            raise PrinterError(found[0][1] if len(found) == 1 else
                               "no printer is ready: " + "; ".join(cause for _, cause in found))
        return found

    def print_plates(self, plates: Sequence[PrintFile], progress: Callable[[SendStatus], None], log: SessionLog,
                     bed: BedSize | None = None, next_plate: NextPlate | None = None) -> list[PlateResult]:
        """Print every plate, each on the next idle printer; returns one PlateResult per plate, in
        order. ``progress`` gets the fleet's status (percent over all plates). A printer that
        finished a plate takes the next only once ``next_plate(plate index, printer label)`` says
        its bed is clear (asked one printer at a time; None: never asked, e.g. ``--yes``); False
        leaves that printer out. Raises PrintStopped (``.results`` holds them all) when a plate
        fails, is cancelled, or no printer is left for it."""
        for plate in plates:
            self.check_file_kind(plate.path.name)
        results = [PlateResult(plate=p.name, destination="") for p in plates]
        try:
            found = self.check_each(bed)
        except PrinterError as error:
            raise PrintStopped(str(error), results=results) from None
        ready = []
        for (_, cause), destination in zip(found, self.destinations, strict=True):
            if cause is None:
                ready.append(destination)
            else:
                self.warn(f"left out: {cause}")
                log(destination.label, f"left out: {cause}")
        todo: queue.Queue[int] = queue.Queue()
        for index in range(len(plates)):
            todo.put(index)
        statuses = [SendStatus(state="waiting") for _ in plates]
        stop, detach = threading.Event(), threading.Event()  # cancel the remote jobs / stop following them
        lock = threading.Lock()

        def report() -> None:
            with lock:
                running = [s for s in statuses if s.state != "waiting"]
                etas = [s.eta_s for s in running if s.eta_s is not None]
                first = running[0] if running else statuses[0]
                progress(SendStatus(
                    state=", ".join(sorted({s.state for s in running})) or "waiting",
                    percent=sum(s.percent for s in statuses) / len(statuses),
                    eta_s=max(etas) if etas else None, layer=first.layer if len(plates) == 1 else None,
                    layers=first.layers if len(plates) == 1 else None))

        asking = threading.Lock()

        def work(destination: Destination) -> None:
            printed = 0
            while not (stop.is_set() or detach.is_set()):
                try:
                    index = todo.get_nowait()
                except queue.Empty:
                    return
                if printed and next_plate is not None:  # the last plate is still on this bed
                    with asking:
                        cleared = next_plate(index, destination.label)
                    if not cleared:
                        results[index].error = f"{destination.label}'s bed was not cleared for it"
                        todo.put(index)  # another printer may still take it
                        return
                results[index].destination = destination.label

                def on_status(status: SendStatus, index=index) -> None:
                    statuses[index] = status
                    report()

                try:
                    results[index] = print_plate(open_printer(destination), plates[index], on_status, log, bed,
                                                 stop=stop, detach=detach)
                    statuses[index].percent = 100.0
                    printed += 1
                except PrintStopped as ended:
                    results[index] = ended.results[0]
                    return  # this printer stops taking plates; the others go on
                except Exception as error:  # a client bug must not hang the fleet: report it as the cause
                    results[index].status, results[index].error = "failed", f"{destination.label}: {error!r}"
                    return

        # the caller's thread waits in time.sleep, not Thread.join: a Ctrl-C inside join() can leave
        # the thread marked as ended (CPython 3.11), and its cancel would go unwaited for
        running = threading.Semaphore(0)

        def run(destination: Destination) -> None:
            try:
                work(destination)
            finally:
                running.release()

        for destination in ready:
            threading.Thread(target=run, args=(destination,), daemon=True).start()

        remaining = [len(ready)]

        def wait_all() -> None:
            while remaining[0]:
                if running.acquire(timeout=0.2):
                    remaining[0] -= 1

        try:
            wait_all()
        except KeyboardInterrupt:
            try:
                cancel = self.ask_cancel()
            except KeyboardInterrupt:  # a second Ctrl-C while asked: cancel
                cancel = True
            (stop if cancel else detach).set()
            wait_all()
            if not cancel:
                raise PrintStopped("stopped following (Ctrl-C); the printers go on with their jobs: "
                                   + ", ".join(f"{r.plate} on {r.destination}" for r in results if r.destination),
                                   results=results) from None
        failed = [r for r in results if r.status != "completed"]
        if failed:
            for result in failed:
                if result.status == "not sent" and result.error is None:
                    result.error = "no idle printer was left for it"
            raise PrintStopped(failed[0].error if len(results) == 1 else
                               f"{len(failed)} of {len(results)} plates not printed: "
                               + "; ".join(f"{r.plate}: {r.error}" for r in failed), results=results)
        return results

    def send_args(self) -> list[str]:
        return [arg for destination in self.destinations for arg in ("--port", destination.label)]

    def summary(self, results: Sequence[PlateResult]) -> dict:
        """How many plates printed, and every plate's result."""
        return {"plates_printed": sum(r.status == "completed" for r in results),
                "plates": [r.model_dump() for r in results]}


def load_fleet(path: Path) -> FleetFile:
    """Read and validate a fleet file (DestinationError naming the file and field, exit 2)."""
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DestinationError(f"{path}: no such fleet file") from None
    except (OSError, UnicodeDecodeError) as error:
        raise DestinationError(f"{path}: cannot read the fleet file ({error})") from None
    except tomllib.TOMLDecodeError as error:
        raise DestinationError(f"{path}: not valid TOML ({error})") from None
    try:
        return FleetFile.model_validate(data)
    except ValidationError as error:
        first = error.errors()[0]
        where = ".".join(str(part) for part in first["loc"])
        raise DestinationError(f"{path}: {where}: {first['msg']}") from None


def _from_env(path: Path, entry: FleetPrinter, field: str, env: dict[str, str]) -> str | None:
    variable = getattr(entry, field)
    if variable is None:
        return None
    if not env.get(variable):
        raise DestinationError(f"{path}: printer {entry.name or entry.port}: {field} names {variable}, "
                               "which is not set in the environment")
    return env[variable]
