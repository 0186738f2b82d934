"""``freeshell-fab print``: the whole job in one command, into a job folder with a report.

Example
-------
$ freeshell-fab print mask.obj --profile mk4-pla --port mock:// --out mask-job
$ freeshell-fab print mask.obj --profile x1-pla        # writes mask-job/plate.gcode.3mf for the SD card
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Optional

import typer

from freeshell_fab.cli.options import (
    DEFAULT_PRESET,
    EdgeOpt,
    FacesOpt,
    JsonOpt,
    MaterialOpt,
    NoRemeshOpt,
    PrinterOpt,
    ProfileOpt,
    ProfilesDirOpt,
    ScaleOpt,
    SetOpt,
    SizeOpt,
    TemperatureOpt,
    mesh_options,
    profile_from_options,
)

if TYPE_CHECKING:
    from rich.console import Console

    from freeshell_fab.job import JobReport

_LINK = "Printer link"

PortOpt = Annotated[
    str,
    typer.Option("--port", metavar="URL", help="Device path (/dev/ttyACM0), pyserial URL, or mock:// (the embedded mock Marlin).", rich_help_panel=_LINK),
]
BaudOpt = Annotated[
    Optional[int],
    typer.Option("--baud", metavar="N", help="Serial speed in bit/s (default: the printer profile's, e.g. 115200).", rich_help_panel=_LINK),
]
DryRunOpt = Annotated[
    bool,
    typer.Option("--dry-run", help="Do everything but sending: the job folder is complete, the printer untouched.", rich_help_panel=_LINK),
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
    port: PortOpt = "mock://",
    baud: BaudOpt = None,
    dry_run: DryRunOpt = False,
    out: OutOpt = None,
    json_: JsonOpt = False,
) -> None:
    """Run the whole job: mesh -> layout -> plate -> G-code -> printer, with a report.

    Before a line is sent: the plate must fit the bed, the material must shrink enough for every connector.

    A printer that cannot stream (a Bambu X1) gets a .gcode.3mf to print from its SD card or Bambu Studio.

    The job folder holds target.obj, layout.json, layout.svg, plate.3mf, the G-code, printer.log, report.html, job.json.
    """
    from rich.console import Console

    from freeshell_fab.cli.progress import stage_progress, stderr_console
    from freeshell_fab.errors import PrinterError
    from freeshell_fab.job import run_job

    resolved = profile_from_options(profile, printer, material, set_, profiles_dir, temperature)
    options = mesh_options(size, scale, edge, faces, no_remesh)
    out_dir = out if out is not None else Path(f"{mesh.stem}-job")
    try:
        report = run_job(mesh, resolved, out_dir, port=port, baud=baud, dry_run=dry_run,
                         mesh_options=options, progress_factory=stage_progress)
    except PrinterError as error:
        session = error.job_report.printer if hasattr(error, "job_report") else None
        if session is None or session.resume_command is None:
            raise
        if "--resume-from-line" in session.resume_command:
            raise PrinterError(f"{error}: {session.resume_command}") from None
        raise PrinterError(f"{error}; the G-code is ready, send it with: {session.resume_command}") from None

    if json_:
        typer.echo(report.model_dump_json(indent=1))
    _summary(report, stderr_console if json_ else Console())


def _summary(report: "JobReport", console: "Console") -> None:
    """A few lines: what happened, where the folder and the report are, what to do next."""
    from freeshell_fab.job.report import duration_text

    out = Path(report.out_dir)
    slicing = report.stage("slice")
    stats = slicing.metrics if slicing else {}
    print_s, grams = stats.get("estimated_seconds"), stats.get("filament_g")
    flatten = report.stage("flatten")
    headline = {
        "printed": "[bold green]Printed[/]: every line was acknowledged by the printer.",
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
    if print_s is not None:
        facts.append(f"estimated print time {duration_text(print_s)}")
    if grams is not None:
        facts.append(f"{grams:.0f} g of {report.profile.material}")
    if facts:
        console.print("  " + ", ".join(facts), highlight=False, markup=False, soft_wrap=True)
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
