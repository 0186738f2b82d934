"""The whole job in one call: mesh -> layout -> plate -> G-code -> printer, into one job folder.

:func:`run_job` runs every stage in order and writes each stage's file into the job folder as soon
as the stage finished, through the atomic writers (a final name only ever holds a complete file):

==================  =====================================================================
``target.obj``      the scaled, remeshed target shell (mm)
``layout.json``     the flattened layout (``freeshell-layout/1``) and ``layout.svg``, its picture
``plate.3mf``       the flat plate, objects ``tiles`` and ``connectors``
``plate.gcode``     the G-code (``plate.gcode.3mf`` for a printer that cannot stream, e.g. an X1)
``printer.log``     the printer session (or why nothing was sent)
``report.html``     one self-contained page: picture, metrics, heating instructions, session
``job.json``        the :class:`JobReport` (also written, with the error, when a stage fails)
==================  =====================================================================

Checks run before a single line is sent: the plate fits the bed, every retained connector's
needed shrink is within the material's rate at the bath temperature, and the printer can stream
(if not, the offline file and how to print it are the job's result, not an error). A failing
stage raises its :class:`~freeshell_fab.errors.FreeshellError`; the files of the stages that
finished stay, and ``job.json`` records where and why the job stopped.

The module has no UI: progress goes through ``progress_factory(stage_title)``, a context manager
yielding a :data:`~freeshell_fab.progress.ProgressCallback` (the CLI passes its rich
``stage_progress``).

Example
-------
>>> from freeshell_fab.profiles import resolve_profile
>>> report = run_job("mask.obj", resolve_profile("mk4-pla"), "mask-job", port="mock://")
>>> report.status, report.printer.summary["lines_acked"]
('printed', 234521)
"""

from __future__ import annotations

import dataclasses
import os
import shlex
import time
from contextlib import nullcontext
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

from freeshell_fab.errors import FreeshellError, LayoutError, PlateError, PrinterError
from freeshell_fab.fileio import write_text_atomic
from freeshell_fab.job.instructions import heating_instructions, offline_instructions
from freeshell_fab.job.model import (
    JOB_FILES,
    STAGE_TITLES,
    Check,
    JobError,
    JobReport,
    OfflinePrint,
    PrinterSession,
    ProfileSummary,
    ProgressFactory,
    StageReport,
)
from freeshell_fab.progress import ProgressCallback, no_progress

if TYPE_CHECKING:
    from freeshell_fab.layout import Layout
    from freeshell_fab.mesh import MeshOptions
    from freeshell_fab.profiles import Profile


