"""Our own per-region slicer and G-code writer (Marlin and Bambu).

The plate's tiles and connectors are sliced separately: tiles at the coarse layer height with
perimeters and solid infill, connectors at 0.06 mm as concentric loops along their pull axis at
100 mm/s, merged by print height. Stages: :func:`slice_plate` -> :class:`Toolpaths`,
:func:`write_gcode` -> :class:`GcodeProgram`, :func:`save_gcode` (``.gcode`` / ``.gcode.3mf``; :func:`save_gcode_plates` for several plates);
:func:`read_gcode` parses our G-code back (preview, tests); :func:`estimate_seconds` plans written
G-code as a firmware with the printer's :class:`MotionLimits` does (the print-time estimate).

Example
-------
>>> profile = resolve_profile("x1-pla")
>>> plate = build_plate(load_layout("layout.json"), profile)
>>> toolpaths = slice_plate(plate, profile)
>>> program = write_gcode(toolpaths, profile)
>>> save_gcode(program, "plate.gcode.3mf", profile)
>>> Path("plate.gcode.3mf").stat().st_size > 0
True
"""

from freeshell_fab.slicer.bambu import check_gcode_output, plate_gcode_names, save_gcode, save_gcode_plates
from freeshell_fab.slicer.gcode import GcodeProgram, GcodeStats, write_gcode
from freeshell_fab.slicer.parse import Moves, parse_gcode, read_gcode
from freeshell_fab.slicer.planner import MotionLimits, estimate_seconds
from freeshell_fab.slicer.slicing import ToolLayer, Toolpaths, slice_plate

__all__ = [
    "GcodeProgram",
    "GcodeStats",
    "MotionLimits",
    "Moves",
    "ToolLayer",
    "Toolpaths",
    "parse_gcode",
    "read_gcode",
    "check_gcode_output",
    "estimate_seconds",
    "plate_gcode_names",
    "save_gcode",
    "save_gcode_plates",
    "slice_plate",
    "write_gcode",
]
