"""Slice a flat plate into per-region toolpaths: fine connector layers and coarse tile layers.

``slice_plate(plate, profile)`` slices the plate's ``tiles`` and ``connectors`` solids (manifold3d)
separately at each planned layer's mid-height (:mod:`.layers`), turns each region into paths
(:mod:`.paths`) and orders them for printing: islands in a short tour from where the nozzle is
(nearest neighbour then 2-opt, :mod:`.travel`), and every loop starting at its vertex nearest the
previous end. Coordinates are printer-bed mm, as the
plate gives them.

In the connector band, the tile region is the tile slice minus the connector slice: where a
connector is fused into its tile (the anchor at the centroid), only the connector prints, so no
volume is extruded twice.

Example
-------
>>> profile = resolve_profile("x1-pla")
>>> toolpaths = slice_plate(build_plate(load_layout("layout.json"), profile), profile)
>>> toolpaths.layers[0].kind, round(toolpaths.layers[0].height_mm, 2)
('tile', 0.24)
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from freeshell_fab.errors import SliceError
from freeshell_fab.progress import ProgressCallback, no_progress
from freeshell_fab.slicer.flow import line_spacing_mm
from freeshell_fab.slicer.layers import LayerKind, plan_layers
from freeshell_fab.slicer.paths import Island, Path, connector_islands, split_connectors, tile_islands
from freeshell_fab.slicer.travel import order_points


@dataclass
class ToolLayer:
    """One printed layer: ``kind``, top ``z_mm``, ``height_mm``, the sliced ``region``
    (CrossSection, mm) the paths fill, and its ``islands`` in print order."""

    index: int
    kind: LayerKind
    z_mm: float
    height_mm: float
    region: object
    islands: list[Island] = field(default_factory=list)

    def paths(self) -> list[Path]:
        """All paths of the layer in print order."""
        return [path for island in self.islands for path in island.paths]


@dataclass
class Toolpaths:
    """The sliced plate: ``layers`` in print order, the nominal ``line_width_mm``, the plate's solid
    volume (mm^3, tiles and connectors united), its ``connector_axes`` (K, 2, 2) mm and the
    slicing time in seconds."""

    layers: list[ToolLayer]
    line_width_mm: float
    solid_volume_mm3: float
    connector_axes: np.ndarray
    connector_band_mm: tuple[float, float]
    thickness_mm: float
    seconds: float = 0.0

    def bounds_mm(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of every path point, mm."""
        points = np.concatenate([p.points for layer in self.layers for p in layer.paths()])
        return (*points.min(axis=0), *points.max(axis=0))


def _cached(cache: dict, params: tuple, region) -> list[Island] | None:
    """The islands of an earlier layer with the same ``params`` whose region equals ``region``
    (symmetric difference under 1e-4 mm^2): vertical walls and the connector band repeat."""
    for other, islands in cache.get(params, []):
        if abs(other.area() - region.area()) < 1e-4 and (other - region).area() + (region - other).area() < 1e-4:
            return islands
    return None


def _order(islands: list[Island], position: np.ndarray,
           tour: np.ndarray | None = None) -> tuple[list[Island], np.ndarray]:
    """Islands in the order ``tour`` (indices; None: nearest-first from ``position``); each closed
    loop rotated to start at its vertex nearest the previous end, each island's run of infill
    lines entered from its nearer end. Returns the ordered islands (new Path objects; the inputs
    stay as they are) and the end position.
    """
    if not islands:
        return [], position
    if tour is None:
        centres = np.array([island.centre for island in islands])
        tour, left = [], np.ones(len(islands), dtype=bool)
        at = position
        for _ in range(len(islands)):
            pick = int(np.argmin(np.where(left, np.hypot(*(centres - at).T), np.inf)))
            left[pick] = False
            tour.append(pick)
            at = centres[pick]
    ordered: list[Island] = []
    for pick in tour:
        island = Island(islands[pick].centre, outline=islands[pick].outline)
        loops = [p for p in islands[pick].paths if p.closed]
        lines = [p for p in islands[pick].paths if not p.closed]
        for path in loops:
            start = int(np.argmin(np.hypot(*(path.points - position).T)))
            points = np.concatenate([path.points[start:], path.points[:start]])
            island.paths.append(Path(points, True, path.kind, path.width_mm, path.speed_mm_s))
            position = points[0]
        if lines:
            # boustrophedon lines: run them forwards or all backwards, whichever starts nearer
            if np.hypot(*(lines[-1].points[-1] - position)) < np.hypot(*(lines[0].points[0] - position)):
                lines = [Path(p.points[::-1], False, p.kind, p.width_mm, p.speed_mm_s) for p in reversed(lines)]
            island.paths += lines
            position = lines[-1].points[-1]
        ordered.append(island)
    return ordered, position


