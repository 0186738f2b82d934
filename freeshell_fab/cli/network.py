"""The network-printer options of ``send`` and ``print``, and ``send``'s network path.

``--port`` names a serial port or a network printer; given more than once, or with ``--fleet
FILE``, the printers form a fleet. ``--api-key`` / ``--access-code`` (or the ``FREESHELL_*``
variables) are the credentials; they are never echoed.

Example
-------
$ freeshell-fab send plate.gcode --port octoprint://octopi.local --api-key KEY
$ freeshell-fab print mask.obj --profile x1-pla --port "bambu://192.168.1.40?serial=00M09A350100123" --access-code 12345678
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Optional

import typer

if TYPE_CHECKING:
    from freeshell_fab.network import Fleet

_NET = "Network printers"

ApiKeyOpt = Annotated[
    Optional[str],
    typer.Option("--api-key", metavar="KEY", show_default=False, rich_help_panel=_NET,
                 help="OctoPrint / Moonraker API key (else FREESHELL_OCTOPRINT_API_KEY / FREESHELL_MOONRAKER_API_KEY)."),
]
AccessCodeOpt = Annotated[
    Optional[str],
    typer.Option("--access-code", metavar="CODE", show_default=False, rich_help_panel=_NET,
                 help="Bambu LAN access code (else FREESHELL_BAMBU_ACCESS_CODE)."),
]
FleetOpt = Annotated[
    Optional[Path],
    typer.Option("--fleet", metavar="FILE", rich_help_panel=_NET,
                 help="A TOML file of \\[\\[printer]] tables (port, name, api_key_env / access_code_env): each plate goes to the next idle one."),
]


def uses_network(ports: list[str], fleet_file: Path | None) -> bool:
    """True when the job goes to network printers: a fleet file, several ports, or one network port."""
    from freeshell_fab.network import is_network_port

    return fleet_file is not None or len(ports) > 1 or is_network_port(ports[0])


def ask_cancel() -> bool:
    """After Ctrl-C: ask whether to cancel the remote job (no terminal: leave it running)."""
    if not sys.stdin.isatty():
        return False
    return typer.confirm("\nCancel the print on the printer too?", default=False, err=True)


def open_fleet(ports: list[str], fleet_file: Path | None, api_key: str | None, access_code: str | None) -> "Fleet":
    """The fleet for the command line, warning on stderr about printers left out."""
    from freeshell_fab.network import Fleet

    return Fleet.from_options(ports, fleet_file, api_key, access_code, ask_cancel=ask_cancel,
                              warn=lambda line: typer.echo(f"warning: {line}", err=True))


PlateOpt = Annotated[
    Optional[list[int]],
    typer.Option("--plate", metavar="K", min=1, rich_help_panel=_NET,
                 help="Which plates of a multi-plate .gcode.3mf a Bambu printer prints (Metadata/plate_K.gcode; repeatable, default 1)."),
]


def send_network(file: Path, fleet: "Fleet", log: Path | None, json: bool, serial_only: dict,
                 plates: list[int] | None = None) -> None:
    """``send FILE`` to the fleet: one bar (percent, the printer's state, layer, time left).
    ``serial_only``: the serial link's options as given (refused here when set); ``plates``: the
    archive plates to print (a Bambu ``.gcode.3mf``; default plate 1)."""
    from rich.progress import BarColumn, Progress, TextColumn

    from freeshell_fab.cli.cmd_send import _format_s
    from freeshell_fab.cli.progress import stderr_console
    from freeshell_fab.errors import DestinationError, SliceError
    from freeshell_fab.fileio import write_text_atomic
    from freeshell_fab.network import Plate, SessionLog

    given = [name for name, value in serial_only.items() if value is not None]
    if given:
        raise DestinationError(f"{given[0]} is for a serial port; {fleet.label} takes the whole file")
    if not file.is_file():
        raise SliceError(f"{file}: no such G-code file")
    fleet.check_file_kind(file.name)
    if plates and not file.name.lower().endswith(".3mf"):
        raise DestinationError(f"--plate is for a multi-plate .gcode.3mf; {file.name} is one plate")
    session = SessionLog()
    columns = (TextColumn("[bold]Printing"), BarColumn(), TextColumn("{task.percentage:>5.1f}%"),
               TextColumn("{task.fields[state]}"), TextColumn("{task.fields[layer]}"),
               TextColumn("left {task.fields[eta]}"))
    bar = Progress(*columns, console=stderr_console, transient=False)
    task = bar.add_task("send", total=100.0, state="", layer="", eta="--:--")

    def show(status) -> None:
        if not bar.live.is_started:
            bar.start()  # only once a printer answered: a failed check prints just the error
        layer = f"layer {status.layer}/{status.layers}" if status.layers else ""
        bar.update(task, completed=status.percent, state=status.state, layer=layer, eta=_format_s(status.eta_s))

    try:
        results = fleet.print_plates([Plate(file, k) for k in plates or [1]], show, session)
    finally:
        if bar.live.is_started:  # stopping a bar never drawn prints an empty line before the error
            bar.stop()
        if log is not None:
            write_text_atomic(log, session.text())
    for result in results:
        typer.echo(f"printed {result.plate} on {result.destination} ({result.bytes} bytes uploaded as "
                   f"{result.remote_file}) in {_format_s(result.seconds)}", err=True)
    if json:
        typer.echo("[" + ",".join(r.model_dump_json(indent=2) for r in results) + "]")
