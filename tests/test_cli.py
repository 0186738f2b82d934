"""The command-line frame: version, help order, and the one-line error contract."""

from __future__ import annotations

from pathlib import Path

import pytest

import freeshell_fab
from freeshell_fab.cli import COMMAND_MODULES


def test_every_command_module_is_registered():
    on_disk = {p.stem for p in Path(freeshell_fab.cli.__file__).parent.glob("cmd_*.py")}
    assert on_disk == set(COMMAND_MODULES)


def test_version(cli):
    result = cli("--version")
    assert result.exit_code == 0
    assert result.output.strip() == f"freeshell-fab {freeshell_fab.__version__}"


def test_help_lists_the_stages_in_data_flow_order(cli):
    result = cli("--help")
    assert result.exit_code == 0
    positions = [result.output.index(f"│ {name} ") for name in ("mesh", "flatten", "plate", "slice", "send", "print")]
    assert positions == sorted(positions)


@pytest.mark.parametrize(
    "command, output",
    [("mesh", "out.obj"), ("flatten", "out.json"), ("plate", "out.3mf"), ("slice", "out.gcode"), ("print", "job")],
)
def test_a_bad_input_is_one_line_and_exit_code_2(cli, tmp_path, command, output):
    args = [command, tmp_path / "missing.obj"] + (["--out" if command == "print" else "-o", tmp_path / output])
    result = cli(*args)
    assert result.exit_code == 2
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "missing.obj" in lines[0], result.stderr
    assert not (tmp_path / output).exists()
