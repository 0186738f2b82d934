"""``freeshell-fab send FILE.gcode --port URL``: stream a G-code file to a Marlin printer, or
upload it to a network printer (OctoPrint, Moonraker, Bambu LAN: see :mod:`freeshell_fab.cli.network`).

Shows a live display (lines, percent, layer, ETA, temperatures) on stderr and exits 0 only when
every line was acknowledged. A stopped job prints where it stopped and the
``--resume-from-line N`` that continues it (exit 1); Ctrl-C cancels the job safely.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from freeshell_fab.cli.network import AccessCodeOpt, ApiKeyOpt, FleetOpt, PlateOpt
from freeshell_fab.cli.options import JsonOpt

BAUD_RATES = (9600, 19200, 38400, 57600, 115200, 230400, 250000, 500000, 1000000)


def _format_s(seconds: float | None) -> str:
    if seconds is None:
        return "--:--"
    seconds = int(seconds)
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


def _format_temps(temps: dict) -> str:
    parts = []
    for name, label in (("T", "nozzle"), ("B", "bed")):
        if name in temps:
            current, target = temps[name]
            parts.append(f"{label} {current:.0f}/{target:.0f}°C" if target is not None else f"{label} {current:.0f}°C")
    return "  ".join(parts)


def register(app: typer.Typer) -> None:
    """Add the ``send`` command to the app."""
    @app.command("send")
    def send(
        file: Annotated[Path, typer.Argument(metavar="FILE.gcode", help="The G-code file to print.")],
        port: Annotated[Optional[list[str]], typer.Option("--port", metavar="URL", help="Serial device or pyserial URL (mock:// is the simulated Marlin), or octoprint://, moonraker://, bambu://; repeat for several printers.")] = None,
        baud: Annotated[Optional[int], typer.Option("--baud", help="Baud rate of a real port: 115200 or 250000 (default 115200).")] = None,
        resume_from_line: Annotated[Optional[int], typer.Option("--resume-from-line", metavar="N", help="Start at line N of the file (from a stopped job's message).")] = None,
        log: Annotated[Optional[Path], typer.Option("--log", metavar="FILE", help="Write the full session log (every line sent and received, timed) here, as it happens.")] = None,
        window: Annotated[Optional[int], typer.Option("--window", metavar="K", help="At most K lines in flight (1 = ping-pong; default: the printer's reported buffer).")] = None,
        json: JsonOpt = False,
        api_key: ApiKeyOpt = None,
        access_code: AccessCodeOpt = None,
        fleet: FleetOpt = None,
        plate: PlateOpt = None,
    ) -> None:
        """Stream FILE.gcode to a Marlin printer and wait until every line is acknowledged, or
        upload it to a network printer and follow the job to its end."""
        from rich.progress import BarColumn, Progress, TextColumn

        from freeshell_fab.cli.network import open_fleet, send_network, uses_network
        from freeshell_fab.cli.progress import stderr_console
        from freeshell_fab.errors import DestinationError, SliceError
        from freeshell_fab.printer import load_job, stream_gcode

        ports = port or ([] if fleet is not None else ["mock://"])
        if uses_network(ports, fleet):  # the one dispatch point: network printers, else the serial streamer
            serial_only = {"--baud": baud, "--resume-from-line": resume_from_line, "--window": window}
            return send_network(file, open_fleet(ports, fleet, api_key, access_code), log, json, serial_only, plate)
        port = ports[0]
        if plate:
            raise DestinationError(f"--plate picks the plates of a .gcode.3mf a network printer prints; {port} streams "
                                   f"{file.name} as it is (send plateK.gcode for plate K)")
        if baud is not None and baud not in BAUD_RATES:
            raise DestinationError(f"--baud {baud}: not a serial baud rate (use 115200 or 250000)")
        if window is not None and window < 1:
            raise DestinationError(f"--window {window}: must be at least 1")
        if not file.is_file():
            raise SliceError(f"{file}: no such G-code file")
        job = load_job(file)
        if not job.commands:
            raise SliceError(f"{file}: no G-code commands in the file")
        columns = (
            TextColumn("[bold]Printing"), BarColumn(), TextColumn("{task.percentage:>5.1f}%"),
            TextColumn("{task.fields[lines]}"), TextColumn("{task.fields[layer]}"),
            TextColumn("ETA {task.fields[eta]}"), TextColumn("{task.fields[temps]}"),
        )
        bar = Progress(*columns, console=stderr_console, transient=False)
        task = bar.add_task("send", total=100.0, lines="", layer="", eta="--:--", temps="")

        def show(status) -> None:
            """Draw one StreamStatus."""
            if not bar.live.is_started:
                bar.start()  # only once the printer answered: a failed open prints just the error
            layer = f"layer {status.layer}/{status.layers}" if status.layers else ""
            bar.update(task, completed=status.percent, lines=f"{status.lines_done}/{status.lines_total} lines",
                       layer=layer, eta=_format_s(status.eta_s), temps=_format_temps(status.temperatures))

        try:
            report = stream_gcode(job, port, baud=baud, resume_from_line=resume_from_line, progress=show,
                                  log_path=log, window=window)
        finally:
            if bar.live.is_started:  # stopping a bar never drawn prints an empty line before the error
                bar.stop()
        for warning in report.warnings:
            typer.echo(f"warning: {warning}", err=True)
        typer.echo(f"sent {report.lines_acked} lines to {port} in {_format_s(report.seconds)} (printer clock), "
                   f"{report.flow_control}: {report.resends} resends, {report.probes} probes, {report.timeouts} timeouts, "
                   f"{report.resyncs} resyncs", err=True)
        if json:
            typer.echo(report.model_dump_json(indent=2))
