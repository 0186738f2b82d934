"""`freeshell-fab print`: the whole job on the paper's four models and a real face scan, against the
mock Marlin printer, and every way a job can stop.

The five full jobs are the slowest tests of the suite: each model runs once (module-scoped fixture)
at the paper's face count and every assertion reads its job folder.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import pytest
from typer.testing import CliRunner

from freeshell_fab.job import JOB_FILES, JobReport
from freeshell_fab.job.report import SECTIONS

PAPER_MODELS = ("hemisphere", "hyperboloid", "car", "mask")
# The face scan is a whole head open at the neck: at 200 mm its 597 cm^2 flatten (with seams) to
# a plate about 400 x 340 mm, so it prints on the 500 mm CR-10 S5 rather than the MK4.
FACE_SCAN = "face"
FULL_JOBS = (*PAPER_MODELS, FACE_SCAN)
JOB_OUTPUTS = ("target", "layout", "layout_svg", "plate", "gcode", "printer_log", "report", "job")


def run_cli(*args):
    """Run ``freeshell-fab`` in-process (module fixtures cannot use the function-scoped ``cli``)."""
    from freeshell_fab.cli import app

    return CliRunner().invoke(app, [str(a) for a in args], catch_exceptions=False)


def gcode_commands(text: str) -> list[str]:
    """The commands of a G-code file as a printer executes them: comments and blank lines dropped."""
    commands = (line.split(";", 1)[0].strip() for line in text.splitlines())
    return [c for c in commands if c]


def error_line(result) -> str:
    """The one ``error: ...`` line, which must end stderr (progress bars may come before it)."""
    lines = result.stderr.strip().splitlines()
    errors = [line for line in lines if line.startswith("error: ")]
    assert len(errors) == 1 and lines[-1] == errors[0], result.stderr
    assert "Traceback" not in result.output
    return errors[0]


def leftovers(folder: Path) -> list[str]:
    """Temporary files of the atomic writers (a half-written file would be one of these)."""
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".part") or p.name.startswith("."))


@pytest.fixture(scope="module")
def paper_meshes(tmp_path_factory) -> dict[str, tuple[Path, list[str], str]]:
    """Mesh path, mesh options and preset per model: the paper's examples at their face counts on
    the MK4 (the shared face scan is added by ``full_jobs`` where it is present)."""
    from freeshell_fab.examples import PAPER_FACES

    folder = tmp_path_factory.mktemp("meshes")
    meshes = {}
    for name in PAPER_MODELS:
        path = folder / f"{name}.obj"
        result = run_cli("example", name, "-o", path)
        assert result.exit_code == 0, result.output
        meshes[name] = (path, ["--faces", PAPER_FACES[name]], "mk4-pla")
    return meshes


# --- one small mesh for the other paths through the job ------------------------------------------


@pytest.fixture(scope="module")
def small_mesh(tmp_path_factory) -> Path:
    """A saddle at 60 faces: a quick job that still has cut edges (negative curvature)."""
    path = tmp_path_factory.mktemp("small") / "cap.obj"
    result = run_cli("example", "saddle", "-o", path)
    assert result.exit_code == 0, result.output
    return path


SMALL = ("--faces", "60")


def test_dry_run_sends_nothing_and_replaces_stale_files(small_mesh, tmp_path, monkeypatch):
    import freeshell_fab.printer

    def refuse(*args, **kwargs):
        raise AssertionError("a dry run must not open the printer")

    monkeypatch.setattr(freeshell_fab.printer, "stream_gcode", refuse)
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "cap-job"  # the default --out: named after the mesh
    out.mkdir()
    (out / "plate.gcode.3mf").write_text("from an earlier job")
    result = run_cli("print", small_mesh, *SMALL, "--profile", "mk4-pla", "--port", "/dev/no-such-printer", "--dry-run")
    assert result.exit_code == 0, result.output
    assert not (out / "plate.gcode.3mf").exists()
    report = JobReport.model_validate_json((out / "job.json").read_text())
    assert report.status == "dry-run" and report.printer is None
    assert "send" not in [s.name for s in report.stages]
    assert "nothing" in (out / "printer.log").read_text()
    assert (out / "plate.gcode").stat().st_size > 0 and (out / "report.html").is_file()
    # the map of cut edges: every tile once, each cut edge drawn on both of its tiles
    from freeshell_fab.job.report import assembly_svg
    from freeshell_fab.layout import load_layout

    layout = load_layout(out / "layout.json")
    _, _, kept = layout.linkage_arrays()
    cut_map = assembly_svg(layout)
    assert (~kept).sum() > 0 and cut_map in (out / "report.html").read_text()
    assert cut_map.count("<polygon") == len(layout.tiles) and cut_map.count("<line") == 2 * int((~kept).sum())
    assert "freeshell-fab send cap-job/plate.gcode --port /dev/no-such-printer" in result.output


def test_x1_writes_the_bambu_archive_and_says_how_to_print_it(small_mesh, tmp_path):
    out = tmp_path / "x1"
    result = run_cli("print", small_mesh, *SMALL, "--profile", "x1-pla", "--out", out, "--json")
    assert result.exit_code == 0, result.output
    report = JobReport.model_validate_json(result.stdout)
    assert report.status == "offline" and report.files["gcode"] == "plate.gcode.3mf"
    assert not (out / "plate.gcode").exists()
    with zipfile.ZipFile(out / "plate.gcode.3mf") as archive:
        gcode = archive.read("Metadata/plate_1.gcode").decode()
    assert gcode_commands(gcode)
    text = " ".join(report.offline.instructions)
    assert "SD card" in text and "Bambu Studio" in text
    assert "plate.gcode.3mf" in text and "plate.gcode " not in text
    assert "SD card" in result.stderr  # the summary, on stderr when --json owns stdout
    html = (out / "report.html").read_text()
    assert "Bambu Studio" in html[html.index('id="printer"'):]


def test_missing_mesh_stops_before_anything_is_written(tmp_path, cli):
    out = tmp_path / "job"
    result = cli("print", tmp_path / "nope.obj", "--out", out)
    assert result.exit_code == 2
    assert "nope.obj" in error_line(result)
    assert not out.exists()


def test_closed_mesh_is_refused(tmp_path, cli):
    import trimesh

    closed = tmp_path / "ball.obj"
    trimesh.creation.icosphere(subdivisions=2, radius=40).export(closed)
    result = cli("print", closed, "--out", tmp_path / "job")
    assert result.exit_code == 2
    message = error_line(result)
    assert "ball.obj" in message and ("closed" in message or "boundary" in message)


def test_bad_profile_value_names_the_field(small_mesh, tmp_path, cli):
    result = cli("print", small_mesh, "--set", "process.tile_layer_height_mm=0", "--out", tmp_path / "job")
    assert result.exit_code == 2
    assert "tile_layer_height_mm" in error_line(result)
    assert not (tmp_path / "job").exists()


def test_too_weak_material_stops_before_the_plate(small_mesh, tmp_path, cli, monkeypatch):
    # flattening adapts the gaps to the material, so a too-weak filament meets a layout designed
    # for another one: here gaps for PLA's 0.14, printed in Polyterra (0.04 at 75 C, Table 2)
    import freeshell_fab.flatten

    real = freeshell_fab.flatten.flatten_mesh
    monkeypatch.setattr(freeshell_fab.flatten, "flatten_mesh",
                        lambda prepared, profile, **kw: real(prepared, profile, shrink_rate=0.14, **kw))
    out = tmp_path / "job"
    result = cli("print", small_mesh, *SMALL, "--printer", "mk4", "--material", "polyterra", "--out", out)
    assert result.exit_code == 2
    from freeshell_fab.layout import load_layout

    needed = load_layout(out / "layout.json").metrics["required_shrink_max"]
    assert needed > 0.04
    message = error_line(result)
    assert "'polyterra'" in message and "shrinks 0.04 at 75 C" in message and f"needs {needed:.3g}" in message
    assert (out / "target.obj").is_file()
    for later in ("plate.3mf", "plate.gcode", "plate.gcode.3mf", "printer.log", "report.html"):
        assert not (out / later).exists()
    assert leftovers(out) == []
    report = JobReport.model_validate_json((out / "job.json").read_text())
    assert report.status == "failed" and report.error.stage == "check" and "polyterra" in report.error.message
    assert (report.profile.printer, report.profile.material, report.profile.material_shrink_rate) == ("mk4", "polyterra", 0.04)


def test_tiny_bed_is_refused_with_the_profile(small_mesh, tmp_path, cli):
    # the MK4's purge line runs to X81: a 50 mm bed is refused before any stage runs
    result = cli("print", small_mesh, "--profile", "mk4-pla", "--set", "printer.bed_x_mm=50", "--out", tmp_path / "job")
    assert result.exit_code == 2
    assert "X75 is outside the printer" in error_line(result)
    assert not (tmp_path / "job").exists()


def test_a_connector_that_would_have_to_stretch_stops_the_job(small_mesh, tmp_path, cli, monkeypatch):
    import freeshell_fab.flatten

    real = freeshell_fab.flatten.flatten_mesh

    def compressed(*args, **kwargs):  # the real layout, with one connector shorter than folded
        layout = real(*args, **kwargs)
        layout.metrics["required_shrink_min"] = -0.02
        return layout

    monkeypatch.setattr(freeshell_fab.flatten, "flatten_mesh", compressed)
    out = tmp_path / "job"
    result = cli("print", small_mesh, *SMALL, "--profile", "mk4-pla", "--out", out)
    assert result.exit_code == 2 and "negative shrink (-0.020)" in error_line(result)
    assert not (out / "plate.3mf").exists()
    report = JobReport.model_validate_json((out / "job.json").read_text())
    assert report.error.kind == "LayoutError" and [c.passed for c in report.checks] == [False]


@pytest.fixture(scope="module")
def example_mask(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("mask") / "mask.obj"
    assert run_cli("example", "mask", "-o", path).exit_code == 0
    return path


def test_the_profile_edge_gives_way_to_one_whose_folds_can_be_joined(example_mask, tmp_path, cli):
    # the main job on the example mask with every default: at the profile's 12 mm a one-tile strip
    # beside an eye hole folds too sharply for 2.4 mm tiles, so the job remeshes nearby
    out = tmp_path / "job"
    result = cli("print", example_mask, "--profile", "x1-pla", "--out", out)
    assert result.exit_code == 0, result.output
    report = JobReport.model_validate_json((out / "job.json").read_text())
    mesh = report.stages[0].metrics
    tried = mesh["joinable_groups_by_edge_mm"]
    assert tried["12.0"] > 1 and tried[f"{mesh['edge_mm']:.1f}"] == 1
    assert all(groups > 1 for groups in list(tried.values())[:-1])
    assert report.status == "offline"
    assert {c.name for c in report.checks if c.passed} >= {"shrink", "fits_bed"}


def test_an_edge_the_user_chose_is_kept_and_the_error_says_why_it_fails(example_mask, tmp_path, cli):
    # at 12 mm the folds split 3.6 mm tiles into 8 groups no connector within PLA's rate can join,
    # and the linkages the layout keeps across them overlap by ~0.65 mm, well past the plate's 0.2 mm
    # tolerance. (The profile's 2.4 mm tiles leave 4 groups whose one forced overlap is 0.1995 mm with
    # the compiled energy and 0.2064 mm without: on the tolerance, no test of a refusal.)
    out = tmp_path / "job"
    result = cli("print", example_mask, "--edge", "12", "--profile", "x1-pla",
                 "--set", "process.tile_thickness_mm=3.6", "--out", out)
    assert result.exit_code == 2, result.output
    line = error_line(result)
    assert "groups no connector within the rate can join" in line and "--edge" in line
    report = JobReport.model_validate_json((out / "job.json").read_text())
    assert report.status == "failed"
    mesh = report.stages[0].metrics  # remeshed at 12 mm as asked: no other edge tried
    assert "joinable_groups_by_edge_mm" not in mesh and "edge_mm" not in mesh
    assert not (out / "plate.3mf").exists() and leftovers(out) == []


def test_plate_too_large_for_the_bed_stops_before_slicing(small_mesh, tmp_path, cli):
    out = tmp_path / "job"
    # the generic Marlin's templates stay at X <= 2.4, so only the plate itself is too wide
    result = cli("print", small_mesh, *SMALL, "--profile", "generic-marlin-pla", "--set", "printer.bed_x_mm=50", "--out", out)
    assert result.exit_code == 2
    assert "bed" in error_line(result)
    from freeshell_fab.layout import load_layout

    assert load_layout(out / "layout.json").metrics["faces"] > 0  # a finished stage's file stays, whole
    assert not (out / "plate.gcode").exists() and leftovers(out) == []
    report = JobReport.model_validate_json((out / "job.json").read_text())
    assert report.status == "failed" and report.error.kind == "PlateError"


def test_printer_that_disconnects_stops_with_the_resume_hint(small_mesh, tmp_path, cli):
    out = tmp_path / "job"
    port = "mock://?fault_at=300:disconnect"
    result = cli("print", small_mesh, *SMALL, "--profile", "mk4-pla", "--port", port, "--out", out)
    assert result.exit_code == 1
    message = error_line(result)
    assert "--resume-from-line" in message and "freeshell-fab send" in message
    # the G-code file is whole: it ends with the printer's end G-code
    from freeshell_fab.profiles import resolve_profile

    end = gcode_commands(resolve_profile("mk4-pla").printer.end_gcode)
    assert gcode_commands((out / "plate.gcode").read_text())[-len(end):] == end
    report = JobReport.model_validate_json((out / "job.json").read_text())
    assert report.status == "failed" and report.error.stage == "send" and report.printer.status == "failed"
    assert report.printer.resume_command in message
    assert "N300" in (out / "printer.log").read_text()  # the session log reaches the failing line
    html = (out / "report.html").read_text()
    assert 'class="error"' in html and "--resume-from-line" in html[html.index('id="printer"'):]
    assert leftovers(out) == []


def test_mesh_inside_the_job_folder_is_not_overwritten(small_mesh, tmp_path, cli):
    out = tmp_path / "job"
    out.mkdir()
    mesh = out / "target.obj"
    mesh.write_bytes(small_mesh.read_bytes())
    result = cli("print", mesh, "--out", out)
    assert result.exit_code == 2 and "overwrite" in error_line(result)
    assert mesh.read_bytes() == small_mesh.read_bytes()


def test_printer_port_that_cannot_open_says_how_to_send_later(small_mesh, tmp_path, cli):
    out = tmp_path / "job"
    result = cli("print", small_mesh, *SMALL, "--profile", "mk4-pla", "--port", tmp_path / "no-tty", "--out", out)
    assert result.exit_code == 1
    message = error_line(result)
    assert "no-tty" in message and f"freeshell-fab send {out / 'plate.gcode'}" in message
    assert "--resume-from-line" not in message  # nothing was sent: the whole file is still to print
    assert "no-tty" in (out / "printer.log").read_text()
    assert JobReport.model_validate_json((out / "job.json").read_text()).error.stage == "send"


def test_a_stage_failing_mid_write_leaves_no_half_file(small_mesh, tmp_path, cli, monkeypatch):
    import freeshell_fab.slicer
    from freeshell_fab.errors import SliceError
    from freeshell_fab.fileio import atomic_output

    def save_half(program, path, profile):
        with atomic_output(path) as handle:
            handle.write(program.text[: len(program.text) // 2])
            raise SliceError(f"{path}: disk full (simulated)")

    monkeypatch.setattr(freeshell_fab.slicer, "save_gcode", save_half)
    out = tmp_path / "job"
    result = cli("print", small_mesh, *SMALL, "--profile", "mk4-pla", "--out", out)
    assert result.exit_code == 2 and "disk full" in error_line(result)
    assert not (out / "plate.gcode").exists() and leftovers(out) == []
    assert {"target.obj", "layout.json", "layout.svg", "plate.3mf", "job.json"} == {p.name for p in out.iterdir()}
    report = JobReport.model_validate_json((out / "job.json").read_text())
    assert report.error.stage == "slice" and "gcode" not in report.files


def test_the_resume_command_finishes_a_disconnected_print_without_losing_a_line(tmp_path, cli):
    import shlex

    from freeshell_fab.hardware_mocks.marlin import device_for, forget

    mesh = tmp_path / "panel.obj"
    assert cli("example", "car", "-o", mesh).exit_code == 0
    out = tmp_path / "job"
    forget("cut")
    forget("resumed")
    port = "mock://?name=cut&fault_at=20000:disconnect"  # mid-file: the plate is ~28,000 lines
    result = cli("print", mesh, "--size", "60", "--faces", "30", "--profile", "mk4-pla", "--port", port, "--out", out)
    assert result.exit_code == 1
    command = JobReport.model_validate_json((out / "job.json").read_text()).printer.resume_command
    assert command in error_line(result)
    argv = shlex.split(command)
    # the simulated printer keeps the MK4's volume in the command that continues on it
    assert argv[:6] == ["freeshell-fab", "send", str(out / "plate.gcode"), "--port", port + "&bed=250x210x220", "--baud"]
    argv[argv.index("--port") + 1] = "mock://?name=resumed&bed=250x210x220"  # the same printer, reconnected without the fault
    assert cli(*argv[1:]).exit_code == 0

    lines = (out / "plate.gcode").read_text().splitlines()
    resume_line = int(argv[argv.index("--resume-from-line") + 1])
    before = [t for n, t in device_for("mock://?name=cut").journal if n is not None and n >= 1]
    rest = gcode_commands("\n".join(lines[resume_line - 1:]))
    after = [t for n, t in device_for("mock://?name=resumed").journal if n is not None and n >= 1]
    assert after[-len(rest):] == rest  # the resumed session ends with the rest of the file ...
    assert before + rest == gcode_commands("\n".join(lines))  # ... and together nothing is lost or repeated
    forget("cut")
    forget("resumed")


# --- the whole job on the paper's models and the face scan (started first, checked last) -----


def run_full_job(name: str, mesh: Path, options: list, preset: str, out: Path, no_profiles: Path) -> dict:
    """One whole job on its own named mock printer, in a worker process; returns the CLI result
    and the numbered commands the printer executed (None if the port was never opened)."""
    from freeshell_fab.hardware_mocks.marlin import device_for, forget

    port = f"mock://?name=print-{name}"
    result = run_cli("print", mesh, *options, "--profile", preset, "--profiles-dir", no_profiles,
                     "--port", port, "--out", out)
    try:
        executed = [text for n, text in device_for(port).journal if n is not None and n >= 1]
    except KeyError:
        executed = None
    forget(f"print-{name}")
    return {"exit_code": result.exit_code, "output": result.output, "stderr": result.stderr, "executed": executed}


@pytest.fixture(scope="module", autouse=True)
def full_jobs(request, tmp_path_factory) -> dict:
    """The five whole jobs, started at the module's first test on two worker processes, so the
    quick tests above run while the workers stream (streaming to the simulated printer is
    CPU-bound). Started only when a selected test needs them. Maps name -> (future, job folder)."""
    import multiprocessing
    import os
    from concurrent.futures import ProcessPoolExecutor

    if not any("job" in getattr(item, "fixturenames", ()) for item in request.session.items):
        yield {}
        return
    paper_meshes = request.getfixturevalue("paper_meshes")
    try:  # the shared face scan scaled to 200 mm, about 250 faces, on the CR-10 S5
        face = request.getfixturevalue("shared_meshes") / "face.obj"
        paper_meshes["face"] = (face, ["--size", 200, "--faces", 250], "cr10-s5-pla")
    except pytest.skip.Exception:  # a clone without the shared meshes: only the face's tests skip (see job)
        pass

    pool = ProcessPoolExecutor(max_workers=min(2, os.cpu_count() or 1), mp_context=multiprocessing.get_context("spawn"))
    no_profiles = tmp_path_factory.mktemp("no-user-profiles")  # the workers see only shipped profiles
    jobs = {}
    for name in ("face", "mask", "car", "hyperboloid", "hemisphere"):  # largest first: even finish
        if name not in paper_meshes:
            continue
        mesh, options, preset = paper_meshes[name]
        out = tmp_path_factory.mktemp(f"job-{name}")
        jobs[name] = (pool.submit(run_full_job, name, mesh, [str(o) for o in options], preset, out, no_profiles), out)
    yield jobs
    pool.shutdown(cancel_futures=True)


@pytest.fixture(params=FULL_JOBS)
def job(request, full_jobs):
    """One finished whole job: (name, result dict, job folder)."""
    if request.param == FACE_SCAN:
        request.getfixturevalue("shared_meshes")  # skips (fails under CI) as it did in full_jobs
    future, out = full_jobs[request.param]
    return request.param, future.result(), out


def test_whole_job_succeeds_and_writes_every_file(job):
    name, result, out = job
    assert result["exit_code"] == 0, result["output"]
    for role in JOB_OUTPUTS:
        assert (out / JOB_FILES[role]).is_file(), f"{name}: {JOB_FILES[role]} missing"
    assert not (out / JOB_FILES["gcode_3mf"]).exists()
    assert leftovers(out) == []
    report = JobReport.model_validate_json((out / "job.json").read_text())
    assert report.status == "printed"
    assert [s.name for s in report.stages] == ["mesh", "flatten", "predict", "plate", "slice", "send"]
    assert {c.name for c in report.checks} == {"shrink", "fits_bed", "can_stream", "closing"}
    assert all(c.passed for c in report.checks if c.severity == "error")
    # the simulated prints: a warning, never a refusal, and said in the summary when it fails
    closing = next(c for c in report.checks if c.name == "closing")
    assert closing.severity == "warning"
    assert closing.passed == (report.prediction.all_close_probability >= 0.95)
    assert closing.passed or closing.message in result["output"].replace("\n", " ")
    # the default jobs are designed to close (issue 24): heated hotter, the chance the flattening
    # designed for is the one the prediction finds, and the flatten stage line says so
    assert closing.passed and "warning" not in result["output"]
    assert report.closing.probability == pytest.approx(report.prediction.all_close_probability, abs=1e-12)
    assert report.prediction.bath_temperature_c == report.closing.heat_temperature_c == 79.0
    assert f"heated at 79 C (at 75 C {report.closing.probability_design_bath:.1%})" in " ".join(result["output"].split())
    # the summary names the folder and the report
    assert str(out) in result["output"] and "report.html" in result["output"]


def test_printer_journal_is_the_gcode_once_in_order(job):
    name, result, out = job
    assert result["exit_code"] == 0, result["output"]
    expected = gcode_commands((out / "plate.gcode").read_text())
    assert result["executed"] == expected, f"{name}: journal differs from plate.gcode"


def test_job_meets_the_physical_limits(job):
    name, result, out = job
    assert result["exit_code"] == 0, result["output"]
    from freeshell_fab.layout import load_layout
    from freeshell_fab.profiles import resolve_profile

    profile = resolve_profile(json.loads((out / "job.json").read_text())["profile"]["name"])
    layout = load_layout(out / "layout.json")
    rate = profile.shrink_rate()
    # every retained connector can close: 0 <= needed shrink <= the material's rate at 75 C, the
    # rate the gaps are designed for
    assert 0.0 <= layout.metrics["required_shrink_min"] <= layout.metrics["required_shrink_max"] <= rate + 1e-9
    assert layout.metrics["connected"] and layout.metrics["overlapping_pairs"] == 0
    report = json.loads((out / "job.json").read_text())
    plate = next(s for s in report["stages"] if s["name"] == "plate")["metrics"]
    xmin, ymin, xmax, ymax = plate["bbox_mm"]
    assert 0 <= xmin < xmax <= profile.printer.bed_x_mm and 0 <= ymin < ymax <= profile.printer.bed_y_mm
    slicing = next(s for s in report["stages"] if s["name"] == "slice")["metrics"]
    assert slicing["estimated_seconds"] > 0 and slicing["filament_g"] > 0
    # the extruded plastic is the plate's solid volume (the slicer's own 5 % contract)
    assert slicing["extruded_mm3"] == pytest.approx(slicing["solid_volume_mm3"], rel=0.05)
    # the simulated printer is the profile's: every move inside its volume, every command known
    printer = report["printer"]
    bed = f"bed={profile.printer.bed_x_mm:g}x{profile.printer.bed_y_mm:g}x{profile.printer.max_z_mm:g}"
    assert printer["port"].endswith(bed)
    assert printer["summary"]["errors"] == 0 and printer["summary"]["warnings"] == [], printer["summary"]["warnings"][:3]


def test_report_is_one_self_contained_page_with_every_section(job):
    name, result, out = job
    assert result["exit_code"] == 0, result["output"]
    html = (out / "report.html").read_text()
    for section in SECTIONS:
        assert f'id="{section}"' in html, f"{name}: report lacks section {section}"
    report = JobReport.model_validate_json((out / "job.json").read_text())
    # the layout picture, and the map of the cut edges when there are any, inlined
    assert html.count("<svg") == (2 if report.heating.cut_linkages else 1)
    for external in ("<link", "<script src", "src=", "url(http", "@import", "https://"):
        assert external not in html
    assert html.count("<script>") == 1 and 'id="shell-view"' in html  # the 3D view, inlined
    heating = html[html.index('id="heating"'):html.index('id="printer"')]
    assert f"{report.closing.heat_temperature_c:g} C water" in heating and "1 min" in heating
    assert report.heating.bath_temperature_c == report.closing.heat_temperature_c
    prediction = html[html.index('id="prediction"'):html.index('id="heating"')]
    assert "Designed to close" in prediction and f"{report.closing.probability:.1%}" in prediction
    from freeshell_fab.layout import load_layout

    _, _, kept = load_layout(out / "layout.json").linkage_arrays()
    assert len(report.heating.cut_linkages) == int((~kept).sum())
    for cut in report.heating.cut_linkages:
        assert f"tile {cut.tiles[0]} + tile {cut.tiles[1]}" in heating
    printer = html[html.index('id="printer"'):html.index('id="files"')]
    assert "completed" in printer and "mock://" in printer
    slicing = html[html.index('id="slicing"'):html.index('id="checks"')]
    assert "Estimated print time" in slicing and "Filament weight" in slicing


def test_the_simulated_printer_takes_the_profile_printers_volume():
    from freeshell_fab.job import simulated_as
    from freeshell_fab.profiles import resolve_profile

    printer = resolve_profile("cr10-s5-pla").printer
    assert simulated_as("mock://", printer) == "mock://?bed=500x500x500"
    assert simulated_as("mock://?name=a", printer) == "mock://?name=a&bed=500x500x500"
    assert simulated_as("mock://?bed=100x100x100", printer) == "mock://?bed=100x100x100"
    assert simulated_as("/dev/ttyACM0", printer) == "/dev/ttyACM0"
