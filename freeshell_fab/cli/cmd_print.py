"""``freeshell-fab print``: the whole job in one command, into a job folder with a report.

Example
-------
$ freeshell-fab print mask.obj --profile mk4-pla --port mock:// --out mask-job
$ freeshell-fab print mask.obj --profile x1-pla        # writes mask-job/plate.gcode.3mf for the SD card
$ freeshell-fab print mask.obj --profile x1-pla --port "bambu://192.168.1.40?serial=00M09A350100123" --access-code 12345678
$ freeshell-fab print mask.obj --profile ender3-pla --yes   # too large for the bed: two plates, streamed one after the other
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Optional

import typer

from freeshell_fab.cli.network import AccessCodeOpt, ApiKeyOpt, FleetOpt, PasswordOpt
from freeshell_fab.cli.options import (
    DEFAULT_PRESET,
    EdgeOpt,
    FacesOpt,
    JsonOpt,
    MaterialOpt,
    MaxPlateOpt,
    NoRemeshOpt,
    PrinterOpt,
    ProfileOpt,
    ProfilesDirOpt,
    ScaleOpt,
    SetOpt,
    SizeOpt,
    TemperatureOpt,
    max_plate,
    mesh_options,
    profile_from_options,
)

if TYPE_CHECKING:
    from rich.console import Console

    from freeshell_fab.job import JobReport
    from freeshell_fab.job.model import PlateFile

_LINK = "Printer link"

PortOpt = Annotated[
    Optional[list[str]],
    typer.Option("--port", metavar="URL", help="Device path (/dev/ttyACM0), pyserial URL, mock:// (the embedded mock Marlin, the default), "
                 "or a network printer: octoprint://, moonraker://, bambu://, prusalink://; repeat for several printers.", rich_help_panel=_LINK),
]
BaudOpt = Annotated[
    Optional[int],
    typer.Option("--baud", metavar="N", help="Serial speed in bit/s (default: the printer profile's, e.g. 115200).", rich_help_panel=_LINK),
]
DryRunOpt = Annotated[
    bool,
    typer.Option("--dry-run", help="Do everything but sending: the job folder is complete, the printer untouched.", rich_help_panel=_LINK),
]
YesOpt = Annotated[
    bool,
    typer.Option("--yes", "-y", help="Stream every plate of a split layout without waiting for Enter in between (unattended, e.g. the mock printer).", rich_help_panel=_LINK),
]
OutOpt = Annotated[
    Optional[Path],
    typer.Option("--out", "-o", metavar="DIR", help="Job folder (default: ./<mesh name>-job)."),
]


def register(app: typer.Typer) -> None:
    """Add the ``print`` command to the app."""
    app.command("print")(print_job)


def print_job(
    mesh: Annotated[Path, typer.Argument(metavar="MESH", help="Target shell: OBJ, STL, PLY, OFF or 3MF (mm unless scaled).")],
    size: SizeOpt = None,
    scale: ScaleOpt = None,
    edge: EdgeOpt = None,
    faces: FacesOpt = None,
    no_remesh: NoRemeshOpt = False,
    profile: ProfileOpt = DEFAULT_PRESET,
    printer: PrinterOpt = None,
    material: MaterialOpt = None,
    set_: SetOpt = None,
    profiles_dir: ProfilesDirOpt = None,
    temperature: TemperatureOpt = None,
    port: PortOpt = None,
    baud: BaudOpt = None,
    dry_run: DryRunOpt = False,
    max_plate_: MaxPlateOpt = None,
    yes: YesOpt = False,
    out: OutOpt = None,
    json_: JsonOpt = False,
    api_key: ApiKeyOpt = None,
    access_code: AccessCodeOpt = None,
    password: PasswordOpt = None,
    fleet: FleetOpt = None,
) -> None:
    """Run the whole job: mesh -> layout -> plate -> G-code -> printer, with a report.

    Before a line is sent: the plate must fit the bed, the material must shrink enough for every connector.

    A layout larger than the bed (or --max-plate) is split into parts on several plates, printed one after the other.

    A printer that cannot stream (a Bambu X1) gets a .gcode.3mf to print from its SD card or Bambu Studio,
    or uploaded and started with --port bambu://HOST?serial=SERIAL --access-code CODE.

    The job folder holds target.obj, layout.json, layout.svg, plate.3mf, the G-code, printer.log, report.html, job.json.
    """
    from rich.console import Console

    from freeshell_fab.cli.network import open_fleet, uses_network
    from freeshell_fab.cli.progress import stage_progress, stderr_console
    from freeshell_fab.errors import PrinterError, PrintStopped
    from freeshell_fab.job import run_job

    resolved = profile_from_options(profile, printer, material, set_, profiles_dir, temperature)
    options = mesh_options(size, scale, edge, faces, no_remesh)
    limit = max_plate(max_plate_)
    out_dir = out if out is not None else Path(f"{mesh.stem}-job")
    ports = port or ([] if fleet is not None else ["mock://"])
    printers = open_fleet(ports, fleet, api_key, access_code, password) if uses_network(ports, fleet) else None
    try:
        report = run_job(mesh, resolved, out_dir, port=(port or ["mock://"])[0], baud=baud, dry_run=dry_run,
                         mesh_options=options, progress_factory=stage_progress, fleet=printers,
                         max_plate_mm=limit, next_plate=None if yes else _ask_next_plate)
    except PrintStopped as stop:
        if stop.resume is None:
            raise
        if stop.line is not None:
            raise PrinterError(f"{stop}: {stop.resume}") from None
        raise PrinterError(f"{stop}; the G-code is ready, send it with: {stop.resume}") from None

    if json_:
        typer.echo(report.model_dump_json(indent=1))
    _summary(report, stderr_console if json_ else Console())


def _ask_next_plate(plate: "PlateFile", printer: str | None = None) -> bool:
    """Wait for Enter before streaming ``plate`` (the user takes the last plate off the bed of
    ``printer``, when a fleet names one); False when the user types q, or when there is no terminal
    to ask on (then --yes is needed)."""
    import sys

    from freeshell_fab.cli.progress import stderr_console

    if not sys.stdin.isatty():
        stderr_console.print(f"No terminal to wait on before plate {plate.plate}: pass --yes to print every plate unattended.",
                             highlight=False, soft_wrap=True)
        return False
    done = f"{printer} has printed its plate" if printer else f"Plate {plate.plate - 1} is done"
    stderr_console.print(f"{done}. Take it off, clear the bed, then press Enter to print "
                         f"plate {plate.plate} ({plate.file}), or q and Enter to stop.", highlight=False, soft_wrap=True)
    try:
        answer = input()
    except EOFError:
        return False
    return answer.strip().lower() not in ("q", "quit", "n", "no", "stop")


def _summary(report: "JobReport", console: "Console") -> None:
    """A few lines: what happened, where the folder and the report are, what to do next."""
    from freeshell_fab.progress import duration_text

    out = Path(report.out_dir)
    slicing = report.stage("slice")
    stats = slicing.metrics if slicing else {}
    print_s, grams = stats.get("estimated_seconds"), stats.get("filament_g")
    flatten = report.stage("flatten")
    networked = report.printer is not None and report.printer.baud is None
    headline = {
        "printed": ("[bold green]Printed[/]: every line was acknowledged by the printer." if not networked
                    else f"[bold green]Printed[/] on {report.printer.port}: the printer reported the job finished."),
        "dry-run": "[bold]Dry run[/]: nothing was sent.",
        "offline": f"[bold]Ready for offline printing[/]: {report.profile.printer} takes no serial stream.",
    }[report.status]
    console.print(headline, soft_wrap=True)
    summary = report.printer.summary if report.printer is not None else {}
    if summary.get("errors") or summary.get("warnings"):
        first = (summary.get("warnings") or ["?"])[0]
        console.print(f"  but the printer reported {summary.get('errors', 0)} errors, the first: {first} "
                      f"(all in {report.files.get('printer_log', 'printer.log')})", highlight=False, markup=False, soft_wrap=True)
    facts = []
    if flatten:
        facts.append(f"{flatten.metrics.get('faces')} tiles, {flatten.metrics.get('cut')} cut edges")
    plate = report.stage("plate")
    if plate and "parts" in plate.metrics:
        facts.append(f"split into {plate.metrics['parts']} parts with {plate.metrics['part_joins']} joins to snap "
                     f"({plate.metrics['new_cuts']} more cut) on {plate.metrics['plates']} plates")
    if print_s is not None:
        facts.append(f"estimated print time {duration_text(print_s)}")
    if grams is not None:
        facts.append(f"{grams:.0f} g of {report.profile.material}")
    if facts:
        console.print("  " + ", ".join(facts), highlight=False, markup=False, soft_wrap=True)
    if len(report.plates) > 1:
        for plate in report.plates:
            where = f"{plate.file} ({plate.member})" if plate.member else plate.file
            console.print(f"  plate {plate.plate}: {where}, parts {', '.join(map(str, plate.parts))}, "
                          f"{plate.size_mm[0]:.0f} x {plate.size_mm[1]:.0f} mm, {duration_text(plate.estimated_seconds)}",
                          highlight=False, markup=False, soft_wrap=True)
    for check in report.checks:
        if check.severity == "warning" and not check.passed:
            console.print(f"  warning: {check.message}", highlight=False, markup=False, soft_wrap=True)
    if report.offline is not None:
        for step in report.offline.instructions:
            console.print(f"  - {step}", highlight=False, markup=False, soft_wrap=True)
    console.print(f"  job folder: {out}", highlight=False, markup=False, soft_wrap=True)
    console.print(f"  report:     {out / report.files['report']}", highlight=False, markup=False, soft_wrap=True)
    if report.heating:
        console.print(f"  then heat it in {report.heating.bath_temperature_c:g} C water for at least "
                      f"{report.heating.minimum_minutes:g} min (steps in the report)", highlight=False, markup=False, soft_wrap=True)
