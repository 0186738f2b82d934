"""Calibration prints and recorded measurements (the paper's "Parameter Selection" and Table 2).

:func:`gap_rate_print`, :func:`shrink_print` and :func:`tile_speed_print` build labelled test
prints through the product's plate stage and slicer; :func:`save_calibration` writes them by
extension (.gcode, .gcode.3mf, .3mf, .stl). :mod:`.record` turns what the user measured after
heating into the user's material profile (or preset), so the next ``flatten`` uses it.

Example
-------
>>> cal = shrink_print(resolve_profile("mk4-pla"), [75, 80])
>>> [unit.label for unit in cal.units]
[['75C'], ['80C']]
>>> save_calibration(cal, "cal.gcode").stats.layers
12
"""

from freeshell_fab.calibrate.assemble import CalibrationPrint, CalibrationUnit, merge_toolpaths, save_calibration
from freeshell_fab.calibrate.record import (
    RecordResult,
    parse_measurement,
    record_gap_rate,
    record_shrink,
    record_tile_speed,
    user_profiles_dir,
)
from freeshell_fab.calibrate.units import (
    PAPER_GAP_GROUPS,
    PAPER_TILE_GROUPS,
    GapGroup,
    gap_for_rate,
    gap_rate_print,
    parse_gap_groups,
    parse_numbers,
    parse_rates,
    parse_tile_groups,
    shrink_print,
    tile_speed_print,
)

__all__ = [
    "PAPER_GAP_GROUPS",
    "PAPER_TILE_GROUPS",
    "RecordResult",
    "CalibrationPrint",
    "CalibrationUnit",
    "GapGroup",
    "gap_for_rate",
    "gap_rate_print",
    "merge_toolpaths",
    "parse_gap_groups",
    "parse_measurement",
    "parse_numbers",
    "parse_rates",
    "parse_tile_groups",
    "record_gap_rate",
    "record_shrink",
    "record_tile_speed",
    "save_calibration",
    "shrink_print",
    "tile_speed_print",
    "user_profiles_dir",
]