def slice_plate(plate, profile, progress: ProgressCallback | None = None, optimise: bool = True) -> Toolpaths:
    """Slice ``plate`` (a :class:`freeshell_fab.plate.Plate`: ``tiles`` and ``connectors`` manifolds,
    ``connector_axes`` (K, 2, 2), ``connector_band_mm``, ``thickness_mm``; mm, bed coordinates) with
    the process settings of ``profile`` into ordered toolpaths.

    Tile layers get ``process.tile_perimeters`` perimeters and solid infill alternating +45/-45
    degrees at ``tile_speed_mm_s`` (the first layer at ``first_layer_speed_mm_s``); connector layers
    get concentric loops at ``connector_speed_mm_s``. With ``optimise`` (the default) loops have
    their collinear steps merged (:data:`.paths.MERGE_TOLERANCE_MM`), infill lines are chained
    nearest-first and islands print in a 2-opt tour; without, every vertex stays, infill is
    boustrophedon and islands go nearest-first (the baseline of ``bench/travel.py``). Raises
    SliceError if the plate is empty.

    >>> profile = resolve_profile("x1-pla")
    >>> toolpaths = slice_plate(build_plate(load_layout("layout.json"), profile), profile)
    >>> sorted({layer.kind for layer in toolpaths.layers})
    ['connector', 'tile']
    """
    report = progress or no_progress
    started = time.perf_counter()
    process = profile.process
    if plate.tiles.is_empty():
        raise SliceError("the plate has no tiles to slice")
    band = (float(plate.connector_band_mm[0]), float(plate.connector_band_mm[1]))
    plan = plan_layers(
        float(plate.thickness_mm), band, process.tile_layer_height_mm,
        process.connector_layer_height_mm, process.first_layer_height_mm,
    )
    width = process.line_width_mm
    axes = np.asarray(plate.connector_axes, dtype=float).reshape(-1, 2, 2)
    has_connectors = not plate.connectors.is_empty()
    cache: dict[tuple, list] = {}
    tours: dict[int, np.ndarray] = {}  # island tours by id of the cached island list
    layers: list[ToolLayer] = []
    position = np.array([0.0, 0.0])
    tile_count = 0
    for index, planned in enumerate(plan):
        z = planned.mid_mm
        in_band = band[0] < z < band[1]
        if planned.kind == "connector":
            region = plate.connectors.slice(z) if has_connectors else None
            angle = 0.0
        else:
            region = plate.tiles.slice(z)
            if in_band and has_connectors:
                region = region - plate.connectors.slice(z)
            angle = 45.0 if tile_count % 2 == 0 else -45.0
            tile_count += 1
        if region is None or region.is_empty():
            continue
        first = index == 0
        params = (planned.kind, first, angle, round(planned.height_mm, 6))
        found = _cached(cache, params, region)
        if found is None:
            spacing = line_spacing_mm(width, planned.height_mm)
            if planned.kind == "connector":
                # a little wider than the strip, so each rectangle holds its whole strip
                pieces = split_connectors(region, axes, process.connector_width_mm / 2 + 0.05)
                found = connector_islands(pieces, process.connector_width_mm, width, planned.height_mm,
                                          process.connector_speed_mm_s, optimise)
            else:
                speed = process.first_layer_speed_mm_s if first else process.tile_speed_mm_s
                parts = [part for part in region.decompose() if part.area() > 1e-6]
                found = tile_islands(parts, width, spacing, process.tile_perimeters, angle, speed, optimise)
            cache.setdefault(params, []).append((region, found))
        tour = None
        if optimise and found:
            # a repeated layer (the same islands) keeps its tour, run from its nearer end
            tour = tours.get(id(found))
            centres = np.array([island.centre for island in found])
            if tour is None:
                tour = tours[id(found)] = order_points(centres, position)
            elif np.hypot(*(centres[tour[-1]] - position)) < np.hypot(*(centres[tour[0]] - position)):
                tour = tour[::-1]
        islands, position = _order(found, position, tour)
        layers.append(ToolLayer(len(layers), planned.kind, planned.z_mm, planned.height_mm, region, islands))
        report((index + 1) / len(plan), f"layer {index + 1}/{len(plan)} at z {planned.z_mm:.2f} mm")
    solid = (plate.tiles + plate.connectors).volume() if has_connectors else plate.tiles.volume()
    return Toolpaths(
        layers=layers,
        line_width_mm=width,
        solid_volume_mm3=float(solid),
        connector_axes=axes,
        connector_band_mm=band,
        thickness_mm=float(plate.thickness_mm),
        seconds=time.perf_counter() - started,
    )
