"""Putting calibration pieces on one bed: grid placement, per-piece layers, one merged print.

A calibration print holds pieces printed with different settings (connector layer heights, tile
layer heights and speeds). Each piece is sliced on its own layer stack, by the product's slicer
(:func:`freeshell_fab.slicer.slice_plate`) or, for pieces that are not plates (test sheets, loose
tiles), by :func:`piece_toolpaths` with the slicer's own path generators. :func:`merge_toolpaths`
then merges all stacks by print height, the way PrusaSlicer prints objects with different layer
heights on one plate, and the product's G-code writer prints the result.

Example
-------
>>> from freeshell_fab.calibrate.units import shrink_print
>>> profile = resolve_profile("mk4-pla")
>>> grid_origins([(20, 30)] * 4, rows=[0, 0, 1, 1], printer=profile.printer).round(1).tolist()
[[103.0, 107.0], [127.0, 107.0], [103.0, 73.0], [127.0, 73.0]]
>>> save_calibration(shrink_print(profile, [75, 80]), "cal.gcode").stats.layers
12
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from freeshell_fab.errors import PlateError, SliceError

#: Space between neighbouring pieces on the bed, mm.
SPACING_MM = 4.0


@dataclass(frozen=True)
class PlacedPlate:
    """The solids a plate slices from, moved to their place on the bed (mm): what
    :func:`~freeshell_fab.slicer.slice_plate` reads from a Plate."""

    tiles: Any
    connectors: Any
    connector_axes: np.ndarray
    connector_band_mm: tuple[float, float]
    thickness_mm: float


@dataclass
class CalibrationUnit:
    """One labelled piece: its ``label`` lines, ``group``, tested ``value`` (a gap rate, a bath
    temperature in degrees C or a tile speed in mm/s), the ``settings`` it was printed with and its
    footprint ``bbox_mm`` (xmin, ymin, xmax, ymax) on the bed."""

    label: list[str]
    group: str
    value: float
    settings: dict[str, float]
    bbox_mm: tuple[float, float, float, float]


@dataclass
class CalibrationPrint:
    """A calibration print: ``test`` name, the solids ``tiles`` (rigid parts: tiles, tabs, labels)
    and ``connectors`` (shrinking parts) in bed coordinates (mm), the merged ``toolpaths``, the
    ``units``, the ``profile`` whose printer and material print it, and the user's
    ``instructions`` (what to heat, how long, what to measure)."""

    test: str
    tiles: Any
    connectors: Any
    toolpaths: Any
    units: list[CalibrationUnit]
    profile: Any
    instructions: list[str] = field(default_factory=list)


def usable_box(printer) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) xy corners (mm) of the bed area a grid may use: the bed less its margin; on a round
    bed the square inscribed in the usable circle.

    >>> usable_box(resolve_profile("mk4-pla").printer)[1].tolist()
    [247.0, 207.0]
    """
    usable = np.array(printer.usable_bed_mm)
    if printer.bed_shape == "circular":
        half = usable[0] / 2.0 / np.sqrt(2.0)
        return np.array([-half, -half]), np.array([half, half])
    lo = np.full(2, printer.bed_margin_mm)
    return lo, lo + usable


def grid_origins(sizes, rows, printer, what: str = "calibration units", spacing_mm: float = SPACING_MM) -> np.ndarray:
    """Lower-left corners (n, 2) mm on the bed of pieces of ``sizes`` (n, 2) (width, height, mm),
    laid left to right in rows; a new row starts at every change of ``rows[i]`` (a group) and
    wherever a row would leave the bed. The grid is centred on the usable bed area.

    Raises PlateError (one line, with the sizes) when the grid does not fit.

    >>> grid_origins([(10, 10), (10, 10)], [0, 1], resolve_profile("mk4-pla").printer).shape
    (2, 2)
    """
    sizes = np.asarray(sizes, dtype=float).reshape(-1, 2)
    lo, hi = usable_box(printer)
    room = hi - lo
    too_wide = sizes[:, 0] > room[0] + 1e-9
    if np.any(too_wide):
        i = int(np.argmax(too_wide))
        raise PlateError(
            f"{what}: one piece is {sizes[i, 0]:.1f} mm wide, wider than printer '{printer.name}' "
            f"printable width {room[0]:.1f} mm"
        )
    origins = np.zeros_like(sizes)
    x = y = row_height = width = 0.0
    previous = None
    for i, (w, h) in enumerate(sizes):
        new_row = previous is not None and (rows[i] != previous or x + w > room[0] + 1e-9)
        if new_row:
            y += row_height + spacing_mm
            x = row_height = 0.0
        origins[i] = (x, y)
        x += w + spacing_mm
        width = max(width, x - spacing_mm)
        row_height = max(row_height, h)
        previous = rows[i]
    height = y + row_height
    if height > room[1] + 1e-9:
        raise PlateError(
            f"{what}: {len(sizes)} pieces need a {width:.0f} x {height:.0f} mm grid; printer "
            f"'{printer.name}' has {room[0]:.0f} x {room[1]:.0f} mm (bed less {printer.bed_margin_mm:g} mm "
            f"margins): test fewer rates, groups or settings"
        )
    # flip rows so the first group is at the back (top of a top view), then centre the grid
    origins[:, 1] = height - origins[:, 1] - sizes[:, 1]
    return origins + lo + (room - np.array([width, height])) / 2.0


