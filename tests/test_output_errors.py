"""Every output path the OS refuses, in every command: ``error: <path>: <reason>``, exit 2, no partial file.

The kinds: a folder that cannot be created or written (``/sys`` refuses even root, ``/proc/...``
cannot hold folders), a file marked read-only, a write the file system cuts short (the process's
file-size limit, RLIMIT_FSIZE, stands in for a full disk: the kernel fails the write the same way),
and a folder standing where the file should go (or a file where a folder should).
"""

from __future__ import annotations

import re
import resource
import signal
import stat
from contextlib import contextmanager
from pathlib import Path

import pytest

#: command -> (arguments given the inputs and the output path, the output's file name)
FILE_OUTPUTS = {
    "example": (lambda f, o: ["example", "hemisphere", "-o", o], "hemisphere.obj"),
    "mesh": (lambda f, o: ["mesh", f["mesh"], "-o", o], "cap.obj"),
    "flatten": (lambda f, o: ["flatten", f["mesh"], "-o", o], "cap.layout.json"),
    "flatten --svg": (lambda f, o: ["flatten", f["layout"], "--svg", o], "cap.svg"),
    "plate": (lambda f, o: ["plate", f["layout"], "-o", o], "plate.3mf"),
    "plate --folded": (lambda f, o: ["plate", f["layout"], "-o", f["scratch"] / "p.3mf", "--folded", o], "folded.stl"),
    "plate --prusa": (lambda f, o: ["plate", f["layout"], "-o", f["scratch"] / "p.3mf", "--prusa", o], "plate.prusa.3mf"),
    "slice": (lambda f, o: ["slice", f["layout"], "--profile", "mk4-pla", "-o", o], "plate.gcode"),
    "slice bambu": (lambda f, o: ["slice", f["layout"], "--profile", "x1-pla", "-o", o], "plate.gcode.3mf"),
    "preview": (lambda f, o: ["preview", f["sliced"], "-o", o], "preview.svg"),
    "send --log": (lambda f, o: ["send", f["gcode"], "--log", o], "session.log"),
    "calibrate shrink": (lambda f, o: ["calibrate", "shrink", "-o", o], "shrink.gcode"),
    "predict": (lambda f, o: ["predict", f["layout"], "-o", o], "folded.stl"),
    "evaluate": (lambda f, o: ["evaluate", f["mesh"], "--target", f["mesh"], "-o", o], "error.ply"),
}
#: command -> (arguments given the inputs and the output folder, the folder's name)
FOLDER_OUTPUTS = {
    "print": (lambda f, o: ["print", f["mesh"], "--profile", "mk4-pla", "--dry-run", "--out", o], "cap-job"),
    "calibrate record": (lambda f, o: ["calibrate", "record", "--material", "pla", "--test", "shrink",
                                       "-m", "75:20:17.2", "--profiles-dir", o], "profiles"),
}


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """A small cap, its layout, its G-code and a short G-code file to stream, made with the CLI itself."""
    from typer.testing import CliRunner

    from freeshell_fab.cli import app

    folder = tmp_path_factory.mktemp("output-inputs")
    for args in (
        ["example", "hemisphere", "-o", folder / "hemisphere.obj"],
        ["mesh", folder / "hemisphere.obj", "--size", "30", "--no-remesh", "-o", folder / "cap.obj"],
        ["flatten", folder / "cap.obj", "-o", folder / "cap.layout.json"],
        ["slice", folder / "cap.layout.json", "--profile", "mk4-pla", "-o", folder / "cap.gcode"],
    ):
        result = CliRunner().invoke(app, [str(a) for a in args], catch_exceptions=False)
        assert result.exit_code == 0, result.output
    gcode = folder / "short.gcode"
    gcode.write_text("G90\n" + "".join(f"G1 X{10 + i} Y10 F3000\n" for i in range(100)))  # cold: moves only
    return {"mesh": folder / "cap.obj", "layout": folder / "cap.layout.json", "gcode": gcode,
            "sliced": folder / "cap.gcode"}


def _one_error_line(result, path: Path, reason: str) -> None:
    assert result.exit_code == 2, result.output[-1500:]
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("error: ")]
    assert len(errors) == 1, lines
    assert errors[0].startswith((f"error: {path}: ", f"error: {path}/")), errors[0]  # a folder output: a file in it
    assert re.search(reason, errors[0]), errors[0]
    assert "Traceback" not in result.output


def _leftovers(folder: Path) -> list[Path]:
    return [p for p in folder.rglob("*") if p.name.endswith(".part")]