def run_job(
    mesh_path: str | os.PathLike,
    profile: "Profile",
    out_dir: str | os.PathLike,
    port: str = "mock://",
    baud: int | None = None,
    dry_run: bool = False,
    mesh_options: "MeshOptions | None" = None,
    progress_factory: ProgressFactory | None = None,
) -> JobReport:
    """Run the whole FreeShell job on one mesh and write the job folder.

    Parameters
    ----------
    mesh_path : the target shell (OBJ, STL, PLY, OFF, 3MF); units mm unless ``mesh_options`` scale it.
    profile : the resolved printer + material + process profile.
    out_dir : the job folder (created if needed).
    port : a device path or pyserial URL (``mock://`` is the embedded mock Marlin).
    baud : serial speed (bit/s); None uses the printer profile's ``baud_rate``.
    dry_run : do everything except sending to the printer.
    mesh_options : scaling and remeshing; its edge length defaults to ``process.edge_length_mm``.
    progress_factory : ``factory(stage_title)`` -> context manager yielding a progress callback.

    Returns
    -------
    JobReport, also saved as ``out_dir/job.json``. Status ``printed`` (every line acknowledged),
    ``dry-run`` or ``offline`` (the printer cannot stream: the G-code archive and instructions).

    Raises
    ------
    The failing stage's FreeshellError (MeshError, ProfileError, LayoutError, PlateError,
    SliceError, PrinterError), after recording it in ``job.json``; the error carries the
    stopped job's report as ``.job_report`` (``.printer.resume_command`` continues a print).

    Example
    -------
    >>> report = run_job("mask.obj", resolve_profile("x1-pla"), "mask-job")
    >>> report.status, report.offline.file
    ('offline', 'plate.gcode.3mf')
    """
    from freeshell_fab.mesh import MeshOptions

    started = time.perf_counter()
    mesh_path = Path(mesh_path)
    out = Path(out_dir)
    options = mesh_options or MeshOptions()
    edge_is_ours = options.remesh and options.edge_mm is None and options.faces is None
    options = _with_profile_edge(options, profile)
    factory = progress_factory or (lambda title: nullcontext(no_progress))
    _refuse_overwriting_input(mesh_path, out)

    report = JobReport(
        started_utc=datetime.now(timezone.utc).isoformat(timespec="seconds"),
        mesh=str(mesh_path),
        out_dir=str(out),
        profile=_profile_summary(profile),
        mesh_options=dataclasses.asdict(options),
        dry_run=dry_run,
    )
    job = _Job(report, out, factory)
    try:
        prepared = job.run("mesh", lambda p: _mesh_stage(job, mesh_path, options, profile if edge_is_ours else None, p))
        layout = job.run("flatten", lambda p: _flatten_stage(job, prepared, profile, p))
        report.heating = heating_instructions(layout, profile)
        job.check_shrink(layout, profile)
        plate = job.run("plate", lambda p: _plate_stage(job, layout, profile, p))
        job.check_fits_bed(plate, profile)
        job.run("slice", lambda p: _slice_stage(job, plate, profile, p))
        gcode_name = report.files["gcode"]
        if not profile.printer.can_stream:
            job.add_check("can_stream", False, f"{profile.printer.name} takes no serial stream: "
                          f"{gcode_name} is written for offline printing instead")
            report.offline = offline_instructions(profile, job.out / gcode_name, port, reason="can_stream")
            _write_log(job, _offline_log(report.offline))
            report.status = "offline"
        else:
            job.add_check("can_stream", True, f"{profile.printer.name} streams over {port}")
            if dry_run:
                report.offline = offline_instructions(profile, job.out / gcode_name, port, reason="dry_run")
                _write_log(job, _offline_log(report.offline))
                report.status = "dry-run"
            else:
                job.run("send", lambda p: _send_stage(job, profile, port, baud, p))
                report.status = "printed"
    except FreeshellError as error:
        report.status = "failed"
        report.error = JobError(stage=job.current, kind=type(error).__name__, message=str(error))
        error.job_report = report  # the caller's view of the stopped job (e.g. the resume command)
        if job.folder_open:  # a mesh that cannot be used leaves no folder behind
            job.finish(started, with_html=report.stage("slice") is not None)
        raise
    job.finish(started, with_html=True)
    return report


# --- internals -------------------------------------------------------------------------------


