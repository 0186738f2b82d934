"""Default sweeps of the calibration prints, derived from the printer's and the material's limits.

A default must print on every shipped printer: the paper's sweeps (Table 2, Fig. "Parameter
selection") are the starting point, clipped to what the profile allows.

- gap rates: the paper's 0.08-0.20 in steps of 0.02 brackets PLA's 0.14 at 75 C; the sweep is
  centred on the material's own rate at the bath temperature, +-0.06, within 0 < r < 0.5;
- bath temperatures: Table 2's 70, 75 and 80 C, plus the process's bath temperature;
- tile speeds: 40 mm/s in steps of 20 up to 160 mm/s or the printer's ``max_print_speed_mm_s``,
  whichever is lower (always printing the top speed itself);
- tile layer heights: the paper's G4-G8 (0.06-0.30 mm) up to 75 % of the nozzle diameter, the usual
  limit for a layer a nozzle can press.

Example
-------
>>> default_tile_speeds(resolve_profile("ender3-pla")).tolist()
[40.0, 60.0, 80.0, 100.0, 120.0, 140.0, 150.0]
>>> default_rates(resolve_profile("x1-pla")).round(2).tolist()
[0.08, 0.1, 0.12, 0.14, 0.16, 0.18, 0.2]
"""

from __future__ import annotations

import numpy as np

from freeshell_fab.calibrate.units import PAPER_TEMPERATURES, PAPER_TILE_GROUPS, max_layer_height_mm

RATE_STEP = 0.02
RATE_HALF_SPAN = 0.06
SPEED_START_MM_S, SPEED_STEP_MM_S, SPEED_TOP_MM_S = 40.0, 20.0, 160.0


def default_rates(profile) -> np.ndarray:
    """Gap rates r = a / b around the material's shrink rate at the bath temperature."""
    rate = profile.material.shrink_rate_at(profile.process.bath_temperature_c)
    centre = round(rate / RATE_STEP) * RATE_STEP
    steps = np.arange(-round(RATE_HALF_SPAN / RATE_STEP), round(RATE_HALF_SPAN / RATE_STEP) + 1)
    rates = np.round(centre + RATE_STEP * steps, 9)
    return rates[(rates > 0.0) & (rates < 0.5)]


def default_temperatures(profile) -> np.ndarray:
    """Bath temperatures (degrees C): Table 2's and the one the process heats at."""
    return np.unique(np.array([*PAPER_TEMPERATURES, profile.process.bath_temperature_c], dtype=float))


def default_tile_speeds(profile) -> np.ndarray:
    """Tile speeds (mm/s) from 40 mm/s up to the printer's limit (at most 160 mm/s)."""
    top = min(SPEED_TOP_MM_S, float(profile.printer.max_print_speed_mm_s))
    speeds = np.arange(SPEED_START_MM_S, top, SPEED_STEP_MM_S)
    return np.unique(np.append(speeds, top))


def default_tile_groups(profile) -> dict[str, float]:
    """The paper's tile layer groups (name -> mm) that the printer's nozzle can print."""
    limit = max_layer_height_mm(profile) + 1e-9
    return {name: height for name, height in PAPER_TILE_GROUPS.items() if height <= limit}
