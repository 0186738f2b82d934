"""The network-printer options of ``send`` and ``print``, and the fleet they name.

``--port`` names a serial port or a network printer; given more than once, or with ``--fleet
FILE``, the printers form a fleet. ``--api-key`` / ``--access-code`` / ``--password`` (or the
``FREESHELL_*`` variables) are the credentials; they are never echoed.

Example
-------
$ freeshell-fab send plate.gcode --port octoprint://octopi.local --api-key KEY
$ freeshell-fab print mask.obj --profile x1-pla --port "bambu://192.168.1.40?serial=00M09A350100123" --access-code 12345678
$ freeshell-fab print mask.obj --profile mk4-pla --port prusalink://192.168.1.50 --password PASSWORD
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
                 help="OctoPrint / Moonraker / PrusaLink API key (else FREESHELL_OCTOPRINT_API_KEY / "
                      "FREESHELL_MOONRAKER_API_KEY / FREESHELL_PRUSALINK_API_KEY)."),
]
PasswordOpt = Annotated[
    Optional[str],
    typer.Option("--password", metavar="PASSWORD", show_default=False, rich_help_panel=_NET,
                 help="PrusaLink password of user maker, instead of an API key (else FREESHELL_PRUSALINK_PASSWORD)."),
]
AccessCodeOpt = Annotated[
    Optional[str],
    typer.Option("--access-code", metavar="CODE", show_default=False, rich_help_panel=_NET,
                 help="Bambu LAN access code (else FREESHELL_BAMBU_ACCESS_CODE)."),
]
FleetOpt = Annotated[
    Optional[Path],
    typer.Option("--fleet", metavar="FILE", rich_help_panel=_NET,
                 help="A TOML file of \\[\\[printer]] tables (port, name, api_key_env / access_code_env / password_env): each plate goes to the next idle one."),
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


def open_fleet(ports: list[str], fleet_file: Path | None, api_key: str | None, access_code: str | None,
               password: str | None = None) -> "Fleet":
    """The fleet for the command line, warning on stderr about printers left out."""
    from freeshell_fab.network import Fleet

    return Fleet.from_options(ports, fleet_file, api_key, access_code, password=password, ask_cancel=ask_cancel,
                              warn=lambda line: typer.echo(f"warning: {line}", err=True))


PlateOpt = Annotated[
    Optional[list[int]],
    typer.Option("--plate", metavar="K", min=1, rich_help_panel=_NET,
                 help="Which plates of a multi-plate .gcode.3mf a Bambu printer prints (Metadata/plate_K.gcode; repeatable, default 1)."),
]
