"""``freeshell-fab send FILE.gcode --port URL``: stream a G-code file to a Marlin printer, or
upload it to a network printer (OctoPrint, Moonraker, Bambu LAN, PrusaLink: see :mod:`freeshell_fab.cli.network`).

Shows a live display (lines, percent, layer, ETA, temperatures) on stderr and exits 0 only when
every line was acknowledged. A stopped job prints where it stopped and the
``--resume-from-line N`` that continues it (exit 1); Ctrl-C cancels the job safely.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from freeshell_fab.cli.network import AccessCodeOpt, ApiKeyOpt, FleetOpt, PasswordOpt, PlateOpt
from freeshell_fab.cli.options import JsonOpt

BAUD_RATES = (9600, 19200, 38400, 57600, 115200, 230400, 250000, 500000, 1000000)


def register(app: typer.Typer) -> None:
    """Add the ``send`` command to the app."""
    @app.command("send")
    def send(
        file: Annotated[Path, typer.Argument(metavar="FILE.gcode", help="The G-code file to print.")],
        port: Annotated[Optional[list[str]], typer.Option("--port", metavar="URL", help="Serial device or pyserial URL (mock:// is the simulated Marlin), or octoprint://, moonraker://, bambu://, prusalink://; repeat for several printers.")] = None,
        baud: Annotated[Optional[int], typer.Option("--baud", help="Baud rate of a real port: 115200 or 250000 (default 115200).")] = None,
        resume_from_line: Annotated[Optional[int], typer.Option("--resume-from-line", metavar="N", help="Start at line N of the file (from a stopped job's message).")] = None,
        log: Annotated[Optional[Path], typer.Option("--log", metavar="FILE", help="Write the full session log (every line sent and received, timed) here, as it happens.")] = None,
        window: Annotated[Optional[int], typer.Option("--window", metavar="K", help="At most K lines in flight (1 = ping-pong; default: the printer's reported buffer).")] = None,
        json: JsonOpt = False,
        api_key: ApiKeyOpt = None,
        access_code: AccessCodeOpt = None,
        password: PasswordOpt = None,
        fleet: FleetOpt = None,
        plate: PlateOpt = None,
    ) -> None:
        """Stream FILE.gcode to a Marlin printer and wait until every line is acknowledged, or
        upload it to a network printer and follow the job to its end."""
        from freeshell_fab.cli.network import open_fleet, uses_network
        from freeshell_fab.cli.progress import clock_text, send_bar
        from freeshell_fab.errors import DestinationError, SliceError
        from freeshell_fab.printer import load_job
        from freeshell_fab.printers import PrintFile, SerialPrinter, SessionLog

        ports = port or ([] if fleet is not None else ["mock://"])
        network = uses_network(ports, fleet)
        if network:  # the one dispatch point: network printers, else the serial streamer
            printer = open_fleet(ports, fleet, api_key, access_code, password)
            given = [name for name, value in (("--baud", baud), ("--resume-from-line", resume_from_line),
                                              ("--window", window)) if value is not None]
            if given:
                raise DestinationError(f"{given[0]} is for a serial port; {printer.label} takes the whole file")
            if not file.is_file():
                raise SliceError(f"{file}: no such G-code file")
            printer.check_file_kind(file.name)
            if plate and not file.name.lower().endswith(".3mf"):
                raise DestinationError(f"--plate is for a multi-plate .gcode.3mf; {file.name} is one plate")
            plates, session = [PrintFile(file, k) for k in plate or [1]], SessionLog(log)
        else:
            if plate:
                raise DestinationError(f"--plate picks the plates of a .gcode.3mf a network printer prints; {ports[0]} "
                                       f"streams {file.name} as it is (send plateK.gcode for plate K)")
            if baud is not None and baud not in BAUD_RATES:
                raise DestinationError(f"--baud {baud}: not a serial baud rate (use 115200 or 250000)")
            if window is not None and window < 1:
                raise DestinationError(f"--window {window}: must be at least 1")
            if not file.is_file():
                raise SliceError(f"{file}: no such G-code file")
            if not load_job(file).commands:
                raise SliceError(f"{file}: no G-code commands in the file")
            printer = SerialPrinter(ports[0], baud, window=window, resume_from_line=resume_from_line, full_log=log)
            plates, session = [PrintFile(file)], SessionLog()  # --log is the streamer's full log, written as it happens
        try:
            with send_bar() as show:
                results = printer.print_plates(plates, show, session)
        finally:
            session.save()
        if network:
            for result in results:
                typer.echo(f"printed {result.plate} on {result.destination} ({result.bytes} bytes uploaded as "
                           f"{result.remote_file}) in {clock_text(result.seconds)}", err=True)
            if json:
                typer.echo("[" + ",".join(r.model_dump_json(indent=2) for r in results) + "]")
            return
        report = results[0].stream
        for warning in report.warnings:
            typer.echo(f"warning: {warning}", err=True)
        typer.echo(f"sent {report.lines_acked} lines to {printer.label} in {clock_text(report.seconds)} (printer clock), "
                   f"{report.flow_control}: {report.resends} resends, {report.probes} probes, {report.timeouts} timeouts, "
                   f"{report.resyncs} resyncs", err=True)
        if json:
            typer.echo(report.model_dump_json(indent=2))
