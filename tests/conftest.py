"""Shared test fixtures: the real meshes in ../shared/meshes and a CLI runner."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

PROJECT_ROOT = Path(__file__).resolve().parent.parent
SHARED_MESHES = PROJECT_ROOT.parent / "shared" / "meshes"


@pytest.fixture(scope="session")
def shared_meshes() -> Path:
    """The folder of real meshes made outside the project (read them there, never copy them)."""
    if not SHARED_MESHES.is_dir():
        pytest.fail(f"real test meshes not found at {SHARED_MESHES}")
    return SHARED_MESHES


@pytest.fixture(scope="session")
def klippy(tmp_path_factory):
    """Klipper's real host in batch mode (:mod:`freeshell_fab.hardware_mocks.klipper`): a copy of
    ``../shared/klipper`` in a temporary folder, its dependencies in a cached environment."""
    from freeshell_fab.hardware_mocks.klipper import Klippy, KlipperUnavailable, klipper_source

    klipper_source()  # missing sources fail, as missing meshes do
    try:
        return Klippy(tmp_path_factory.mktemp("klipper"))
    except KlipperUnavailable as reason:
        pytest.skip(f"Klipper cannot run here: {reason}")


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
