"""Plates for the network printer tests, made once per session by the real pipeline.

``small_plates`` is a 60 mm car-panel job (30 faces) sliced for the MK4 (``plate.gcode``, 41k
lines) and for the X1 (``plate.gcode.3mf``): small enough that OctoPrint's virtual printer runs it
in well under a minute, real enough to be the product's output. Also: ``assert_no_secret``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest
from typer.testing import CliRunner


def run_cli(*args):
    from freeshell_fab.cli import app

    return CliRunner().invoke(app, [str(a) for a in args], catch_exceptions=False)


@dataclass
class Plates:
    mesh: Path
    gcode: Path
    gcode_3mf: Path


@pytest.fixture(scope="session")
def small_plates(tmp_path_factory) -> Plates:
    folder = tmp_path_factory.mktemp("network-plates")
    mesh = folder / "car.obj"
    assert run_cli("example", "car", "-o", mesh).exit_code == 0
    for preset, out in (("mk4-pla", "mk4"), ("x1-pla", "x1")):
        result = run_cli("print", mesh, "--size", "60", "--faces", "30", "--profile", preset, "--dry-run",
                         "--out", folder / out)
        assert result.exit_code == 0, result.output
    return Plates(mesh=mesh, gcode=folder / "mk4" / "plate.gcode", gcode_3mf=folder / "x1" / "plate.gcode.3mf")


def error_lines(result) -> list[str]:
    """The ``error:`` lines of a CLI run."""
    return [line for line in result.output.splitlines() if line.startswith("error:")]


def assert_no_secret(secret: str, result=None, folders=()) -> None:
    """``secret`` is in no output of the run and in no file of ``folders``."""
    if result is not None:
        assert secret not in result.output
    for folder in folders:
        for path in Path(folder).rglob("*"):
            if path.is_file():
                assert secret.encode() not in path.read_bytes(), f"{secret!r} written to {path}"
