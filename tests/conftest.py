"""Shared test fixtures: what comes from outside the project (the real meshes in ../shared/meshes,
Klipper's sources in ../shared/klipper, a browser) and a CLI runner.

A user's clone has no ../shared (and maybe no browser): the tests that need it skip, with one
line saying where to put it. Under CI (``CI=true``, which ``.ci/run`` sets) they are required and
fail instead.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import NoReturn

import pytest
from typer.testing import CliRunner

PROJECT_ROOT = Path(__file__).resolve().parent.parent
SHARED_MESHES = Path(os.environ.get("FREESHELL_TEST_MESHES") or PROJECT_ROOT.parent / "shared" / "meshes")
UNDER_CI = os.environ.get("CI", "").lower() not in ("", "0", "false", "no")


def missing(message: str) -> NoReturn:
    """Stop a test whose input from outside the project is absent: a failure under CI, where it
    must be there, else a skip; ``message`` (one line) says what is missing and where it goes."""
    if UNDER_CI:
        pytest.fail(f"{message} (required under CI)", pytrace=False)
    pytest.skip(message)


@pytest.fixture(scope="session")
def shared_meshes() -> Path:
    """The folder of real meshes made outside the project (read them there, never copy them)."""
    if not SHARED_MESHES.is_dir():
        missing(f"real test meshes not found: put them in {SHARED_MESHES} or set FREESHELL_TEST_MESHES to their folder")
    return SHARED_MESHES


@pytest.fixture(scope="session")
def klipper_sources() -> Path:
    """Klipper's source tree (``../shared/klipper``, or ``$FREESHELL_KLIPPER``)."""
    from freeshell_fab.hardware_mocks.klipper import KlipperUnavailable, klipper_source

    try:
        return klipper_source()
    except KlipperUnavailable as reason:
        missing(str(reason))


@pytest.fixture(scope="session")
def klippy(klipper_sources, tmp_path_factory):
    """Klipper's real host in batch mode (:mod:`freeshell_fab.hardware_mocks.klipper`): a copy of
    its sources in a temporary folder, its dependencies in a cached environment."""
    from freeshell_fab.hardware_mocks.klipper import KlipperUnavailable, Klippy

    try:
        return Klippy(tmp_path_factory.mktemp("klipper"), klipper_sources)
    except KlipperUnavailable as reason:
        missing(f"Klipper cannot run here: {reason}")


@pytest.fixture(scope="session")
def chromium() -> str:
    """The headless browser that draws the reports' 3D views (Debian package ``chromium``)."""
    found = shutil.which("chromium") or shutil.which("chromium-browser")
    if found is None:
        missing("chromium is not installed (apt-get install chromium)")
    return found


@dataclass
class Plates:
    """The network tests' plates: the mesh, its MK4 ``plate.gcode`` and X1 ``plate.gcode.3mf``."""

    mesh: Path
    gcode: Path
    gcode_3mf: Path


@pytest.fixture(scope="session")
def small_plates(tmp_path_factory) -> Plates:
    """A 60 mm car-panel job (30 faces) sliced for the MK4 (``plate.gcode``, 41k lines) and for the
    X1 (``plate.gcode.3mf``): small enough that OctoPrint's virtual printer runs it in well under a
    minute, real enough to be the product's output."""
    from network_fixtures import run_cli

    folder = tmp_path_factory.mktemp("network-plates")
    mesh = folder / "car.obj"
    assert run_cli("example", "car", "-o", mesh).exit_code == 0
    for preset, out in (("mk4-pla", "mk4"), ("x1-pla", "x1")):
        result = run_cli("print", mesh, "--size", "60", "--faces", "30", "--profile", preset, "--dry-run",
                         "--out", folder / out)
        assert result.exit_code == 0, result.output
    return Plates(mesh=mesh, gcode=folder / "mk4" / "plate.gcode", gcode_3mf=folder / "x1" / "plate.gcode.3mf")


@pytest.fixture()
def cli():
    """Run ``freeshell-fab`` in-process: ``cli("mesh", "a.obj", "-o", "b.obj")`` -> Result."""
    from freeshell_fab.cli import app

    runner = CliRunner()

    def run(*args: str):
        return runner.invoke(app, [str(a) for a in args], catch_exceptions=False)

    return run


@pytest.fixture(autouse=True)
def _no_user_profiles(monkeypatch, tmp_path_factory):
    """Tests see only the shipped profiles unless they pass a profiles directory themselves."""
    from freeshell_fab.profiles import loader

    monkeypatch.delenv("FREESHELL_PROFILES", raising=False)
    monkeypatch.setattr(loader, "DEFAULT_USER_DIR", tmp_path_factory.mktemp("home") / "no-user-profiles")