@contextmanager
def _file_size_limit(nbytes: int):
    """Let this process write files of at most ``nbytes``: larger writes fail with EFBIG."""
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    previous = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # else the kernel kills the process
    resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        signal.signal(signal.SIGXFSZ, previous)


ALL = {**FILE_OUTPUTS, **FOLDER_OUTPUTS}
#: commands whose main output (in the scratch folder) is written before the one under test
WRITTEN_FIRST = {"plate --folded": "p.3mf", "plate --prusa": "p.3mf"}


@pytest.mark.parametrize("command", sorted(ALL))
@pytest.mark.parametrize("base, reason", [("/sys/freeshell-test", "permission denied|operation not permitted"),
                                          ("/proc/freeshell-test", "no such file or directory")])
def test_a_folder_that_cannot_be_made(cli, inputs, tmp_path, command, base, reason):
    build, name = ALL[command]
    out = Path(base) / name
    result = cli(*build({**inputs, "scratch": tmp_path}, out))
    _one_error_line(result, out, reason)


@pytest.mark.parametrize("command", sorted(FILE_OUTPUTS))
def test_a_read_only_file_is_kept(cli, inputs, tmp_path, command):
    build, name = FILE_OUTPUTS[command]
    out = tmp_path / name
    out.write_text("keep me\n")
    out.chmod(stat.S_IRUSR | stat.S_IRGRP | stat.S_IROTH)
    result = cli(*build({**inputs, "scratch": tmp_path}, out))
    _one_error_line(result, out, "read-only")
    assert out.read_text() == "keep me\n"
    assert not _leftovers(tmp_path)


def test_a_read_only_file_of_an_earlier_job_is_kept(cli, inputs, tmp_path):
    out = tmp_path / "cap-job"
    out.mkdir()
    earlier = out / "plate.gcode"
    earlier.write_text("G28\n")
    earlier.chmod(0o444)
    result = cli(*FOLDER_OUTPUTS["print"][0](inputs, out))
    _one_error_line(result, out, "read-only")
    assert earlier.read_text() == "G28\n"


#: outputs written as they happen, where a refused write must not stop the print (tested below)
LIVE = {"send --log"}


@pytest.mark.parametrize("command", sorted(set(ALL) - LIVE))
def test_a_write_the_file_system_cuts_short(cli, inputs, tmp_path, command):
    build, name = ALL[command]
    out = tmp_path / "out" / name
    with _file_size_limit(200):
        result = cli(*build({**inputs, "scratch": tmp_path}, out))
    _one_error_line(result, tmp_path / WRITTEN_FIRST[command] if command in WRITTEN_FIRST else out, "file too large")
    assert not _leftovers(tmp_path)
    written = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert all(p.stat().st_size <= 200 for p in written), written  # no half file under any name


@pytest.mark.parametrize("command", sorted(FILE_OUTPUTS))
def test_a_folder_where_the_file_should_go(cli, inputs, tmp_path, command):
    build, name = FILE_OUTPUTS[command]
    out = tmp_path / name
    out.mkdir()
    result = cli(*build({**inputs, "scratch": tmp_path}, out))
    _one_error_line(result, out, "is a folder")
    assert out.is_dir() and not any(out.iterdir())


@pytest.mark.parametrize("command", sorted(ALL))
def test_a_file_where_a_folder_should_go(cli, inputs, tmp_path, command):
    build, name = ALL[command]
    blocker = tmp_path / "blocker"
    blocker.write_text("a file\n")
    out = blocker / name
    result = cli(*build({**inputs, "scratch": tmp_path}, out))
    _one_error_line(result, out, f"{blocker} is a file, not a folder")
    assert blocker.read_text() == "a file\n"


def test_a_full_disk_stops_the_session_log_not_the_print(cli, inputs, tmp_path):
    """The full log is written as the print goes: when the disk refuses it, every line still
    reaches the printer, the half log is removed and one warning says where it stopped."""
    out = tmp_path / "out" / "session.log"
    with _file_size_limit(200):
        result = cli("send", inputs["gcode"], "--log", out)
    assert result.exit_code == 0, result.output[-1500:]
    assert "sent 101 lines" in result.output
    warnings = [line for line in result.stderr.splitlines() if line.startswith("warning: ")]
    assert len(warnings) == 1 and warnings[0].startswith(f"warning: {out}: file too large"), warnings
    assert "the print went on" in warnings[0]
    assert not out.exists() and not _leftovers(tmp_path)
