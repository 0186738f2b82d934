"""Extrusion flow: the rounded-rectangle bead model used by Slic3r, PrusaSlicer and OrcaSlicer.

A bead of width ``w`` and height ``h`` (mm) has a rectangle-with-semicircular-sides cross-section of
area ``h (w - h (1 - pi/4))`` mm^2. Neighbouring beads are spaced ``s = w - h (1 - pi/4)`` mm, so each
bead owns exactly ``s * h`` mm^2 of the layer: lines spaced ``s`` fill a region's volume exactly.

Example
-------
>>> round(bead_area_mm2(0.45, 0.06), 4), round(e_per_mm(0.45, 0.06, 1.75), 4)
(0.0262, 0.0109)
"""

from __future__ import annotations

import math

_ROUNDING = 1.0 - math.pi / 4.0


def line_spacing_mm(width_mm: float, height_mm: float) -> float:
    """Centre-to-centre spacing (mm) of touching beads of width and height (mm)."""
    return width_mm - height_mm * _ROUNDING


def bead_area_mm2(width_mm: float, height_mm: float) -> float:
    """Cross-section area (mm^2) of one bead of width and height (mm)."""
    return height_mm * line_spacing_mm(width_mm, height_mm)


def filament_area_mm2(filament_diameter_mm: float) -> float:
    """Cross-section area (mm^2) of the filament of diameter ``filament_diameter_mm``."""
    return math.pi * (filament_diameter_mm / 2.0) ** 2


def e_per_mm(width_mm: float, height_mm: float, filament_diameter_mm: float) -> float:
    """Filament length (mm) fed per mm of bead of width and height (mm).

    >>> round(e_per_mm(0.45, 0.30, 1.75), 4)
    0.0481
    """
    return bead_area_mm2(width_mm, height_mm) / filament_area_mm2(filament_diameter_mm)


def width_filling_strip(strip_mm: float, width_mm: float, height_mm: float, min_width_mm: float) -> tuple[float, int]:
    """The bead width (mm) and loop count that fill a strip of width ``strip_mm`` exactly with
    concentric loops, closest to the nominal ``width_mm`` and at least ``min_width_mm``.

    ``k`` loops fill a strip exactly when ``strip = (w - s) + 2 k s``; ``w - s = h (1 - pi/4)`` does
    not depend on ``w``, so each ``k`` gives one width.

    >>> w, k = width_filling_strip(2.2, 0.45, 0.06, 0.3)
    >>> k, round(w, 3)
    (3, 0.377)
    """
    rounding = height_mm * _ROUNDING
    nominal = max(1, round((strip_mm - rounding) / (2.0 * line_spacing_mm(width_mm, height_mm))))
    best: tuple[float, int] | None = None
    for loops in (nominal - 1, nominal, nominal + 1):
        if loops < 1:
            continue
        width = rounding + (strip_mm - rounding) / (2.0 * loops)
        if width < min_width_mm:
            continue
        if best is None or abs(width - width_mm) < abs(best[0] - width_mm):
            best = (width, loops)
    return best if best is not None else (width_mm, nominal)