class _Job:
    """Bookkeeping shared by the stages: the report, the folder, the current stage, progress."""

    def __init__(self, report: JobReport, out: Path, factory: ProgressFactory):
        self.report, self.out, self.factory = report, out, factory
        self.current = "start"
        self.layout: "Layout | None" = None
        self.folder_open = False

    def open_folder(self) -> None:
        """Create the job folder and remove an earlier job's files from it."""
        self.out.mkdir(parents=True, exist_ok=True)
        for name in JOB_FILES.values():
            (self.out / name).unlink(missing_ok=True)
        self.folder_open = True

    def path(self, role: str) -> Path:
        return self.out / JOB_FILES[role]

    def wrote(self, role: str) -> None:
        """Record that the file for ``role`` now exists under its final name."""
        self.report.files[role] = JOB_FILES[role]

    def run(self, name: str, body: Callable[[ProgressCallback], Any]) -> Any:
        """Run stage ``name`` under its progress display; record its time and files."""
        self.current = name
        before = set(self.report.files)
        start = time.perf_counter()
        with self.factory(STAGE_TITLES[name]) as progress:
            result, metrics = body(progress)
        self.report.stages.append(StageReport(
            name=name,
            seconds=round(time.perf_counter() - start, 3),
            files=[self.report.files[r] for r in self.report.files if r not in before],
            metrics=metrics,
        ))
        return result

    def add_check(self, name: str, passed: bool, message: str) -> None:
        self.report.checks.append(Check(name=name, passed=passed, message=message))

    def check_shrink(self, layout: "Layout", profile: "Profile") -> None:
        """Every retained connector's needed shrink in [0, the material's rate] (else LayoutError for a
        negative need, ProfileError for a material that shrinks too little)."""
        from freeshell_fab.flatten.targets import unjoinable_advice
        from freeshell_fab.profiles.checks import check_material_shrink

        self.current = "check"
        needed = float(layout.metrics.get("required_shrink_max", 0.0))
        least = float(layout.metrics.get("required_shrink_min", 0.0))
        if least < 0.0:  # a connector already shorter than folded: its tiles collide before closing
            message = (f"layout: a retained connector needs a negative shrink ({least:.3f}): its tiles "
                       "meet before the shell is folded; remesh to another --edge or cut more (--set process.cutting_rate=0.2)")
            self.add_check("shrink", False, message)
            raise LayoutError(message)
        try:
            check_material_shrink(profile, needed)
        except FreeshellError as error:
            groups = int(layout.metrics.get("joinable_groups", 1))
            if groups > 1:  # no gap fixes this: say what does
                error = type(error)(f"{error}; {unjoinable_advice(groups, profile.process.tile_thickness_mm)}")
            self.add_check("shrink", False, str(error))
            raise error
        self.add_check("shrink", True, f"connectors need at most {needed:.3f}; "
                       f"{profile.material.name} shrinks {self.report.profile.material_shrink_rate:.3f} "
                       f"at {profile.process.bath_temperature_c:g} C")

    def check_fits_bed(self, plate: Any, profile: "Profile") -> None:
        """The plate's footprint inside the bed less its margin (else PlateError)."""
        self.current = "check"
        xmin, ymin, xmax, ymax = plate.metrics.bbox_mm
        width, depth = xmax - xmin, ymax - ymin
        printer = profile.printer
        usable_x = printer.bed_x_mm - 2 * printer.bed_margin_mm
        usable_y = printer.bed_y_mm - 2 * printer.bed_margin_mm
        if not plate.metrics.fits_bed:
            message = (f"plate is {width:.1f} x {depth:.1f} mm but {printer.name}'s bed takes "
                       f"{usable_x:.1f} x {usable_y:.1f} mm inside its {printer.bed_margin_mm:g} mm margin "
                       f"(over by {max(width - usable_x, 0):.1f} x {max(depth - usable_y, 0):.1f} mm); "
                       "scale the mesh down (--size) or use a larger printer")
            self.add_check("fits_bed", False, message)
            raise PlateError(message)
        self.add_check("fits_bed", True, f"plate {width:.1f} x {depth:.1f} mm on a "
                       f"{printer.bed_x_mm:g} x {printer.bed_y_mm:g} mm bed")

    def finish(self, started: float, with_html: bool) -> None:
        """Write report.html (when the geometry is complete) and job.json."""
        from freeshell_fab.job.report import render_report

        self.report.seconds = round(time.perf_counter() - started, 3)
        if with_html:
            svg = self.path("layout_svg").read_text(encoding="utf-8") if "layout_svg" in self.report.files else ""
            self.report.files["report"] = JOB_FILES["report"]  # listed on the page it is
            self.report.files["job"] = JOB_FILES["job"]
            write_text_atomic(self.path("report"), render_report(self.report, svg, self.layout))
        self.report.files["job"] = JOB_FILES["job"]
        write_text_atomic(self.path("job"), self.report.model_dump_json(indent=1))


def _mesh_stage(job: _Job, mesh_path: Path, options: "MeshOptions", profile: "Profile | None",
                progress: ProgressCallback) -> tuple[Any, dict]:
    """Prepare the target; with ``profile`` (the edge length is the profile's, not the user's) an
    edge length whose tiles connectors within the rate can join (:func:`_joinable_mesh`)."""
    from freeshell_fab.mesh import prepare_mesh, save_mesh

    if profile is None:
        prepared, metrics = prepare_mesh(mesh_path, options, progress=progress), {}
    else:
        prepared, metrics = _joinable_mesh(mesh_path, options, profile, progress)
    job.open_folder()
    save_mesh(job.path("target"), prepared.vertices, prepared.faces)
    job.wrote("target")
    return prepared, {**prepared.stats.model_dump(), **metrics}


