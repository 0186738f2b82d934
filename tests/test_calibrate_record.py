"""calibrate record: measurements -> the user's material or preset -> the next flatten uses them."""

from __future__ import annotations

import hashlib
import json
from types import SimpleNamespace

import numpy as np
import pytest

from freeshell_fab.calibrate.record import closed_gap_rate, shrink_rates
from freeshell_fab.profiles import resolve_profile
from freeshell_fab.profiles.loader import SHIPPED_DIR


@pytest.fixture(autouse=True)
def _no_user_profiles(monkeypatch):
    monkeypatch.delenv("FREESHELL_PROFILES", raising=False)


def _digest(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _cylinder_patch():
    """A developable patch (part of a 40 mm cylinder), 16 faces of about 11 mm: fast to flatten."""
    theta, z = np.meshgrid(np.linspace(-0.45, 0.45, 5), np.linspace(0.0, 24.0, 3))
    vertices = np.column_stack([40 * np.sin(theta).ravel(), 40 * np.cos(theta).ravel(), z.ravel()])
    faces = []
    for j in range(2):
        for i in range(4):
            a = j * 5 + i
            faces += [(a, a + 1, a + 6), (a, a + 6, a + 5)]
    return SimpleNamespace(vertices=vertices, faces=np.array(faces))


def test_shrink_record_reaches_flatten(cli, tmp_path):
    from freeshell_fab.flatten import flatten_mesh

    shipped = SHIPPED_DIR / "materials" / "pla.toml"
    before = _digest(shipped)
    result = cli("calibrate", "record", "--material", "pla", "--test", "shrink",
                 "-m", "75:20.0:17.4", "-m", "75:20.1:17.5", "-m", "80:20.0:16.2", "--profiles-dir", tmp_path, "--json")
    assert result.exit_code == 0, result.stderr
    data = json.loads(result.stdout)
    rate_75 = round(np.mean([1 - 17.4 / 20.0, 1 - 17.5 / 20.1]), 4)
    assert data["values"]["shrink_rate"] == {"75.0": rate_75, "80.0": 0.19}
    assert data["written"] == str(tmp_path / "materials" / "pla.toml")
    assert _digest(shipped) == before  # the shipped file is untouched

    profile = resolve_profile("x1-pla", profiles_dir=tmp_path)
    assert profile.shrink_rate() == pytest.approx(rate_75)
    assert profile.material.shrink_rate[70.0] == 0.10  # unmeasured temperatures keep their rate
    assert resolve_profile("x1-pla", profiles_dir=tmp_path, temperature_c=80).shrink_rate() == pytest.approx(0.19)
    layout = flatten_mesh(_cylinder_patch(), profile)
    assert layout.params["shrink_rate"] == pytest.approx(rate_75)
    assert resolve_profile("x1-pla").shrink_rate() == pytest.approx(0.14)  # without the dir: shipped


def test_gap_rate_record_new_temperature(cli, tmp_path):
    from freeshell_fab.flatten import flatten_mesh

    result = cli("calibrate", "record", "--material", "pla", "--test", "gap-rate", "--temperature", "85",
                 "-m", "0.12:0", "-m", "0.14:0", "-m", "0.16:0", "-m", "0.18:0.25", "-m", "0.20:0",
                 "--profiles-dir", tmp_path)
    assert result.exit_code == 0, result.stderr
    assert "closed_gap_rate = 0.16" in result.stdout  # 0.20 closed too, but 0.18 did not: not trusted
    profile = resolve_profile("x1-pla", profiles_dir=tmp_path, temperature_c=85)
    assert profile.shrink_rate() == pytest.approx(0.16)
    assert flatten_mesh(_cylinder_patch(), profile).params["shrink_rate"] == pytest.approx(0.16)


def test_gap_rate_tolerance_and_env_dir(cli, tmp_path, monkeypatch):
    monkeypatch.setenv("FREESHELL_PROFILES", str(tmp_path))
    result = cli("calibrate", "record", "--material", "sanlv", "--test", "gap-rate",
                 "-m", "0.10:0.02", "-m", "0.12:0.05", "--tolerance", "0.03")
    assert result.exit_code == 0, result.stderr
    assert resolve_profile("x1-sanlv").material.shrink_rate[75.0] == pytest.approx(0.10)


def test_default_profiles_dir_is_in_the_home(cli, tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path))
    result = cli("calibrate", "record", "--material", "esun", "--test", "shrink", "-m", "70:20:18")
    assert result.exit_code == 0, result.stderr
    written = tmp_path / ".config" / "freeshell-fab" / "profiles" / "materials" / "esun.toml"
    assert written.is_file()
    assert resolve_profile("x1-esun", profiles_dir=written.parent.parent, temperature_c=70).shrink_rate() == pytest.approx(0.1)


