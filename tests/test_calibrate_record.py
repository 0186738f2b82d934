"""calibrate record: measurements -> the user's material or preset -> the next flatten uses them."""

from __future__ import annotations

import hashlib
import json
from types import SimpleNamespace

import numpy as np
import pytest

from freeshell_fab.calibrate.record import gap_rate_estimate, gap_rate_estimates, record_gap_rate, shrink_rates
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
                 "-m", "0.12:0", "-m", "0.14:0", "-m", "0.16:0", "-m", "0.18:0.25", "-m", "0.20:0", "-m", "0.22:0.3",
                 "--profiles-dir", tmp_path, "--json")
    assert result.exit_code == 0, result.stderr
    values = json.loads(result.stdout)["values"]
    # 0.18 stayed open but 0.20 closed: the rate lies near them, and the spread is wider than one step
    rate, spread = values["shrink_rate"]["85.0"], values["shrink_spread"]["85.0"]
    assert 0.18 < rate < 0.21 and 0.01 < spread < 0.05
    profile = resolve_profile("x1-pla", profiles_dir=tmp_path, temperature_c=85)
    assert profile.shrink_rate() == pytest.approx(rate) and profile.material.shrink_spread_at(85) == pytest.approx(spread)
    assert flatten_mesh(_cylinder_patch(), profile).params["shrink_rate"] == pytest.approx(rate)


def test_gap_rate_tolerance_and_env_dir(cli, tmp_path, monkeypatch):
    monkeypatch.setenv("FREESHELL_PROFILES", str(tmp_path))
    result = cli("calibrate", "record", "--material", "sanlv", "--test", "gap-rate",
                 "-m", "0.10:0.02", "-m", "0.12:0.05", "--tolerance", "0.03")
    assert result.exit_code == 0, result.stderr
    assert resolve_profile("x1-sanlv").material.shrink_rate[75.0] == pytest.approx(0.11, abs=0.002)  # between the two


def test_gap_rate_estimate_finds_the_rate_and_spread_the_units_were_drawn_with():
    """Units drawn by the closing rule of the prediction (rate N(0.15, 0.02), each printed off by
    the X1's XY tolerance on both anchors): the estimate finds both, within twice their sampling
    error (measured over 40 seeds: rate 0.150 +- 0.0026, spread 0.018 +- 0.0028)."""
    rng = np.random.default_rng(0)
    rates = np.repeat(np.round(np.arange(0.08, 0.225, 0.02), 2), 25)  # 200 units
    b = 12.0 / (np.sqrt(3.0) * (1.0 - rates))  # the units' connector lengths, 12 mm tiles
    length_sd = np.sqrt(2.0) * resolve_profile("x1-pla").printer.xy_tolerance_mm
    shrink = 0.15 + rng.normal(0.0, 0.02, len(rates))
    closed = shrink >= 1.0 - (b - rates * b) / (b + rng.normal(0.0, length_sd, len(rates)))
    rate, spread = gap_rate_estimate(list(zip(rates, closed)), b, length_sd)
    assert rate == pytest.approx(0.15, abs=0.005) and spread == pytest.approx(0.02, abs=0.006)


def test_recorded_spread_sets_the_next_jobs_margins(tmp_path):
    """Units that overlap over four rate steps (a spread of ~0.028 about the shipped rates): the
    shipped layout would close in fewer than 95 % of prints with that spread, the next job's
    layout is given the margins that bring it back above, about 3.3 of the new spreads wide."""
    from freeshell_fab.fidelity.predict import connector_needs
    from freeshell_fab.fidelity.tolerances import close_probabilities
    from freeshell_fab.flatten import flatten_mesh

    pla = resolve_profile("x1-pla")
    pattern = [True, True, False, True, False, True, False, False]  # closed / open from r - 0.07 up
    units = [(f"{t:g}:{centre + d:.2f}", (t, round(centre + d, 2), 0.0 if ok else 0.3))
             for t, centre in ((75.0, 0.14), (80.0, 0.18)) for d, ok in zip(np.arange(-0.07, 0.08, 0.02), pattern)]
    values = record_gap_rate(pla, "pla", units, tmp_path).values
    assert values["shrink_rate"] == {75.0: pytest.approx(0.14, abs=0.001), 80.0: pytest.approx(0.18, abs=0.001)}
    assert values["shrink_spread"][75.0] == pytest.approx(0.028, abs=0.002)
    recorded = resolve_profile("x1-pla", profiles_dir=tmp_path)

    def chance(layout, profile):
        return close_probabilities(*connector_needs(layout, profile.process), profile)[1]

    shipped, after = flatten_mesh(_cylinder_patch(), pla), flatten_mesh(_cylinder_patch(), recorded)
    assert chance(shipped, pla) >= 0.95 > chance(shipped, recorded)
    assert chance(after, recorded) >= 0.95 and after.metrics["cut"] == shipped.metrics["cut"]
    assert after.metrics["closing"]["tightened"] > 0
    spread = np.hypot(recorded.material.shrink_spread_at(79.0), np.sqrt(2.0) * 0.05 * 0.9 / 6.9)  # rate and length
    assert after.metrics["closing"]["margin"] > shipped.metrics["closing"]["margin"] + 0.03
    assert after.metrics["closing"]["margin"] >= 3.0 * spread


