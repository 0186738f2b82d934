"""Default calibration sweeps come from the profile's limits, so a default is never refused."""

from __future__ import annotations

import numpy as np
import pytest

from freeshell_fab.calibrate import parse_tile_groups, tile_speed_print
from freeshell_fab.calibrate.sweeps import default_rates, default_temperatures, default_tile_groups, default_tile_speeds
from freeshell_fab.errors import ProfileError
from freeshell_fab.profiles import resolve_profile


def test_speeds_stop_at_the_printer_limit_and_print_it():
    ender = resolve_profile("ender3-pla")  # max_print_speed_mm_s 150
    assert default_tile_speeds(ender).tolist() == [40, 60, 80, 100, 120, 140, 150]
    x1 = resolve_profile("x1-pla")
    assert default_tile_speeds(x1).tolist() == [40, 60, 80, 100, 120, 140, 160]  # the paper's sweep
    slow = resolve_profile("ender3-pla", overrides=["printer.max_print_speed_mm_s=110", "process.tile_speed_mm_s=100"])
    assert default_tile_speeds(slow).tolist() == [40, 60, 80, 100, 110]


def test_layer_groups_stop_at_three_quarters_of_the_nozzle():
    assert list(default_tile_groups(resolve_profile("mk4-pla"))) == ["G4", "G5", "G6", "G7", "G8"]
    fine = resolve_profile("mk4-pla", overrides=["printer.nozzle_diameter_mm=0.25"])
    assert default_tile_groups(fine) == {"G4": 0.06, "G5": 0.12, "G6": 0.18}
    with pytest.raises(ProfileError, match=r"G8 \(0.3 mm layers\) is above 0.1875 mm.*nozzle_diameter_mm 0.25"):
        tile_speed_print(fine, [60], parse_tile_groups("G8"))


def test_gap_rates_bracket_the_materials_own_rate():
    assert np.allclose(default_rates(resolve_profile("x1-pla")), np.arange(0.08, 0.2001, 0.02))  # the paper's
    polylite = resolve_profile("x1-polylite", temperature_c=80)  # 0.27 at 80 C
    rates = default_rates(polylite)
    assert rates.min() <= 0.27 <= rates.max() and np.allclose(np.diff(rates), 0.02)
    weak = default_rates(resolve_profile("x1-polyterra"))  # 0.04: no rate at or below zero
    assert weak.min() > 0 and weak.min() <= 0.04 <= weak.max()


def test_temperatures_include_the_process_bath():
    assert default_temperatures(resolve_profile("x1-pla")).tolist() == [70, 75, 80]
    assert default_temperatures(resolve_profile("x1-pla", temperature_c=77.5)).tolist() == [70, 75, 77.5, 80]
