"""The Klipper batch harness (hardware_mocks/klipper.py): configs made from printer profiles, and
what a run reports, checked against a real klippy run of small G-code files."""

from __future__ import annotations

import configparser

import pytest
from freeshell_fab.hardware_mocks.klipper import STOCK_CONFIGS, printer_config, square_corner_velocity

from freeshell_fab.profiles.loader import load_printer


def _config(text: str) -> configparser.RawConfigParser:
    parser = configparser.RawConfigParser(strict=False, inline_comment_prefixes=(";", "#"))
    parser.read_string(text)
    return parser


@pytest.mark.parametrize("name", sorted(STOCK_CONFIGS))
def test_config_carries_the_profile_limits(name, klipper_sources):
    printer = load_printer(name)
    stock = (klipper_sources / "config" / STOCK_CONFIGS[name].file).read_text(encoding="utf-8")
    config = _config(printer_config(printer, stock))
    assert config.getfloat("printer", "max_accel") == printer.max_accel_mm_s2
    assert config.getfloat("printer", "max_velocity") == max(printer.max_print_speed_mm_s, printer.travel_speed_mm_s)
    assert config.getfloat("printer", "minimum_cruise_ratio") == 0.0
    scv = config.getfloat("printer", "square_corner_velocity")
    # Klipper's junction deviation from that square corner velocity is the profile's
    assert scv ** 2 * (2 ** 0.5 - 1) / printer.max_accel_mm_s2 == pytest.approx(printer.junction_deviation_mm, rel=1e-3)
    assert config.getfloat("stepper_x", "position_max") == printer.bed_x_mm
    assert config.getfloat("stepper_y", "position_max") == printer.bed_y_mm
    assert config.getfloat("stepper_z", "position_max") == printer.max_z_mm
    for axis in "xy":
        if config.has_option(f"stepper_{axis}", "position_endstop"):
            assert 0 <= config.getfloat(f"stepper_{axis}", "position_endstop") <= config.getfloat(f"stepper_{axis}", "position_max")
    assert config.getfloat("extruder", "max_extrude_only_velocity") == printer.max_e_speed_mm_s
    assert config.getfloat("extruder", "nozzle_diameter") == printer.nozzle_diameter_mm
    # no simulated TMC driver, whose status check would stop a long run; nothing homes on one
    assert not [section for section in config.sections() if section.startswith("tmc")]
    assert not [section for section in config.sections()
                if "tmc" in config.get(section, "endstop_pin", fallback="")]


def test_a_stall_endstop_homes_on_the_drivers_diag_pin(klipper_sources):
    stock = (klipper_sources / "config" / "generic-prusa-buddy.cfg").read_text(encoding="utf-8")
    assert "endstop_pin: tmc2209_stepper_x:virtual_endstop" in stock
    config = _config(printer_config(load_printer("mk4"), stock))
    assert config.get("stepper_x", "endstop_pin") == "^PE2" and config.get("stepper_y", "endstop_pin") == "^PE1"


def test_square_corner_velocity_of_marlin_junction_deviation():
    # Marlin's default 0.013 mm at an Ender 3's 500 mm/s^2 (the figure of Klipper's README)
    assert square_corner_velocity(0.013, 500.0) == pytest.approx(3.96, abs=0.005)


def _run(klippy, tmp_path, body: str, name: str):
    gcode = tmp_path / f"{name}.gcode"
    gcode.write_text("G28\nG90\nM83\nG1 Z1 F600\nG1 X10 Y10 F6000\nM400\n" + body, encoding="utf-8")
    return klippy.run_printer(load_printer("generic-marlin"), gcode, tmp_path / name)


def test_one_move_takes_klipper_the_trapezoid_time(klippy, tmp_path):
    """100 mm at 100 mm/s from rest to rest at the profile's 1000 mm/s^2: 1.0 s + 100/1000 s."""
    printer = load_printer("generic-marlin")
    base = _run(klippy, tmp_path, "", "base")
    moved = _run(klippy, tmp_path, "G1 X110 F6000\nM400\n", "moved")
    assert base.completed and moved.completed, (base.refused, moved.refused)
    expected = 100.0 / 100.0 + 100.0 / printer.max_accel_mm_s2
    assert moved.print_time_s - base.print_time_s == pytest.approx(expected, abs=0.01)


def test_refusals_and_unknown_commands_are_reported(klippy, tmp_path):
    outside = _run(klippy, tmp_path, "M862.3 P \"MK4\"\nG1 X500\n", "outside")
    assert not outside.completed and outside.print_time_s is None
    assert outside.refused.startswith("Move out of range: 500.000 10.000 1.000")
    assert outside.unknown_commands == ("M862.3",)
    # 5 mm of filament over 1 mm of travel: a blob no firmware should accept
    blob = _run(klippy, tmp_path, "G1 X11 E5 F600\n", "blob")
    assert not blob.completed and blob.refused.startswith("Move exceeds maximum extrusion")