def layer_tops(thickness_mm: float, layer_mm: float, first_mm: float | None = None) -> np.ndarray:
    """Layer tops (mm) filling [0, thickness_mm]: a first layer ``first_mm`` (default
    ``layer_mm``), then near-equal layers of about ``layer_mm``.

    >>> layer_tops(0.48, 0.06).round(2).tolist()[:3]
    [0.06, 0.12, 0.18]
    """
    first = layer_mm if first_mm is None else first_mm
    rest = thickness_mm - first
    count = max(int(round(rest / layer_mm)), 0)
    tops = first + rest * np.arange(1, count + 1) / max(count, 1)
    return np.concatenate([[first], tops]) if count else np.array([first])


def piece_toolpaths(solid, tops, profile, kind: str, speed_mm_s: float, first_speed_mm_s: float | None = None):
    """Toolpaths of one piece that is not a plate: ``solid`` (manifold3d, bed mm) sliced at the
    mid-height of every layer ``tops`` (mm).

    ``kind`` ``"connector"`` fills each layer with straight lines along +x only, spaced for the
    layer height (a shrink test sheet: every bead runs along the axis whose shrink is measured);
    ``"tile"`` gives the product's tile paths (perimeters and solid infill at +/-45 degrees).
    Speeds in mm/s; the first layer at ``first_speed_mm_s`` when given. Returns a
    :class:`~freeshell_fab.slicer.Toolpaths`.

    >>> import manifold3d
    >>> sheet = manifold3d.Manifold.cube((20, 20, 0.48)).translate((100, 100, 0))
    >>> len(piece_toolpaths(sheet, layer_tops(0.48, 0.06), resolve_profile("mk4-pla"), "connector", 100.0).layers)
    8
    """
    from manifold3d import CrossSection, JoinType

    from freeshell_fab.slicer import ToolLayer, Toolpaths
    from freeshell_fab.slicer.flow import line_spacing_mm
    from freeshell_fab.slicer.paths import Island, Path, scanline_fill, tile_islands

    process = profile.process
    width = process.line_width_mm
    tops = np.asarray(tops, dtype=float)
    layers = []
    bottom = 0.0
    for index, top in enumerate(tops):
        height = float(top - bottom)
        region = solid.slice(float((top + bottom) / 2.0))
        bottom = float(top)
        if region.is_empty():
            continue
        speed = first_speed_mm_s if (index == 0 and first_speed_mm_s) else speed_mm_s
        spacing = line_spacing_mm(width, height)
        parts = [part for part in region.decompose() if part.area() > 1e-6]
        if kind == "connector":
            islands = []
            for part in parts:
                x0, y0, x1, y1 = part.bounds()
                island = Island(np.array([(x0 + x1) / 2.0, (y0 + y1) / 2.0]))
                # rows start half a bead in from the sides and beads end on the ends: the printed
                # sheet is the solid's outline, and its edge beads touch whatever abuts it
                inner = part.offset(-(width - spacing) / 2.0, JoinType.Miter) ^ CrossSection.square(
                    (x1 - x0 - width, y1 - y0 + 2.0)).translate((x0 + width / 2.0, y0 - 1.0))
                lines = scanline_fill(inner, spacing, 0.0)
                island.paths = [Path(line, False, "connector", width, speed) for line in lines]
                islands.append(island)
        else:
            angle = 45.0 if index % 2 == 0 else -45.0
            islands = tile_islands(parts, width, spacing, process.tile_perimeters, angle, speed)
        layers.append(ToolLayer(len(layers), kind, float(top), height, region, islands))
    return Toolpaths(
        layers=layers,
        line_width_mm=width,
        solid_volume_mm3=float(solid.volume()),
        connector_axes=np.zeros((0, 2, 2)),
        connector_band_mm=(0.0, float(tops[-1])),
        thickness_mm=float(tops[-1]),
    )