def test_recorded_rate_moves_the_next_jobs_margin_by_as_much(cli, tmp_path):
    """Units heated at 80 C that close up to 0.15 and stay open from 0.17 (the shipped table says
    0.18 there): the heat band 78-80 C now shrinks 0.012 less at its cool end, and the next job's
    smallest margin is 0.012 smaller, the layout being the same (it is designed at 75 C)."""
    from freeshell_fab.flatten import flatten_mesh

    result = cli("calibrate", "record", "--material", "pla", "--test", "gap-rate", *[
        arg for r, gap in ((0.13, 0), (0.15, 0), (0.17, 0.2), (0.19, 0.3)) for arg in ("-m", f"80:{r}:{gap}")],
        "--profiles-dir", tmp_path)
    assert result.exit_code == 0, result.stderr
    recorded = resolve_profile("x1-pla", profiles_dir=tmp_path)
    rate_80 = recorded.material.shrink_rate[80.0]
    assert rate_80 == pytest.approx(0.16, abs=0.002)
    shipped, after = flatten_mesh(_cylinder_patch(), resolve_profile("x1-pla")), flatten_mesh(_cylinder_patch(), recorded)
    assert after.tiles == shipped.tiles  # designed at 75 C: the same layout
    cool = (after.metrics["closing"]["heat_rate"][0], shipped.metrics["closing"]["heat_rate"][0])
    assert cool == pytest.approx((0.14 + 0.6 * (rate_80 - 0.14), 0.164))
    assert after.metrics["closing"]["margin"] - shipped.metrics["closing"]["margin"] == pytest.approx(cool[0] - cool[1])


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
    rows = [("a", (0.10, 0.0)), ("b", (0.14, 0.0)), ("c", (0.12, 0.0)), ("d", (0.16, 0.4)), ("e", (80.0, 0.18, 0.0)),
            ("f", (80.0, 0.2, 0.1))]
    rates, spreads, details = gap_rate_estimates(rows, 75.0, lambda r: 7.9, 0.07)
    assert set(rates) == {75.0, 80.0} and 0.14 < rates[75.0] < 0.16 and 0.18 < rates[80.0] < 0.2
    assert all(0.004 < s < 0.012 for s in spreads.values())  # parted at one step: near the default 0.01
    assert "at 75 C: rate" in details[-2] and "(3 closed, 1 open)" in details[-2]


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
        ("gap-rate", ["0.08:0.3", "0.10:0.5"], "no unit closed fully at 75 C (the smallest rate 0.08 stayed open)"),
        ("gap-rate", ["0.1:0", "0.12:0"], "every unit closed at 75 C (up to rate 0.12)"),
        ("gap-rate", ["0.7:0"], "gap rate 0.7 is outside 0 < r < 0.5"),
        ("gap-rate", ["0.1:0", "120:0.1:0.2"], "bath temperature 120 C is outside 0-100 C"),
        ("gap-rate", ["0.1:0:0:1"], "a gap-rate measurement is RATE:GAP or TEMP:RATE:GAP"),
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
    from freeshell_fab.calibrate import record_shrink
    from freeshell_fab.profiles import loader, resolve_profile

    monkeypatch.setattr(loader, "DEFAULT_USER_DIR", tmp_path / "user-profiles")
    result = record_shrink("pla", [("75:20:16", (75.0, 20.0, 16.0))])
    assert (tmp_path / "user-profiles" / "materials" / "pla.toml").is_file(), result.written
    assert resolve_profile("x1-pla").shrink_rate() == pytest.approx(0.2)
