"""Put the parts of a split layout on bed-sized plates: turn each to fit, pack the small ones together.

Each part is turned to the rotation (1 degree steps) at which its footprint (bevelled tiles plus
``slack_mm`` for the snap tabs) fits the part area with the smallest bounding box, its long side
along the bed's long axis. The boxes are then packed on as few plates as simple shelf packing
gives: tallest first, left to right in rows from the front of the bed, a new row when a box does
not fit beside the last one, a new plate when no row is left; ``spacing_mm`` apart. Each plate's
boxes are centred on the bed as a group. A round bed takes one part per plate, centred.

Example
-------
>>> from freeshell_fab.plate.split import part_area
>>> printer = resolve_profile("ender3-pla").printer                  # 220 x 220 mm bed
>>> square = lambda side: np.array([[0, 0], [side, 0], [side, side], [0, side]], float)
>>> placements = pack_parts([square(100), square(180)], printer, part_area(printer))
>>> [(p.part, p.plate, p.rotation_deg) for p in placements]          # no room beside the large one
[(0, 0, 0.0), (1, 1, 0.0)]
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from freeshell_fab.errors import PlateError
from freeshell_fab.plate.split import SLACK_MM, PartArea, overflow_mm, rotated_extents

#: Free space (mm) between two parts on one plate, beyond their tabs' slack.
PART_SPACING_MM = 4.0


@dataclass(frozen=True)
class PartPlacement:
    """Where part ``part`` (0-based) goes: on plate ``plate`` (0-based), moved by ``x -> R x + offset``
    with R the rotation by ``rotation_deg`` (mm, bed coordinates of that plate)."""

    part: int
    plate: int
    rotation_deg: float
    offset_mm: tuple[float, float]

    def rotation(self) -> np.ndarray:
        a = np.radians(self.rotation_deg)
        return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


def pack_parts(parts: list[np.ndarray], printer, area: PartArea, slack_mm: float = SLACK_MM,
               spacing_mm: float = PART_SPACING_MM) -> list[PartPlacement]:
    """Placements for the parts' footprint points (each (k, 2) mm, layout frame), one per part.

    ``printer``: bed size, margin and shape; ``area``: what one part must fit. Raises PlateError
    when a part does not fit ``area`` at any rotation.
    Example: see the module docstring."""
    usable = np.array(printer.usable_bed_mm)
    boxes = []  # (part, rotation, width along x, depth along y, lower-left of the rotated points)
    for index, points in enumerate(parts):
        rotation, lo, size = _turn(points, area, slack_mm, long_along_x=usable[0] >= usable[1])
        boxes.append((index, rotation, size, lo))
    if printer.bed_shape == "circular":
        plates = [[(box, np.zeros(2))] for box in boxes]
    else:
        plates = _shelves(boxes, usable, spacing_mm)
    placements = []
    centre = np.array([printer.bed_x_mm, printer.bed_y_mm]) / 2.0
    for plate, content in enumerate(plates):
        # corner positions are relative to the group's lower-left; centre the group on the bed
        group = np.max([corner + size for (_, _, size, _), corner in content], axis=0)
        shift = centre - group / 2.0
        for (index, rotation, _, lo), corner in content:
            # rotated points p' = R p; the box's lower-left lo (slack included) goes to corner + shift
            offset = corner + shift - lo
            placements.append(PartPlacement(part=index, plate=plate, rotation_deg=rotation,
                                            offset_mm=(float(offset[0]), float(offset[1]))))
    return sorted(placements, key=lambda p: p.part)


def _turn(points: np.ndarray, area: PartArea, slack_mm: float, long_along_x: bool) -> tuple[float, np.ndarray, np.ndarray]:
    """The rotation (degrees) giving the smallest box that fits ``area``, long side as asked; the
    rotated box's lower-left corner and size, slack included (mm)."""
    over, _ = overflow_mm(points, area, slack_mm, 1.0)
    if over > 1e-6:
        raise PlateError(f"a part is {over:.1f} mm too large for its {area.short:.0f} x {area.long:.0f} mm plate at any rotation")
    degrees = np.arange(0.0, 360.0, 1.0)
    # the turned points' x and y ranges at every angle: R p = (x c - y s, x s + y c)
    extents = rotated_extents(points[None], -np.radians(degrees))[0]
    lo, hi = extents[:, [0, 2]] - slack_mm, extents[:, [1, 3]] + slack_mm
    size = hi - lo
    oriented = ((size[:, 0] >= size[:, 1]) == long_along_x) | (np.abs(size[:, 0] - size[:, 1]) <= 1e-9)
    fits = (size.min(axis=1) <= area.short + 1e-6) & (size.max(axis=1) <= area.long + 1e-6)
    if area.diameter is not None:
        fits &= np.hypot(size[:, 0], size[:, 1]) <= area.diameter + 1e-6
    area_mm2 = size[:, 0] * size[:, 1]
    best = None
    for k in np.flatnonzero(oriented & fits):  # the first of the smallest (within 1e-9 mm^2)
        if best is None or area_mm2[k] < area_mm2[best] - 1e-9:
            best = k
    return None if best is None else (float(degrees[best]), lo[best], size[best])


def _shelves(boxes, usable: np.ndarray, spacing_mm: float) -> list[list]:
    """Shelf packing of the boxes (tallest first) into plates of ``usable`` size: a list per plate
    of (box, lower-left corner relative to the plate's group)."""
    plates: list[dict] = []  # each: rows [(y, height, x_end)], content
    for box in sorted(boxes, key=lambda b: (-b[2][1], -b[2][0])):
        size = box[2]
        placed = False
        for plate in plates:
            for row in plate["rows"]:
                if row["x"] + spacing_mm + size[0] <= usable[0] + 1e-6 and size[1] <= row["height"] + 1e-6:
                    corner = np.array([row["x"] + spacing_mm, row["y"]])
                    row["x"] = corner[0] + size[0]
                    plate["content"].append((box, corner))
                    placed = True
                    break
            if placed:
                break
            top = plate["rows"][-1]["y"] + plate["rows"][-1]["height"]
            if top + spacing_mm + size[1] <= usable[1] + 1e-6:
                corner = np.array([0.0, top + spacing_mm])
                plate["rows"].append({"y": corner[1], "height": size[1], "x": size[0]})
                plate["content"].append((box, corner))
                placed = True
                break
        if not placed:
            plates.append({"rows": [{"y": 0.0, "height": size[1], "x": size[0]}], "content": [(box, np.zeros(2))]})
    ordered = sorted(plates, key=lambda plate: min(box[0] for box, _ in plate["content"]))
    return [plate["content"] for plate in ordered]
