"""Toolpaths of one layer region: concentric connector loops and tile perimeters plus solid infill.

Regions are manifold3d ``CrossSection`` objects (mm, bed coordinates). Paths are numpy arrays of xy
points (mm): closed loops (the first point is not repeated) and open infill lines.

- Connectors: concentric loops (Clipper2 insets: ``w/2`` for the first loop, then the line spacing
  ``s``) of each connector strip, so the long passes run along the strip, i.e. along its pull axis.
  The bead width is adapted per strip so the loops fill it exactly (see
  :func:`freeshell_fab.slicer.flow.width_filling_strip`).
- Tiles: ``perimeters`` loops, then solid rectilinear infill: scanlines spaced ``s`` at ``angle_deg``,
  clipped to the region inside the perimeters with a vectorised even-odd crossing test.

Example
-------
>>> import manifold3d as m3d
>>> square = m3d.CrossSection.square((10.0, 10.0))
>>> loops = concentric_loops(square, 0.225, 0.437)
>>> len(loops), len(scanline_fill(square.offset(-0.9, m3d.JoinType.Miter), 0.437, 45.0)) > 10
(11, True)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

PathKind = Literal["connector", "perimeter", "infill"]


@dataclass
class Path:
    """One extrusion: xy ``points`` (n, 2) mm, ``closed`` loop or open line, bead ``width_mm``,
    feed ``speed_mm_s`` and its ``kind`` (viewer type)."""

    points: np.ndarray
    closed: bool
    kind: PathKind
    width_mm: float
    speed_mm_s: float


@dataclass
class Island:
    """The paths of one connected part of a layer, in print order, and its ``centre`` (xy mm)."""

    centre: np.ndarray
    paths: list[Path] = field(default_factory=list)


def to_loops(region) -> list[np.ndarray]:
    """The contours of a CrossSection as float64 (n, 2) arrays (outer CCW, holes CW), mm."""
    return [np.asarray(loop, dtype=float) for loop in region.to_polygons() if len(loop) >= 3]


def concentric_loops(region, first_inset_mm: float, spacing_mm: float, max_loops: int | None = None) -> list[np.ndarray]:
    """Centre lines (mm) of concentric loops filling ``region``: inset by ``first_inset_mm``, then by
    ``spacing_mm`` each loop, until nothing is left (or ``max_loops`` insets). Outer loops first.

    >>> import manifold3d as m3d
    >>> [len(l) for l in concentric_loops(m3d.CrossSection.square((4.0, 1.0)), 0.25, 0.5)]
    [4]
    """
    from manifold3d import JoinType

    loops: list[np.ndarray] = []
    current = region.offset(-first_inset_mm, JoinType.Miter)
    count = 0
    while not current.is_empty() and (max_loops is None or count < max_loops):
        loops += to_loops(current)
        count += 1
        current = current.offset(-spacing_mm, JoinType.Miter)
    return loops


def scanline_fill(region, spacing_mm: float, angle_deg: float) -> list[np.ndarray]:
    """Rectilinear fill lines (each a (2, 2) array, mm) of ``region`` spaced ``spacing_mm`` at
    ``angle_deg`` degrees from +x, in boustrophedon order (every other row reversed)."""
    lines = scanline_fill_many([region], spacing_mm, angle_deg)[0]
    return list(lines)


def scanline_fill_many(regions: list, spacing_mm: float, angle_deg: float) -> list[np.ndarray]:
    """Rectilinear fill lines of each region at once: for region i an (m_i, 2, 2) array of line
    end points (mm), spaced ``spacing_mm`` at ``angle_deg`` degrees from +x, in boustrophedon order.

    Row k of a region lies at ``y_k = y_min + (k + 1/2) s`` in the rotated frame (y_min of that
    region); its sorted crossings with the region's contour edges pair up even-odd. Every row, edge
    and region is handled in one vectorised pass.
    """
    empty = np.zeros((0, 2, 2))
    loops = [to_loops(region) for region in regions]
    edges = [(np.concatenate(loop), np.concatenate([np.roll(x, -1, axis=0) for x in loop])) for loop in loops if loop]
    if not edges:
        return [empty for _ in regions]
    owner_of = np.concatenate([np.full(sum(len(x) for x in loop), i) for i, loop in enumerate(loops) if loop])
    theta = math.radians(angle_deg)
    c, s = math.cos(theta), math.sin(theta)
    to_frame = np.array([[c, -s], [s, c]])  # rotates by -theta (row vectors times this matrix)
    starts = np.concatenate([e[0] for e in edges]) @ to_frame
    ends = np.concatenate([e[1] for e in edges]) @ to_frame
    lo = np.minimum(starts[:, 1], ends[:, 1])
    hi = np.maximum(starts[:, 1], ends[:, 1])
    y_min = np.full(len(regions), np.inf)
    np.minimum.at(y_min, owner_of, lo)
    base = y_min[owner_of]
    # rows k with lo <= y_k < hi (half-open, so a vertex on a row is crossed once)
    k_lo = np.ceil((lo - base) / spacing_mm - 0.5).astype(np.int64)
    k_hi = np.ceil((hi - base) / spacing_mm - 0.5).astype(np.int64)
    counts = np.maximum(k_hi - k_lo, 0)
    if counts.sum() == 0:
        return [empty for _ in regions]
    edge = np.repeat(np.arange(len(starts)), counts)
    row = k_lo[edge] + np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    owner = owner_of[edge]
    y = base[edge] + (row + 0.5) * spacing_mm
    p, q = starts[edge], ends[edge]
    x = p[:, 0] + (y - p[:, 1]) * (q[:, 0] - p[:, 0]) / (q[:, 1] - p[:, 1])
    order = np.lexsort((x, row, owner))
    owner, row, x, y = owner[order], row[order], x[order], y[order]
    # even-odd pairs per (region, row); an odd count (numerical corner case) drops its last crossing
    group = np.flatnonzero(np.r_[True, (owner[1:] != owner[:-1]) | (row[1:] != row[:-1])])
    sizes = np.diff(np.r_[group, len(row)])
    keep = np.ones(len(row), dtype=bool)
    keep[(group + sizes - 1)[sizes % 2 == 1]] = False
    owner, row, x, y = owner[keep], row[keep], x[keep], y[keep]
    o, r, x0, x1, yy = owner[0::2], row[0::2], x[0::2], x[1::2], y[0::2]
    long_enough = x1 - x0 > 1e-6
    o, r, x0, x1, yy = o[long_enough], r[long_enough], x0[long_enough], x1[long_enough], yy[long_enough]
    flip = r % 2 == 1
    a = np.stack([np.where(flip, x1, x0), yy], axis=1) @ to_frame.T
    b = np.stack([np.where(flip, x0, x1), yy], axis=1) @ to_frame.T
    # within a reversed row the segments also run right to left
    order = np.lexsort((np.where(flip, -x0, x0), r, o))
    lines = np.stack([a[order], b[order]], axis=1)
    split = np.searchsorted(o[order], np.arange(1, len(regions)))
    return np.split(lines, split)


def tile_islands(parts: list, width_mm: float, spacing_mm: float, perimeters: int, angle_deg: float,
                 speed_mm_s: float) -> list[Island]:
    """Perimeters (outer first) and solid infill of each tile island in ``parts``; widths in mm,
    speed in mm/s, infill angle in degrees."""
    from manifold3d import JoinType

    islands, inner = [], []
    for region in parts:
        x0, y0, x1, y1 = region.bounds()
        island = Island(centre=np.array([(x0 + x1) / 2.0, (y0 + y1) / 2.0]))
        for loop in concentric_loops(region, width_mm / 2.0, spacing_mm, max_loops=perimeters):
            island.paths.append(Path(loop, True, "perimeter", width_mm, speed_mm_s))
        islands.append(island)
        # each perimeter owns a band s wide, so the infill owns what lies beyond perimeters * s
        inner.append(region.offset(-perimeters * spacing_mm, JoinType.Miter))
    for island, lines in zip(islands, scanline_fill_many(inner, spacing_mm, angle_deg)):
        island.paths += [Path(line, False, "infill", width_mm, speed_mm_s) for line in lines]
    return islands


def connector_island(region, strip_mm: float, width_mm: float, height_mm: float, speed_mm_s: float) -> Island:
    """Concentric loops of one connector strip ``region`` of width ``strip_mm``, with the bead width
    adapted from the nominal ``width_mm`` so the loops fill the strip exactly (mm); feed in mm/s."""
    from freeshell_fab.slicer.flow import line_spacing_mm, width_filling_strip

    width, _ = width_filling_strip(strip_mm, width_mm, height_mm, min_width_mm=0.75 * width_mm)
    x0, y0, x1, y1 = region.bounds()
    island = Island(centre=np.array([(x0 + x1) / 2.0, (y0 + y1) / 2.0]))
    spacing = line_spacing_mm(width, height_mm)
    for loop in concentric_loops(region, width / 2.0, spacing):
        island.paths.append(Path(loop, True, "connector", width, speed_mm_s))
    return island


def split_connectors(region, axes: np.ndarray, half_width_mm: float) -> list:
    """Split a connector layer ``region`` into one piece per connector axis (K, 2, 2) mm: the part
    inside the rectangle along the axis ``half_width_mm`` to each side; where strips meet at a tile
    centroid the earlier connector keeps the overlap. Parts outside every rectangle come last, as
    their own pieces.
    """
    from manifold3d import CrossSection, OpType

    axes = np.asarray(axes, dtype=float).reshape(-1, 2, 2)
    d = axes[:, 1] - axes[:, 0]
    length = np.hypot(d[:, 0], d[:, 1])
    axes, d, length = axes[length > 1e-9], d[length > 1e-9], length[length > 1e-9]
    if len(axes) == 0:
        return [p for p in region.decompose() if p.area() > 1e-6]
    n = np.stack([-d[:, 1], d[:, 0]], axis=1) / length[:, None] * half_width_mm
    corners = np.stack([axes[:, 0] - n, axes[:, 1] - n, axes[:, 1] + n, axes[:, 0] + n], axis=1)
    boxes = [CrossSection([c]) for c in corners]
    lo, hi = corners.min(axis=1), corners.max(axis=1)
    # earlier boxes that overlap box k (bounding boxes touch): only those can claim part of its strip
    overlap = np.all((lo[:, None] <= hi[None]) & (lo[None] <= hi[:, None]), axis=2)
    pieces = []
    for k, box in enumerate(boxes):
        piece = region ^ box
        earlier = np.flatnonzero(overlap[k, :k])
        if len(earlier):
            piece = piece - CrossSection.batch_boolean([boxes[j] for j in earlier], OpType.Add)
        pieces += [p for p in piece.decompose() if p.area() > 1e-6]
    rest = region - CrossSection.batch_boolean(boxes, OpType.Add)
    pieces += [p for p in rest.decompose() if p.area() > 1e-6]
    return pieces
