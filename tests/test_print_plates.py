"""`freeshell-fab print` of a layout split over several plates, streamed to the mock Marlin.

The saddle at 60 faces flattens to about 140 x 150 mm; on a generic Marlin printer whose bed is
made 120 mm wide it takes two parts on two plates, each a short print for the mock.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
from typer.testing import CliRunner

from freeshell_fab.job import JobReport

NARROW_BED = ("--faces", "60", "--profile", "generic-marlin-pla", "--set", "printer.bed_x_mm=120")


def run_cli(*args):
    from freeshell_fab.cli import app

    return CliRunner().invoke(app, [str(a) for a in args], catch_exceptions=False)


def commands(path: Path) -> list[str]:
    """The commands of a G-code file as a printer executes them: comments and blank lines dropped."""
    lines = (line.split(";", 1)[0].strip() for line in path.read_text().splitlines())
    return [line for line in lines if line]


def sessions(log: str) -> dict[int, list[str]]:
    """Per plate section of printer.log, the numbered commands the printer was sent, in line-number
    order (a resent line counted once)."""
    out = {}
    for match in re.finditer(r"^# plate (\d+) of \d+: .*\n((?:(?!# plate ).*\n?)*)", log, flags=re.M):
        sent = {int(n): cmd for n, cmd in re.findall(r"^\s*[\d.]+ > N(\d+) (.*)\*\d+$", match.group(2), flags=re.M)}
        out[int(match.group(1))] = [sent[n] for n in sorted(sent)]
    return out


def in_order(wanted: list[str], sent: list[str]) -> bool:
    remaining = iter(sent)
    return all(command in remaining for command in wanted)


@pytest.fixture(scope="module")
def saddle(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("saddle") / "saddle.obj"
    assert run_cli("example", "saddle", "-o", path).exit_code == 0
    return path


def test_yes_streams_every_plate_in_order_and_logs_each(saddle, tmp_path):
    out = tmp_path / "job"
    result = run_cli("print", saddle, *NARROW_BED, "--yes", "--out", out)
    assert result.exit_code == 0, result.output
    report = JobReport.model_validate_json((out / "job.json").read_text())
    assert report.status == "printed" and len(report.plates) == 2
    assert [p.status for p in report.plates] == ["printed", "printed"]
    assert [p.file for p in report.plates] == ["plate1.gcode", "plate2.gcode"]
    log = sessions((out / "printer.log").read_text())
    assert sorted(log) == [1, 2]
    for plate in report.plates:
        wanted = commands(out / plate.file)
        # every command of the plate's file reached the printer once, in order (the host adds a
        # few of its own: the line-number reset and a temperature query)
        assert in_order(wanted, log[plate.plate]) and len(log[plate.plate]) - len(wanted) <= 5
    summary = report.printer.summary
    assert summary["plates"] == 2 and summary["lines_acked"] == summary["lines_total"] > 0
    assert summary["errors"] == 0


def test_without_an_answer_the_job_stops_after_plate_one_and_says_how_to_print_the_rest(saddle, tmp_path, cli):
    out = tmp_path / "job"
    result = run_cli("print", saddle, *NARROW_BED, "--out", out)  # no terminal to press Enter on
    assert result.exit_code == 1
    error = result.stderr.strip().splitlines()[-1]
    assert error.startswith("error: stopped before plate 2 of 2") and "Traceback" not in result.output
    report = JobReport.model_validate_json((out / "job.json").read_text())
    assert [p.status for p in report.plates] == ["printed", "ready"]
    assert sorted(sessions((out / "printer.log").read_text())) == [1]
    # the command the message gives prints the rest
    command = shlex.split(error[error.index("freeshell-fab send"):])[1:]
    assert command[1] == str(out / "plate2.gcode")
    rest = cli(*command, "--log", tmp_path / "rest.log")
    assert rest.exit_code == 0, rest.output
    assert in_order(commands(out / "plate2.gcode"), sessions("# plate 2 of 2: x\n" + (tmp_path / "rest.log").read_text())[2])


def test_the_prompt_waits_for_enter_and_stops_on_q(monkeypatch):
    import sys

    from freeshell_fab.cli.cmd_print import _ask_next_plate
    from freeshell_fab.job.model import PlateFile

    plate = PlateFile(plate=2, file="plate2.gcode", tiles=10, size_mm=(50, 60), estimated_seconds=60, filament_g=1)

    class Terminal:
        def isatty(self):
            return True

    monkeypatch.setattr(sys, "stdin", Terminal())
    for answer, go_on in (("", True), ("q", False), ("  Q ", False)):
        monkeypatch.setattr("builtins.input", lambda answer=answer: answer)
        assert _ask_next_plate(plate) is go_on
