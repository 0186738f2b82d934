"""The rule that matters: a filament that cannot shrink as much as the layout needs is refused,
with the rate, the need and what to change. Polyterra (0.04 at 75 C) is the test case."""

from __future__ import annotations

import re

import pytest

from freeshell_fab.errors import ProfileError
from freeshell_fab.profiles import resolve_profile
from freeshell_fab.profiles.checks import check_material_shrink, closest_sufficient_temperature
from freeshell_fab.profiles.loader import load_material, save_material


def _refusal(profile, required, **kwargs) -> str:
    with pytest.raises(ProfileError) as caught:
        check_material_shrink(profile, required, **kwargs)
    message = str(caught.value)
    assert "\n" not in message
    return message


def test_enough_shrink_passes():
    assert check_material_shrink(resolve_profile("x1-pla"), 0.12) is None
    assert check_material_shrink(resolve_profile("x1-pla"), 0.14) is None  # exactly the rate is enough
    assert check_material_shrink(resolve_profile("x1-polyterra"), 0.04) is None


def test_polyterra_is_refused_with_rate_need_and_other_filaments():
    message = _refusal(resolve_profile("x1-polyterra"), 0.12)
    assert message.startswith("material 'polyterra' (Polymaker) shrinks 0.04 at 75 C, but the layout needs 0.12")
    # no temperature in 70-80 C helps PolyTerra (0.06 at most) ...
    assert "no bath temperature in its measured 70-80 C is enough (at most 0.06 at 80 C)" in message
    # ... but these shipped filaments are enough at 75 C, best first, and polyterra is not offered
    offered = re.search(r"another filament at 75 C: (.*?) \(--material NAME\)", message).group(1)
    names = [item.split(" ")[0] for item in offered.split(", ")]
    assert names[0] == "polylite" and set(names) == {"polylite", "sanlv", "pla", "bamboo", "tinmorry", "esun"}
    assert "polylite (0.18)" in offered and "esun (0.12)" in offered
    assert "smaller gaps" in message and "finer remesh" in message


def test_a_hotter_bath_is_offered_when_it_suffices():
    message = _refusal(resolve_profile("x1-polyterra"), 0.05)
    # 0.04 at 75 C, 0.06 at 80 C: 0.05 is reached at 77.5 C
    assert "a hotter bath: 77.5 C gives 0.05 (--temperature 77.5)" in message
    # Tinmorry needs 0.135 -> between 75 (0.13) and 80 (0.14): 77.5 C
    message = _refusal(resolve_profile("x1-tinmorry"), 0.135)
    assert "a hotter bath: 77.5 C gives 0.135" in message


def test_when_no_filament_suffices_at_this_temperature_other_baths_are_offered():
    message = _refusal(resolve_profile("x1-polyterra"), 0.2)
    assert "another filament and bath: polylite at 76.5 C (0.207), sanlv at 79.5 C (0.203)" in message
    # nothing shipped reaches 0.3 anywhere in 70-80 C: only the layout can change
    message = _refusal(resolve_profile("x1-polyterra"), 0.3)
    assert "another filament" not in message and "smaller gaps" in message


def test_the_safety_margin_counts():
    profile = resolve_profile("x1-pla", overrides=["process.shrink_safety_margin=0.02"])
    message = _refusal(profile, 0.13)
    assert "shrinks 0.12 at 75 C after the 0.02 safety margin, but the layout needs 0.13" in message
    assert "76.5 C gives 0.132" in message  # (0.14 + 1.5/5*0.04) - 0.02


def test_an_explicit_temperature_is_checked_instead_of_the_profiles():
    profile = resolve_profile("x1-sanlv")  # 0.14 at 75 C
    assert check_material_shrink(profile, 0.2, temperature_c=80) is None
    message = _refusal(profile, 0.2, temperature_c=70)
    assert "shrinks 0.11 at 70 C" in message and "a hotter bath: 79.5 C gives 0.203" in message  # 0.14 + 4.5/5 * 0.07
    with pytest.raises(ProfileError, match="no shrink rate measured at 85 C"):
        check_material_shrink(profile, 0.1, temperature_c=85)


def test_a_calibrated_user_filament_is_offered(tmp_path):
    mine = load_material("pla").model_copy(update={"name": "mine", "vendor": "me", "shrink_rate": {75.0: 0.25}})
    save_material(mine, tmp_path / "materials" / "mine.toml")
    message = _refusal(resolve_profile("x1-polyterra"), 0.2, profiles_dir=tmp_path)
    assert "another filament at 75 C: mine (0.25)" in message


def test_closest_sufficient_temperature():
    sanlv = load_material("sanlv")
    assert closest_sufficient_temperature(sanlv, 0.175, 75.0) == (77.5, pytest.approx(0.175))
    assert closest_sufficient_temperature(sanlv, 0.10, 75.0) == (75.0, pytest.approx(0.14))
    assert closest_sufficient_temperature(sanlv, 0.22, 75.0) is None
    # the margin lowers every rate
    assert closest_sufficient_temperature(sanlv, 0.175, 75.0, margin=0.035)[0] == 80.0


@pytest.mark.parametrize("required", [-0.1, 1.0, 1.5])
def test_required_shrink_must_be_a_rate(required):
    with pytest.raises(ProfileError, match="outside 0 <= rate < 1"):
        check_material_shrink(resolve_profile("x1-pla"), required)