#: edge lengths tried, as factors of the profile's, nearest first
_EDGE_FACTORS = (1.0, 11 / 12, 13 / 12, 10 / 12, 14 / 12, 9 / 12, 15 / 12)


def _joinable_mesh(mesh_path: Path, options: "MeshOptions", profile: "Profile",
                   progress: ProgressCallback) -> tuple[Any, dict]:
    """Remesh at the profile's edge length, or else at the nearest of :data:`_EDGE_FACTORS` x it
    whose folds connectors within the material's rate can join (one joinable group, see
    :func:`~freeshell_fab.flatten.targets.joinable_groups`). On the example mask 12 mm edges
    leave 4 groups (a one-tile strip between an eye hole and the edge folds too sharply) and
    11 mm leave 1. Returns (prepared mesh, metrics: the edge used and the groups at each edge
    tried); the profile's edge when none is joinable (the shrink check then says why)."""
    from freeshell_fab.flatten.targets import joinable_groups
    from freeshell_fab.flatten.tiles import build_tile_graph
    from freeshell_fab.mesh import prepare_mesh

    tried, first = {}, None
    for factor in _EDGE_FACTORS:
        trial = dataclasses.replace(options, edge_mm=options.edge_mm * factor)
        prepared = prepare_mesh(mesh_path, trial, progress=progress)
        groups = joinable_groups(build_tile_graph(prepared.vertices, prepared.faces), profile.shrink_rate(),
                                 profile.process.tile_thickness_mm)[0]
        tried[f"{trial.edge_mm:.1f}"] = groups
        first = first or (prepared, trial)
        if groups == 1:
            break
    else:
        prepared, trial = first
    if trial.edge_mm != options.edge_mm:
        progress(1.0, f"{len(prepared.faces)} faces at {trial.edge_mm:.1f} mm edges ({options.edge_mm:g} mm left "
                      f"{tried[f'{options.edge_mm:.1f}']} tile groups no connector can join)")
    return prepared, {"edge_mm": trial.edge_mm, "joinable_groups_by_edge_mm": tried}


def _flatten_stage(job: _Job, prepared: Any, profile: "Profile", progress: ProgressCallback) -> tuple[Any, dict]:
    from freeshell_fab.flatten import flatten_mesh
    from freeshell_fab.flatten.svg import layout_svg
    from freeshell_fab.layout import save_layout

    layout = flatten_mesh(prepared, profile, progress=progress)
    job.layout = layout
    save_layout(layout, job.path("layout"))
    job.wrote("layout")
    write_text_atomic(job.path("layout_svg"), layout_svg(layout))
    job.wrote("layout_svg")
    return layout, {**layout.params, **layout.metrics}


def _plate_stage(job: _Job, layout: "Layout", profile: "Profile", progress: ProgressCallback) -> tuple[Any, dict]:
    from freeshell_fab.plate import build_plate, save_plate

    plate = build_plate(layout, profile)
    save_plate(plate, job.path("plate"))
    job.wrote("plate")
    progress(1.0, f"{plate.metrics.tiles} tiles, {plate.metrics.connectors} connectors")
    return plate, plate.metrics.model_dump()


def _slice_stage(job: _Job, plate: Any, profile: "Profile", progress: ProgressCallback) -> tuple[Any, dict]:
    from freeshell_fab.slicer import save_gcode, slice_plate, write_gcode

    toolpaths = slice_plate(plate, profile, progress=progress)
    program = write_gcode(toolpaths, profile)
    role = "gcode" if profile.printer.can_stream else "gcode_3mf"
    save_gcode(program, job.path(role), profile)
    job.report.files["gcode"] = JOB_FILES[role]
    metrics = _model_dict(program.stats)
    metrics.update(
        tile_layers=sum(layer.kind == "tile" for layer in toolpaths.layers),
        connector_layers=sum(layer.kind == "connector" for layer in toolpaths.layers),
        solid_volume_mm3=toolpaths.solid_volume_mm3,
        slicing_seconds=toolpaths.seconds,
    )
    return program, metrics