def test_tile_speed_record_writes_the_preset(cli, tmp_path):
    result = cli("calibrate", "record", "--material", "pla", "--test", "tile-speed",
                 "-m", "100:0.24:11.99", "-m", "160:0.24:11.7", "-m", "120:0.30:12.0", "-m", "140:0.30:11.5",
                 "-m", "80:0.18:12.0:11.99", "--profiles-dir", tmp_path, "--json")
    assert result.exit_code == 0, result.stderr
    data = json.loads(result.stdout)
    assert data["values"]["tile_speed_mm_s"] == 120.0 and data["values"]["tile_layer_height_mm"] == 0.30
    profile = resolve_profile("x1-pla", profiles_dir=tmp_path)
    assert profile.process.tile_speed_mm_s == 120.0
    assert profile.process.tile_layer_height_mm == 0.30
    assert profile.process.connector_thickness_mm == pytest.approx(0.6)  # whole tile layers
    assert profile.material.name == "pla" and profile.printer.name == "x1"


def test_computations():
    assert shrink_rates([("a", (75.0, 20.0, 17.2))])[0] == {75.0: 0.14}
    rows = [("a", (0.10, 0.0)), ("b", (0.14, 0.0)), ("c", (0.12, 0.0)), ("d", (0.16, 0.4))]
    assert closed_gap_rate(rows)[0] == 0.14


@pytest.mark.parametrize(
    "test, values, message",
    [
        ("shrink", ["75:-20:17"], "-20 is negative"),
        ("shrink", ["75:20:21"], "length after heating 21 mm is longer than before (20 mm)"),
        ("shrink", ["75:abc:17"], "'abc' is not a number"),
        ("shrink", ["75:20"], "a shrink measurement is TEMP:BEFORE:AFTER"),
        ("shrink", ["75:20:0"], "length after heating 0 mm must be positive"),
        ("shrink", ["120:20:17"], "bath temperature 120 C is outside 0-100 C"),
        ("shrink", ["75:20:nan"], "'nan' is not a finite number"),
        ("gap-rate", ["0.08:0.3", "0.10:0.5"], "no unit closed fully (the smallest rate 0.08 left a' = 0.3 mm)"),
        ("gap-rate", ["0.7:0"], "gap rate 0.7 is outside 0 < r < 0.5"),
        ("gap-rate", ["0.1:0", "0.1:0.2"], "gap rate 0.1 is given twice"),
        ("gap-rate", ["0.1:-0.2"], "-0.2 is negative"),
        ("tile-speed", ["100:0.24:12.5"], "length after heating 12.5 mm is longer than before (12 mm)"),
        ("tile-speed", ["100:0.24:11.0"], "no measured tile setting kept its length"),
        ("tile-speed", ["100:0.25:12.0"], "no measured tile setting kept its length"),
    ],
)
def test_bad_measurements_refused(cli, tmp_path, test, values, message):
    args = [arg for value in values for arg in ("-m", value)]
    result = cli("calibrate", "record", "--material", "pla", "--test", test, *args, "--profiles-dir", tmp_path)
    assert result.exit_code == 2
    assert result.stderr.startswith("error: ") and message in result.stderr, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "materials").exists() and not (tmp_path / "presets").exists()


def test_unknown_material_and_missing_measurements(cli, tmp_path):
    unknown = cli("calibrate", "record", "--material", "plaa", "--test", "shrink", "-m", "75:20:17", "--profiles-dir", tmp_path)
    assert unknown.exit_code == 2 and "unknown material 'plaa': did you mean pla" in unknown.stderr
    none = cli("calibrate", "record", "--material", "pla", "--test", "shrink", "--profiles-dir", tmp_path)
    assert none.exit_code == 2


def test_recorded_material_in_default_user_dir_is_used_without_flags(monkeypatch, tmp_path):
    """`calibrate record` with no --profiles-dir writes the default user folder; the next resolve reads it."""
    from freeshell_fab.profiles import loader, resolve_profile
    from freeshell_fab.calibrate import record_shrink

    monkeypatch.setattr(loader, "DEFAULT_USER_DIR", tmp_path / "user-profiles")
    result = record_shrink("pla", [("75:20:16", (75.0, 20.0, 16.0))])
    assert (tmp_path / "user-profiles" / "materials" / "pla.toml").is_file(), result.written
    assert resolve_profile("x1-pla").shrink_rate() == pytest.approx(0.2)
