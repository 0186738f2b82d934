"""The print-time estimate (freeshell_fab/slicer/planner.py): hand-made moves with known answers,
and real jobs within 5 % of the print time of Klipper's own planner (klippy batch mode) on each
printer's config (Marlin and Klipper flavour)."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from freeshell_fab.hardware_mocks.klipper import STOCK_CONFIGS, printer_config

from freeshell_fab.errors import SliceError
from freeshell_fab.profiles.loader import load_printer
from freeshell_fab.slicer.planner import MotionLimits, estimate_seconds, line_seconds, plan_seconds, read_motion

LIMITS = MotionLimits(max_velocity_mm_s=100.0, max_accel_mm_s2=1000.0, junction_deviation_mm=0.013,
                      max_z_velocity_mm_s=5.0, max_z_accel_mm_s2=100.0, max_e_velocity_mm_s=25.0,
                      max_e_accel_mm_s2=500.0)


def trapezoid(length, v, a, v_in=0.0, v_out=0.0):
    """Seconds of one move that reaches its cruise speed ``v``: ramps plus the cruise between them."""
    ramps = (2 * v * v - v_in ** 2 - v_out ** 2) / (2 * a)
    assert ramps <= length, "the move must reach its cruise speed"
    return (v - v_in) / a + (v - v_out) / a + (length - ramps) / v


# ---------------------------------------------------------------------------- hand-made moves


def test_one_long_move_is_a_trapezoid_and_a_short_one_a_triangle():
    assert estimate_seconds("G1 X100 F6000\n", LIMITS) == pytest.approx(100 / 100 + 100 / 1000)
    # 1 mm never reaches 100 mm/s: accelerate over half of it, brake over the other half
    assert estimate_seconds("G1 X1 F6000\n", LIMITS) == pytest.approx(2 * math.sqrt(1.0 / 1000))
    # a feed above the printer's top speed runs at the top speed
    assert estimate_seconds("G1 X100 F60000\n", LIMITS) == pytest.approx(1.1)


def test_a_straight_line_in_many_pieces_takes_the_time_of_one_move():
    pieces = "".join(f"G1 X{x} F6000\n" for x in range(1, 101))
    assert estimate_seconds(pieces, LIMITS) == pytest.approx(estimate_seconds("G1 X100 F6000\n", LIMITS))


def test_a_square_corner_is_taken_at_the_junction_deviation_speed():
    # Marlin's and Klipper's corner rule at 90 degrees: v^2 = a * jd * sin(45) / (1 - sin(45))
    s = math.sin(math.pi / 4)
    corner = math.sqrt(1000 * 0.013 * s / (1 - s))
    expected = 2 * trapezoid(100, 100, 1000, 0.0, corner)
    assert estimate_seconds("G1 X100 F6000\nG1 Y100\n", LIMITS) == pytest.approx(expected)
    # a reversal stops: two moves from rest to rest
    assert estimate_seconds("G1 X100 F6000\nG1 X50\n", LIMITS) == pytest.approx(trapezoid(100, 100, 1000) + trapezoid(50, 100, 1000))


def test_z_moves_run_at_the_z_limits_and_scale_a_diagonal_move():
    assert estimate_seconds("G1 Z10 F6000\n", LIMITS) == pytest.approx(10 / 5 + 5 / 100)
    # X and Z together: the Z axis still moves at 5 mm/s with 100 mm/s^2, so the move takes as long
    assert estimate_seconds("G1 X10 Z10 F6000\n", LIMITS) == pytest.approx(10 / 5 + 5 / 100)


def test_retractions_run_at_the_extruder_limits_and_stop_the_head():
    assert estimate_seconds("M83\nG1 E-5 F2700\n", LIMITS) == pytest.approx(5 / 25 + 25 / 500)
    apart = 2 * estimate_seconds("G1 X100 F6000\n", LIMITS) + 2 * estimate_seconds("M83\nG1 E-1 F2100\n", LIMITS)
    assert estimate_seconds("M83\nG1 X100 F6000\nG1 E-1 F2100\nG1 E1\nG1 X200 F6000\n", LIMITS) == pytest.approx(apart)


def test_extruding_after_a_travel_slows_to_the_extruder_corner_speed():
    # 0 -> 0.05 mm of filament per mm: Klipper's instantaneous_corner_velocity 1 mm/s allows 1 / 0.05 mm/s
    expected = trapezoid(50, 100, 1000, 0.0, 20.0) + trapezoid(50, 100, 1000, 20.0, 0.0)
    assert estimate_seconds("M83\nG1 X50 F6000\nG1 X100 E2.5\n", LIMITS) == pytest.approx(expected)


def test_dwells_count_and_stop_heating_waits_do_neither():
    one = estimate_seconds("G1 X100 F6000\n", LIMITS)
    assert estimate_seconds("G1 X100 F6000\nG4 P500\nG1 X200\n", LIMITS) == pytest.approx(2 * one + 0.5)
    assert estimate_seconds("G1 X100 F6000\nM109 S215\nM190 S60\nG1 X200\n", LIMITS) == pytest.approx(
        estimate_seconds("G1 X200 F6000\n", LIMITS))


def test_m204_m220_and_relative_moves():
    assert estimate_seconds("M204 S500\nG1 X100 F6000\n", LIMITS) == pytest.approx(1 + 100 / 500)
    assert estimate_seconds("M220 S50\nG1 X100 F6000\n", LIMITS) == pytest.approx(100 / 50 + 50 / 1000)
    assert estimate_seconds("G1 X50 F6000\nG91\nG1 X-50\n", LIMITS) == pytest.approx(2 * trapezoid(50, 100, 1000))


def test_line_seconds_put_each_move_on_its_line():
    text = "G90\nG1 X100 F6000\n; a comment\nG4 P250\nG1 Y100\n"
    seconds = line_seconds(text, LIMITS)
    assert seconds.sum() == pytest.approx(estimate_seconds(text, LIMITS))
    assert seconds[0] == seconds[2] == 0 and seconds[3] == pytest.approx(0.25)
    assert seconds[1] == pytest.approx(1.1) and seconds[4] == pytest.approx(1.1)


def test_absolute_e_with_g92_resets():
    motion = read_motion("M82\nG1 X10 E1 F600\nG92 E0\nG1 X20 E1\n")
    assert np.diff(motion.xyze[:, 3]).tolist() == [1.0, 1.0]
    assert plan_seconds(motion, LIMITS).shape == (2,)


def test_malformed_numbers_name_the_line():
    with pytest.raises(SliceError, match=r"job.gcode: line 2: malformed number in 'G1 X1..2'"):
        read_motion("G1 X1\nG1 X1..2\n", "job.gcode")


# ---------------------------------------------------------------------------- against Klippy


def _klippy_seconds(klippy, printer, gcode, work) -> float:
    """Klippy's print time of ``gcode`` on the printer's config, less its time for the homing alone:
    batch mode has no endstops, so G28 moves each axis its whole homing distance, time a real
    printer does not spend and the estimate does not count; for a Klipper printer, less its time for
    the start code, whose PRINT_START macro (homing, gantry levelling, purge) lives in the printer's
    config, where the estimate cannot see it. The extrusion check is made generous:
    it is test_klipper_batch's subject, not this file's."""
    stock = (klippy.root / "config" / STOCK_CONFIGS[printer.name].file).read_text(encoding="utf-8")
    config = printer_config(printer, stock) + "[extruder]\nmax_extrude_cross_section: 1.0\n"
    homing = work / "homing.gcode"
    start = gcode.read_text(encoding="utf-8").split(";START_GCODE\n")[1].split(";END_START_GCODE")[0]
    homing.write_text(start if printer.flavor == "klipper" else "G28\n", encoding="utf-8")
    runs = [klippy.run(config, path, STOCK_CONFIGS[printer.name].dictionaries, work / path.stem) for path in (homing, gcode)]
    for run in runs:
        assert run.completed, run.refused
    return runs[1].print_time_s - runs[0].print_time_s


def _header_seconds(gcode) -> float:
    return float(re.search(r"^; estimated printing time seconds = (\d+)", gcode.read_text(), re.M).group(1))


@pytest.mark.parametrize("name", sorted(STOCK_CONFIGS))
def test_shrink_calibration_estimate_within_5_percent_of_klippy(klippy, cli, tmp_path, name):
    gcode = tmp_path / "shrink.gcode"
    result = cli("calibrate", "shrink", "--profile", f"{name}-pla", "-o", gcode)
    assert result.exit_code == 0, result.output
    printer = load_printer(name)
    firmware = _klippy_seconds(klippy, printer, gcode, tmp_path)
    assert _header_seconds(gcode) == pytest.approx(firmware, rel=0.05, abs=1.0)


def test_mk4_mask_estimate_within_5_percent_of_klippy(klippy, cli, tmp_path):
    mesh, job = tmp_path / "mask.obj", tmp_path / "job"
    assert cli("example", "mask", "-o", mesh).exit_code == 0
    result = cli("print", mesh, "--faces", "241", "--profile", "mk4-pla", "--dry-run", "--out", job)
    assert result.exit_code == 0, result.output
    gcode = job / "plate.gcode"
    firmware = _klippy_seconds(klippy, load_printer("mk4"), gcode, tmp_path)
    assert firmware > 3600  # a real job of hours: an estimate 25 % short (the old one) fails
    assert _header_seconds(gcode) == pytest.approx(firmware, rel=0.05)