def simulated_as(port: str, printer: Any) -> str:
    """The port, with the simulated printer (``mock://``) given the profile printer's volume
    when the URL sets none: the mock's soft endstops are a 256 mm cube by default, so a job for
    a 500 mm bed streamed to it drew 310,791 'Move out of range' errors.

    >>> simulated_as("mock://", resolve_profile("cr10-s5-pla").printer)
    'mock://?bed=500x500x500'
    """
    if not port.startswith("mock://") or "bed=" in port:
        return port
    volume = f"bed={printer.bed_x_mm:g}x{printer.bed_y_mm:g}x{printer.max_z_mm:g}"
    return f"{port}{'&' if '?' in port else '?'}{volume}"


def _send_stage(job: _Job, profile: "Profile", port: str, baud: int | None,
                progress: ProgressCallback) -> tuple[Any, dict]:
    from freeshell_fab.printer import stream_gcode

    baud = baud or profile.printer.baud_rate
    port = simulated_as(port, profile.printer)
    gcode = job.path("gcode")
    session = PrinterSession(port=port, baud=baud, status="failed", log_file=JOB_FILES["printer_log"])
    job.report.printer = session

    def on_status(status: Any) -> None:
        eta = f", {status.eta_s / 60:.0f} min left" if status.eta_s is not None else ""
        progress(status.percent / 100.0, f"layer {status.layer}/{status.layers}{eta}")

    try:
        # the compact session log: summary, every error and resend in context, the last lines
        result = stream_gcode(gcode, port, baud=baud, progress=on_status, compact_log_path=job.path("printer_log"))
    except PrinterError as error:
        stopped = getattr(error, "report", None)  # absent when the port never opened
        session.error = str(error)
        resume = []
        if stopped is not None:
            session.summary = _model_dict(stopped)
            resume = stopped.resume_hint.split() if stopped.resume_hint else []
        session.resume_command = shlex.join(
            ["freeshell-fab", "send", str(gcode), "--port", port, "--baud", str(baud), *resume])
        if job.path("printer_log").exists():
            job.wrote("printer_log")
        else:  # the port never opened, so the streamer has no session to log
            _write_log(job, f"# {port} at {baud} baud: {error}\n")
        raise
    job.wrote("printer_log")
    session.status = "completed"
    session.summary = _model_dict(result)
    return result, session.summary


def _write_log(job: _Job, text: str) -> None:
    write_text_atomic(job.path("printer_log"), text)
    job.wrote("printer_log")


def _offline_log(offline: OfflinePrint) -> str:
    return f"# nothing sent: {offline.reason}\n# print {offline.file} offline:\n" + "".join(
        f"#   {step}\n" for step in offline.instructions)


def _model_dict(value: Any) -> dict[str, Any]:
    """A stage result's metrics as a plain dict (pydantic model, dataclass or dict)."""
    if hasattr(value, "model_dump"):
        return value.model_dump(mode="json")
    if dataclasses.is_dataclass(value):
        return dataclasses.asdict(value)
    return dict(value)


def _profile_summary(profile: "Profile") -> ProfileSummary:
    rate = profile.material.shrink_rate_at(profile.process.bath_temperature_c)
    return ProfileSummary(
        name=profile.name,
        printer=profile.printer.name,
        printer_flavor=profile.printer.flavor,
        can_stream=profile.printer.can_stream,
        material=profile.material.name,
        material_vendor=profile.material.vendor,
        bath_temperature_c=profile.process.bath_temperature_c,
        material_shrink_rate=rate,
        usable_shrink_rate=rate - profile.process.shrink_safety_margin,
    )


def _with_profile_edge(options: "MeshOptions", profile: "Profile") -> "MeshOptions":
    """The profile's remeshing edge length when the user asked for neither an edge nor a count."""
    if options.remesh and options.edge_mm is None and options.faces is None:
        return dataclasses.replace(options, edge_mm=profile.process.edge_length_mm)
    return options


def _refuse_overwriting_input(mesh_path: Path, out: Path) -> None:
    from freeshell_fab.errors import MeshError

    mesh = mesh_path.resolve()
    for name in JOB_FILES.values():
        if (out / name).resolve() == mesh:
            raise MeshError(f"{mesh_path}: the job would overwrite its own input; rename it or choose another --out")
