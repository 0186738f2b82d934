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

A layout too large for the bed (or for ``max_plate_mm``) is split into parts that each fit
(:func:`~freeshell_fab.plate.split.fit_layout`; ``layout.json`` records the parts and their joins),
the parts are packed on plates, ``plate.3mf`` holds one build item per plate and each plate gets
its own G-code: ``plate1.gcode``, ``plate2.gcode``, ... (one ``plate.gcode.3mf`` with
``Metadata/plate_<k>.gcode`` for a Bambu printer). ``JobReport.plates`` lists them in printing
order; ``print`` streams them one after the other, asking ``next_plate`` before each next one.

Checks run before a single line is sent: every plate fits the bed, every retained connector's
needed shrink is within the material's rate at the bath temperature, and the printer can stream
(if not, the offline file and how to print it are the job's result, not an error). The layout's
simulated prints (the material's scatter, the printer's XY tolerance, the bath's +-1 C) give the
chance that every connector closes: below 95 % the job warns and goes on. A failing
stage raises its :class:`~freeshell_fab.errors.FreeshellError`; the files of the stages that
finished stay, and ``job.json`` records where and why the job stopped.

The module has no UI: progress goes through ``progress_factory(stage_title)``, a context manager
yielding a :data:`~freeshell_fab.progress.ProgressCallback` (the CLI passes its rich
``stage_progress``).

Example
-------
>>> from freeshell_fab.mesh import MeshOptions
>>> from freeshell_fab.profiles import resolve_profile
>>> report = run_job("mask.obj", resolve_profile("mk4-pla"), "job", port="mock://", mesh_options=MeshOptions(faces=241))
>>> summary = report.printer.summary   # every line acknowledged (275,831 of them here)
>>> report.status, summary["lines_acked"] == summary["lines_total"] > 200_000
('printed', True)
"""

from __future__ import annotations

import dataclasses
import os
import time
from contextlib import nullcontext
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

from freeshell_fab.errors import FreeshellError, LayoutError, OutputError, PlateError
from freeshell_fab.fileio import check_writable, make_folder, write_text_atomic
from freeshell_fab.job.instructions import heating_instructions, offline_instructions
from freeshell_fab.job.model import (
    JOB_FILES,
    PLATE_GCODE_PATTERN,
    STAGE_TITLES,
    Check,
    ClosingDesign,
    JobError,
    JobReport,
    OfflinePrint,
    PlateFile,
    PrinterSession,
    ProfileSummary,
    StageReport,
)
from freeshell_fab.progress import ProgressCallback, ProgressFactory, no_progress

if TYPE_CHECKING:
    from freeshell_fab.layout import Layout
    from freeshell_fab.mesh import MeshOptions
    from freeshell_fab.network import Fleet
    from freeshell_fab.printers import Printer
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
    fleet: "Fleet | None" = None,
    max_plate_mm: tuple[float, float] | None = None,
    next_plate: Callable[[PlateFile, str | None], bool] | None = None,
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
    fleet : network printers (OctoPrint, Moonraker, Bambu) instead of ``port``: checked before
        the first stage (the file kind, exit 2; reachable, key accepted, one idle, exit 1), then
        each plate goes to the next idle one (:mod:`freeshell_fab.network`).
    max_plate_mm : the largest part (width, depth; mm) the user wants, e.g. for a small pot; the
        layout is split when it is larger (or larger than the bed).
    next_plate : ``next_plate(plate, printer)`` before a plate goes onto a bed that held the last one
        (the user clears it; ``printer`` is the network printer's label, None for the serial one);
        False stops the job there (PrintStopped with the commands that print the rest).
        None streams every plate without asking.

    Returns
    -------
    JobReport, also saved as ``out_dir/job.json``. Status ``printed`` (every line acknowledged),
    ``dry-run`` or ``offline`` (the printer cannot stream: the G-code archive and instructions).

    Raises
    ------
    The failing stage's FreeshellError (MeshError, ProfileError, LayoutError, PlateError,
    SliceError, PrinterError), after recording it in ``job.json``; a print that stopped raises
    :class:`~freeshell_fab.errors.PrintStopped`, whose ``.resume`` continues it.

    Example
    -------
    >>> report = run_job("mask.obj", resolve_profile("x1-pla"), "mask-job")
    >>> report.status, report.offline.file
    ('offline', 'plate.gcode.3mf')
    """
    from freeshell_fab.mesh import MeshOptions
    from freeshell_fab.pipeline import target_options
    from freeshell_fab.printers import SerialPrinter

    started = time.perf_counter()
    mesh_path = Path(mesh_path)
    out = Path(out_dir)
    options = mesh_options or MeshOptions()
    factory = progress_factory or (lambda title: nullcontext(no_progress))
    _refuse_overwriting_input(mesh_path, out)
    ready = _check_fleet(fleet, profile) if fleet is not None else None  # before minutes of flattening

    report = JobReport(
        started_utc=datetime.now(timezone.utc).isoformat(timespec="seconds"),
        mesh=str(mesh_path),
        out_dir=str(out),
        profile=_profile_summary(profile),
        mesh_options=dataclasses.asdict(target_options(options, profile)),
        dry_run=dry_run,
    )
    job = _Job(report, out, factory)
    try:
        prepared = job.run("mesh", lambda p: _mesh_stage(job, mesh_path, options, profile, p))
        layout = job.run("flatten", lambda p: _flatten_stage(job, prepared, profile, p))
        report.heating = heating_instructions(layout, profile)
        job.check_shrink(layout, profile)
        job.run("predict", lambda p: _predict_stage(job, layout, profile, p))
        plates = job.run("plate", lambda p: _plate_stage(job, layout, profile, p, max_plate_mm))
        if job.layout.split is not None:  # the parts change what to do after heating
            report.heating = heating_instructions(job.layout, profile)
        for plate in plates:
            job.check_fits_bed(plate, profile, len(plates))
        job.run("slice", lambda p: _slice_stage(job, plates, profile, p))
        gcode_name = report.plates[0].file
        later = [job.out / plate.file for plate in report.plates[1:] if plate.file != gcode_name]
        if fleet is not None:
            job.add_check("destination", True, ready)
            if dry_run:
                report.offline = offline_instructions(profile, job.out / gcode_name, fleet.destinations[0].label,
                                                      reason="dry_run", later=later, plates=len(report.plates))
                _write_log(job, f"# checked, nothing sent: {ready}\n" + _offline_log(report.offline))
                report.status = "dry-run"
            else:
                job.run("send", lambda p: _send_stage(job, fleet, profile, p, next_plate))
                report.status = "printed"
        elif not profile.printer.can_stream:
            job.add_check("can_stream", False, f"{profile.printer.name} takes no serial stream: "
                          f"{gcode_name} is written for offline printing instead")
            report.offline = offline_instructions(profile, job.out / gcode_name, port, reason="can_stream",
                                                  later=later, plates=len(report.plates))
            _write_log(job, _offline_log(report.offline))
            report.status = "offline"
        else:
            job.add_check("can_stream", True, f"{profile.printer.name} streams over {port}")
            if dry_run:
                report.offline = offline_instructions(profile, job.out / gcode_name, port, reason="dry_run",
                                                      later=later, plates=len(report.plates))
                _write_log(job, _offline_log(report.offline))
                report.status = "dry-run"
            else:
                printer = SerialPrinter(simulated_as(port, profile.printer), baud or profile.printer.baud_rate)
                job.run("send", lambda p: _send_stage(job, printer, profile, p, next_plate))
                report.status = "printed"
    except FreeshellError as error:
        report.status = "failed"
        report.error = JobError(stage=job.current, kind=type(error).__name__, message=str(error))
        if job.folder_open:  # a mesh that cannot be used leaves no folder behind
            try:
                job.finish(started, with_html=report.stage("slice") is not None)
            except OutputError:  # the disk that refused the stage's file refuses the report too
                pass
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
        self.prediction: Any = None  # the TolerancePrediction, for the report's 3D view
        self.folder_open = False

    def open_folder(self) -> None:
        """Create the job folder and remove an earlier job's files from it."""
        make_folder(self.out)
        for name in JOB_FILES.values():
            check_writable(self.out / name)  # a folder or a read-only file in the way: say so, keep it
        for name in JOB_FILES.values():
            try:
                (self.out / name).unlink(missing_ok=True)
            except OSError as error:
                raise OutputError(f"{self.out / name}: cannot remove an earlier job's file: {error.strerror}") from None
        for old in self.out.glob(PLATE_GCODE_PATTERN.format("[0-9]*")):  # an earlier job's plates
            check_writable(old)
            old.unlink(missing_ok=True)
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

    def add_check(self, name: str, passed: bool, message: str, severity: str = "error") -> None:
        self.report.checks.append(Check(name=name, passed=passed, message=message, severity=severity))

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

    def check_fits_bed(self, plate: Any, profile: "Profile", plates: int = 1) -> None:
        """The plate's footprint inside the bed less its margin (else PlateError); ``plates`` the
        job's plate count (the message names the plate when there are several)."""
        self.current = "check"
        xmin, ymin, xmax, ymax = plate.metrics.bbox_mm
        width, depth = xmax - xmin, ymax - ymin
        printer = profile.printer
        usable_x, usable_y = printer.usable_bed_mm
        if not plate.metrics.fits_bed:
            message = (f"plate is {width:.1f} x {depth:.1f} mm but {printer.name}'s bed takes "
                       f"{usable_x:.1f} x {usable_y:.1f} mm inside its {printer.bed_margin_mm:g} mm margin "
                       f"(over by {max(width - usable_x, 0):.1f} x {max(depth - usable_y, 0):.1f} mm); "
                       "scale the mesh down (--size) or use a larger printer")
            self.add_check("fits_bed", False, message)
            raise PlateError(message)
        which = f"plate {plate.index} of {plates} (parts {', '.join(map(str, plate.parts))})" if plates > 1 else "plate"
        self.add_check("fits_bed", True, f"{which} {width:.1f} x {depth:.1f} mm on a "
                       f"{printer.bed_x_mm:g} x {printer.bed_y_mm:g} mm bed")

    def finish(self, started: float, with_html: bool) -> None:
        """Write report.html (when the geometry is complete) and job.json."""
        from freeshell_fab.job.report import render_report

        self.report.seconds = round(time.perf_counter() - started, 3)
        if with_html:
            svg = self.path("layout_svg").read_text(encoding="utf-8") if "layout_svg" in self.report.files else ""
            self.report.files["report"] = JOB_FILES["report"]  # listed on the page it is
            self.report.files["job"] = JOB_FILES["job"]
            write_text_atomic(self.path("report"), render_report(self.report, svg, self.layout, self.prediction))
        self.report.files["job"] = JOB_FILES["job"]
        write_text_atomic(self.path("job"), self.report.model_dump_json(indent=1))


def _mesh_stage(job: _Job, mesh_path: Path, options: "MeshOptions", profile: "Profile",
                progress: ProgressCallback) -> tuple[Any, dict]:
    """Prepare the target (:func:`~freeshell_fab.pipeline.prepare_target`: with the profile's
    edge, one whose tiles connectors within the rate can join), then open the folder and save it."""
    from freeshell_fab.mesh import save_mesh
    from freeshell_fab.pipeline import prepare_target

    target = prepare_target(mesh_path, options, profile, progress)
    job.open_folder()
    save_mesh(job.path("target"), target.prepared.vertices, target.prepared.faces)
    job.wrote("target")
    return target.prepared, target.metrics()


def _flatten_stage(job: _Job, prepared: Any, profile: "Profile", progress: ProgressCallback) -> tuple[Any, dict]:
    from freeshell_fab.flatten import flatten_mesh
    from freeshell_fab.flatten.svg import layout_svg
    from freeshell_fab.layout import save_layout

    layout = flatten_mesh(prepared, profile, progress=progress)
    job.layout = layout
    if "closing" in layout.metrics:
        job.report.closing = ClosingDesign.model_validate(layout.metrics["closing"])
    save_layout(layout, job.path("layout"))
    job.wrote("layout")
    write_text_atomic(job.path("layout_svg"), layout_svg(layout))
    job.wrote("layout_svg")
    return layout, {**layout.params, **layout.metrics}


def _predict_stage(job: _Job, layout: "Layout", profile: "Profile", progress: ProgressCallback) -> tuple[Any, dict]:
    """Simulated prints of the layout (:func:`~freeshell_fab.fidelity.tolerances.predict_tolerances`);
    a warning check, not a refusal, when every connector closes in fewer than 95 % of them."""
    from freeshell_fab.fidelity.tolerances import CLOSE_WARNING, predict_tolerances

    result = predict_tolerances(layout, profile, progress=progress)
    job.prediction, job.report.prediction = result, result.metrics
    m = result.metrics
    job.add_check("closing", m.all_close_probability >= CLOSE_WARNING, result.warning or result.verdict, severity="warning")
    return result, {"mean_mm": result.nominal.metrics.mean_mm, "max_mm": result.nominal.metrics.max_mm,
                    "all_close_probability": m.all_close_probability, "expected_open": m.expected_open,
                    "samples": m.samples}


def _plate_stage(job: _Job, layout: "Layout", profile: "Profile", progress: ProgressCallback,
                 max_plate_mm: tuple[float, float] | None = None) -> tuple[Any, dict]:
    """Split the layout into parts when it does not fit the bed (or ``max_plate_mm``), rewriting
    ``layout.json`` and ``layout.svg`` with the parts, then build and save the plates."""
    from freeshell_fab.flatten.svg import layout_svg
    from freeshell_fab.layout import save_layout
    from freeshell_fab.pipeline import plate_layout
    from freeshell_fab.plate import save_plates

    def save_split(split: "Layout") -> None:
        job.layout = split
        save_layout(split, job.path("layout"))
        write_text_atomic(job.path("layout_svg"), layout_svg(split))

    built = plate_layout(layout, profile, max_plate_mm, progress, on_split=save_split)
    plates = built.plates
    save_plates(plates, job.path("plate"))
    job.wrote("plate")
    tiles, connectors = sum(p.metrics.tiles for p in plates), sum(p.metrics.connectors for p in plates)
    if len(plates) == 1:
        progress(1.0, f"{tiles} tiles, {connectors} connectors")
        return plates, plates[0].metrics.model_dump()
    progress(1.0, f"{len(plates)} plates, {tiles} tiles, {connectors} connectors")
    metrics = _plates_metrics([p.metrics.model_dump() for p in plates], ("tiles", "connectors", "interlocks",
                              "interlocks_shortened", "interlocks_skipped", "tile_volume_mm3", "connector_volume_mm3"))
    metrics.update(parts=built.parts, part_joins=built.joins,
                   new_cuts=int(built.layout.metrics["cut"] - job.report.stage("flatten").metrics["cut"]))
    return plates, metrics


def _plates_metrics(per_plate: list[dict], summed: tuple[str, ...]) -> dict:
    """A multi-plate stage's metrics: ``plates``, the ``summed`` ones added up, and every plate's own."""
    totals = {key: sum(m[key] for m in per_plate) for key in summed}
    return {"plates": len(per_plate), **totals, "per_plate": per_plate}


def _slice_stage(job: _Job, plates: list, profile: "Profile", progress: ProgressCallback) -> tuple[Any, dict]:
    from freeshell_fab.pipeline import slice_plates
    from freeshell_fab.slicer import save_gcode, save_gcode_plates

    sliced = slice_plates(plates, profile, progress)
    programs, per_plate = [s.program for s in sliced], [s.metrics() for s in sliced]
    role = "gcode" if profile.printer.can_stream else "gcode_3mf"
    if len(programs) == 1:  # the one-plate path, as it always was
        save_gcode(programs[0], job.path(role), profile)
        names = [JOB_FILES[role]]
    else:
        names = [Path(name).name for name in save_gcode_plates(programs, job.path(role), profile)]
    archive = names[0].lower().endswith(".gcode.3mf")
    for index, (plate, program) in enumerate(zip(plates, programs), 1):
        name = names[0] if archive else names[index - 1]
        xmin, ymin, xmax, ymax = plate.metrics.bbox_mm
        job.report.plates.append(PlateFile(
            plate=index, file=name, member=f"Metadata/plate_{index}.gcode" if archive else None, parts=list(plate.parts),
            tiles=plate.metrics.tiles, size_mm=(round(xmax - xmin, 3), round(ymax - ymin, 3)),
            estimated_seconds=round(program.stats.estimated_seconds, 1), filament_g=round(program.stats.filament_g, 3)))
    if len(names) == 1:
        job.report.files["gcode"] = names[0]
    else:
        for index, name in enumerate(names, 1):
            job.report.files[f"gcode_plate{index}"] = name
    if len(plates) == 1:
        return programs[0], per_plate[0]
    metrics = _plates_metrics(per_plate, ("estimated_seconds", "filament_mm", "filament_g", "extruded_mm3", "lines",
                                          "retracts", "solid_volume_mm3", "slicing_seconds"))
    metrics["flavor"] = per_plate[0]["flavor"]
    return programs, metrics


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


def _send_stage(job: _Job, printer: "Printer", profile: "Profile", progress: ProgressCallback,
                next_plate: Callable[..., bool] | None) -> tuple[Any, dict]:
    """Every plate to ``printer`` (:mod:`freeshell_fab.printers`), followed to its end; printer.log
    is the session, saved after every plate. ``next_plate(plate, printer label or None)`` is asked
    before a plate goes onto a bed that held the last one (None: never asked). A stop raises
    PrintStopped with the command that prints the rest (also in ``job.json``)."""
    from freeshell_fab.errors import PrintStopped
    from freeshell_fab.printers import PrintFile, SessionLog, resume_command

    files = job.report.plates
    # a multi-plate Bambu archive holds every plate: the printer is told which member to print
    plates = [PrintFile(job.out / p.file, p.plate if p.member else 1) for p in files]
    asked = None if next_plate is None else (lambda index, where: next_plate(files[index], where))
    session = PrinterSession(port=printer.label, baud=printer.baud, status="failed", log_file=JOB_FILES["printer_log"])
    job.report.printer = session
    log = SessionLog(job.path("printer_log"))
    try:
        results = printer.print_plates(plates, lambda status: progress(status.percent / 100.0, status.text()),
                                       log, bed=_bed(profile), next_plate=asked)
    except PrintStopped as stop:
        for file, result in zip(files, stop.results):
            if result.status != "not sent":
                file.status = "printed" if result.status == "completed" else "failed"
        session.error = str(stop)
        session.summary = printer.summary(stop.results)
        session.resume_command = resume_command(printer, plates, stop)
        log.section(f"# stopped: {stop}\n")
        log.save()
        job.wrote("printer_log")
        raise PrintStopped(str(stop), plate=stop.plate, line=stop.line, resume=session.resume_command,
                           results=stop.results, report=stop.report) from None
    for file in files:
        file.status = "printed"
    log.save()
    job.wrote("printer_log")
    session.status = "completed"
    session.summary = printer.summary(results)
    return results, session.summary


def _bed(profile: "Profile") -> Any:
    from freeshell_fab.printers import BedSize

    return BedSize(profile.printer.bed_x_mm, profile.printer.bed_y_mm, profile.printer.max_z_mm)


def _check_fleet(fleet: "Fleet", profile: "Profile") -> str:
    """The destinations take this profile's file (else DestinationError) and one is ready (else
    PrinterError); returns what was found, one line."""
    fleet.check_file_kind(JOB_FILES["gcode" if profile.printer.can_stream else "gcode_3mf"], profile.printer.name)
    return fleet.check(_bed(profile))


def _write_log(job: _Job, text: str) -> None:
    write_text_atomic(job.path("printer_log"), text)
    job.wrote("printer_log")


def _offline_log(offline: OfflinePrint) -> str:
    return f"# nothing sent: {offline.reason}\n# print {offline.file} offline:\n" + "".join(
        f"#   {step}\n" for step in offline.instructions)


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


def _refuse_overwriting_input(mesh_path: Path, out: Path) -> None:
    from freeshell_fab.errors import MeshError

    mesh = mesh_path.resolve()
    for name in JOB_FILES.values():
        if (out / name).resolve() == mesh:
            raise MeshError(f"{mesh_path}: the job would overwrite its own input; rename it or choose another --out")