def merge_toolpaths(parts):
    """One print from several layer stacks (:class:`~freeshell_fab.slicer.Toolpaths` of pieces on
    different parts of the bed): layers sorted by top height (at equal height connector layers
    first), layers of equal kind, height and thickness merged into one. Layers of different
    thickness at one height stay separate, each extruding for its own thickness.

    >>> import manifold3d
    >>> from freeshell_fab.calibrate.units import with_process
    >>> profile = resolve_profile("mk4-pla")
    >>> sheet = manifold3d.Manifold.cube((20, 20, 0.48)).translate((100, 100, 0))
    >>> g1 = piece_toolpaths(sheet, layer_tops(0.48, 0.06), profile, "connector", 100.0)
    >>> g3 = piece_toolpaths(sheet.translate((30, 0, 0)), layer_tops(0.48, 0.08),
    ...                      with_process(profile, "G3", connector_layer_height_mm=0.08), "connector", 100.0)
    >>> merged = merge_toolpaths([g1, g3])
    >>> sorted({round(l.height_mm, 2) for l in merged.layers if l.kind == "connector"})
    [0.06, 0.08]
    """
    import manifold3d

    from freeshell_fab.slicer import ToolLayer, Toolpaths

    parts = [p for p in parts if p.layers]
    if not parts:
        raise SliceError("the calibration print has no layers to print")
    groups: dict[tuple, list] = {}
    for part in parts:
        for layer in part.layers:
            key = (round(layer.z_mm, 6), layer.kind != "connector", round(layer.height_mm, 6))
            groups.setdefault(key, []).append(layer)
    layers = []
    for key in sorted(groups):
        same = groups[key]
        region = manifold3d.CrossSection.batch_boolean([layer.region for layer in same], manifold3d.OpType.Add)
        islands = [island for layer in same for island in layer.islands]
        layers.append(ToolLayer(len(layers), same[0].kind, same[0].z_mm, same[0].height_mm, region, islands))
    return Toolpaths(
        layers=layers,
        line_width_mm=parts[0].line_width_mm,
        solid_volume_mm3=float(sum(p.solid_volume_mm3 for p in parts)),
        connector_axes=np.concatenate([np.asarray(p.connector_axes).reshape(-1, 2, 2) for p in parts]),
        connector_band_mm=(min(p.connector_band_mm[0] for p in parts), max(p.connector_band_mm[1] for p in parts)),
        thickness_mm=max(p.thickness_mm for p in parts),
        seconds=float(sum(p.seconds for p in parts)),
    )


def gcode_program(calibration: CalibrationPrint):
    """The G-code program of a calibration print (the product's writer), with a comment block
    listing every unit, its label, settings and place on the bed, before the start G-code.

    >>> from freeshell_fab.calibrate.units import shrink_print
    >>> gcode_program(shrink_print(resolve_profile("mk4-pla"))).text.count("; unit ")
    3
    """
    from freeshell_fab.slicer import write_gcode
    from freeshell_fab.slicer.gcode import GcodeProgram

    program = write_gcode(calibration.toolpaths, calibration.profile)
    notes = [f"; calibration test = {calibration.test}, {len(calibration.units)} units"]
    for unit in calibration.units:
        settings = ", ".join(f"{k} {v:g}" for k, v in unit.settings.items())
        box = " ".join(f"{v:.1f}" for v in unit.bbox_mm)
        notes.append(f"; unit {' '.join(unit.label)}: group {unit.group}, value {unit.value:g}, {settings}, bbox {box}")
    text = program.text.replace(";START_GCODE\n", "\n".join(notes) + "\n;START_GCODE\n", 1)
    return GcodeProgram(text, program.stats.model_copy(update={"lines": program.stats.lines + len(notes)}),
                        program.footprint, program.connector_footprint)


def save_calibration(calibration: CalibrationPrint, path: str | os.PathLike):
    """Write a calibration print by extension: ``.gcode`` / ``.gcode.3mf`` (G-code, Bambu archive;
    returns the :class:`~freeshell_fab.slicer.GcodeProgram`), ``.3mf`` (the solids as objects
    ``tiles`` and ``connectors``) or ``.stl``; atomically. Raises SliceError for another extension.

    >>> from freeshell_fab.calibrate.units import shrink_print
    >>> save_calibration(shrink_print(resolve_profile("mk4-pla"), [75]), "cal.3mf")   # solids: nothing returned
    >>> Path("cal.3mf").stat().st_size > 0
    True
    """
    from freeshell_fab.plate import save_plate
    from freeshell_fab.slicer import save_gcode

    name = Path(path).name.lower()
    if name.endswith(".gcode") or name.endswith(".gcode.3mf"):
        program = gcode_program(calibration)
        save_gcode(program, path, calibration.profile)
        return program
    if name.endswith(".3mf") or name.endswith(".stl"):
        save_plate(calibration, path)  # reads only .tiles and .connectors
        return None
    raise SliceError(f"{path}: unknown output type; use .gcode, .gcode.3mf, .3mf or .stl")
