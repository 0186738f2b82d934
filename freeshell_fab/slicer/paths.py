"""Toolpaths of one layer region: concentric connector loops and tile perimeters plus solid infill.

Regions are manifold3d ``CrossSection`` objects (mm, bed coordinates). Paths are numpy arrays of xy
points (mm): closed loops (the first point is not repeated) and open infill lines.

- Connectors: concentric loops (Clipper2 insets: ``w/2`` for the first loop, then the line spacing
  ``s``) of each connector strip, so the long passes run along the strip, i.e. along its pull axis.
  The bead width is adapted per strip so the loops fill it exactly (see
  :func:`freeshell_fab.slicer.flow.width_filling_strip`).
- Tiles: ``perimeters`` loops, then solid rectilinear infill: scanlines spaced ``s`` at ``angle_deg``,
  clipped to the region inside the perimeters with a vectorised even-odd crossing test, chained
  nearest-first (:func:`chain_lines_many`).
- Loops drop their collinear steps (vertices within 0.01 mm of their neighbours' chord,
  :func:`merge_collinear`): fewer, longer moves.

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
    """The paths of one connected part of a layer, in print order, its ``centre`` (xy mm) and the
    ``outline`` of the region its paths fill (closed contours, (n, 2) mm; empty when unknown): a
    travel inside the outline needs no retraction (:func:`freeshell_fab.slicer.travel.segments_inside`)."""

    centre: np.ndarray
    paths: list[Path] = field(default_factory=list)
    outline: list[np.ndarray] = field(default_factory=list)


def to_loops(region) -> list[np.ndarray]:
    """The contours of a CrossSection as float64 (n, 2) arrays (outer CCW, holes CW), mm."""
    return [np.asarray(loop, dtype=float) for loop in region.to_polygons() if len(loop) >= 3]


#: a vertex closer than this (mm) to the chord of its neighbours is dropped: a collinear step
MERGE_TOLERANCE_MM = 0.01


def merge_collinear(loops: list[np.ndarray], tolerance_mm: float = MERGE_TOLERANCE_MM) -> list[np.ndarray]:
    """Closed ``loops`` ((n, 2) mm each, first point not repeated) without the vertices that lie
    within ``tolerance_mm`` of the segment joining the vertices kept around them: fewer, longer
    moves. Every dropped vertex stays within the tolerance of the merged loop, so no loop moves by
    more than ``tolerance_mm``; each keeps at least 3 vertices.

    Each pass tests every kept vertex against the segment joining its kept neighbours (with every
    original vertex between them) and drops the droppable ones whose pseudo-random rank is lower
    than their droppable neighbours' (never two neighbours, so each test holds after the pass);
    passes repeat until nothing drops. All loops are handled at once.

    >>> merge_collinear([np.array([[0.0, 0.0], [1.0, 0.004], [2.0, 0.0], [2.0, 2.0]])])[0].tolist()
    [[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]]
    """
    if not loops:
        return []
    sizes = np.array([len(loop) for loop in loops], dtype=np.int64)
    points = np.concatenate(loops).astype(float)
    owner_of = np.repeat(np.arange(len(loops)), sizes)
    offset = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    rank = (np.arange(len(points), dtype=np.uint64) * np.uint64(2654435761)) % np.uint64(2**32)
    keep = np.ones(len(points), dtype=bool)
    while True:
        kept = np.flatnonzero(keep)
        owner = owner_of[kept]
        first = np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])
        last = np.r_[first[1:], len(kept)] - 1
        count = np.repeat(last - first + 1, last - first + 1)
        # neighbours in kept order, wrapping round each loop
        prev = np.arange(len(kept)) - 1
        prev[first] = last
        nxt = np.arange(len(kept)) + 1
        nxt[last] = first
        n = sizes[owner]
        local_prev, local_next = kept[prev] - offset[owner], kept[nxt] - offset[owner]
        inner = (local_next - local_prev) % n - 1
        which = np.repeat(np.arange(len(kept)), inner)
        step = np.arange(inner.sum()) - np.repeat(np.cumsum(inner) - inner, inner) + 1
        original = offset[owner[which]] + (local_prev[which] + step) % n[which]
        a, b, p = points[kept[prev[which]]], points[kept[nxt[which]]], points[original]
        ab = b - a
        t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300), 0.0, 1.0)
        worst = np.zeros(len(kept))
        np.maximum.at(worst, which, np.hypot(*(a + t[:, None] * ab - p).T))
        droppable = (worst <= tolerance_mm) & (count > 3)
        r = rank[kept]
        drop = droppable & (~droppable[prev] | (r < r[prev])) & (~droppable[nxt] | (r < r[nxt]))
        # a loop must keep 3 vertices: cancel the pass's drops of a loop that would keep fewer
        dropped = np.bincount(owner, weights=drop, minlength=len(loops))
        drop &= (count - dropped[owner]) >= 3
        if not drop.any():
            break
        keep[kept[drop]] = False
    return np.split(points[keep], np.cumsum(np.bincount(owner_of[keep], minlength=len(loops)))[:-1])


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


def chain_lines_many(lines: list[np.ndarray]) -> list[np.ndarray]:
    """Each region's fill lines ((m_i, 2, 2) mm, as :func:`scanline_fill_many` gives them) in a
    greedy chain: from the first line's end, the nearest end of a line not yet printed, that line
    run from that end. Where rows are split (a notch, a slot), one side is filled before the other
    instead of jumping across the gap every row. All regions step at once.

    >>> rows = np.array([[[0, 0], [1, 0]], [[2, 0], [3, 0]], [[1, 0.5], [0, 0.5]], [[3, 0.5], [2, 0.5]]])
    >>> chain_lines_many([rows])[0][:, 0].tolist()
    [[0.0, 0.0], [1.0, 0.5], [2.0, 0.5], [3.0, 0.0]]
    """
    sizes = np.array([len(chain) for chain in lines], dtype=np.int64)
    if len(lines) == 0 or sizes.max() <= 1:
        return list(lines)
    # regions by size, largest first: at step k the regions still choosing are a prefix
    by_size = np.argsort(-sizes, kind="stable")
    sizes_sorted = sizes[by_size]
    regions, most = len(lines), int(sizes.max())
    padded = np.full((regions, most, 2, 2), 1e9)  # far away: never nearest
    for row, i in enumerate(by_size):
        padded[row, : sizes[i]] = lines[i]
    free = np.arange(most)[None, :] < sizes_sorted[:, None]
    picks = np.zeros((regions, most), dtype=np.int64)
    flips = np.zeros((regions, most), dtype=bool)
    free[:, 0] = False
    position = padded[:, 0, 1].copy()
    for k in range(1, most):
        n = int(np.searchsorted(-sizes_sorted, -k, side="left"))  # regions with more than k lines
        rows = np.arange(n)
        distance = np.hypot(*(padded[:n] - position[:n, None, None, :]).transpose(3, 0, 1, 2))
        distance[~free[:n]] = np.inf
        best = np.argmin(distance.reshape(n, -1), axis=1)
        line, end = best // 2, best % 2 == 1
        picks[:n, k], flips[:n, k] = line, end
        free[rows, line] = False
        position[:n] = padded[rows, line, np.where(end, 0, 1)]
    chained = [None] * regions
    for row, i in enumerate(by_size):
        ordered = lines[i][picks[row, : sizes[i]]]
        chained[i] = np.where(flips[row, : sizes[i], None, None], ordered[:, ::-1], ordered)
    return chained


def tile_islands(parts: list, width_mm: float, spacing_mm: float, perimeters: int, angle_deg: float,
                 speed_mm_s: float, optimise: bool = True) -> list[Island]:
    """Perimeters (outer first) and solid infill of each tile island in ``parts``; widths in mm,
    speed in mm/s, infill angle in degrees. With ``optimise`` the perimeters' collinear steps are
    merged (:func:`merge_collinear`) and the infill lines chained (:func:`chain_lines_many`);
    without, every vertex stays and the lines keep their boustrophedon order."""
    from manifold3d import JoinType

    islands, inner, loops = [], [], []
    for region in parts:
        x0, y0, x1, y1 = region.bounds()
        islands.append(Island(centre=np.array([(x0 + x1) / 2.0, (y0 + y1) / 2.0]), outline=to_loops(region)))
        loops.append(concentric_loops(region, width_mm / 2.0, spacing_mm, max_loops=perimeters))
        # each perimeter owns a band s wide, so the infill owns what lies beyond perimeters * s
        inner.append(region.offset(-perimeters * spacing_mm, JoinType.Miter))
    for island, own in zip(islands, _merged(loops) if optimise else loops):
        island.paths += [Path(loop, True, "perimeter", width_mm, speed_mm_s) for loop in own]
    fill = scanline_fill_many(inner, spacing_mm, angle_deg)
    for island, lines in zip(islands, chain_lines_many(fill) if optimise else fill):
        island.paths += [Path(line, False, "infill", width_mm, speed_mm_s) for line in lines]
    return islands


def connector_islands(pieces: list, strip_mm: float, width_mm: float, height_mm: float, speed_mm_s: float,
                      optimise: bool = True) -> list[Island]:
    """Concentric loops of each connector strip of ``pieces`` (CrossSections of strip width
    ``strip_mm``), with the bead width adapted from the nominal ``width_mm`` so the loops fill the
    strip exactly (mm), their collinear steps merged when ``optimise`` (:func:`merge_collinear`);
    feed in mm/s."""
    from freeshell_fab.slicer.flow import line_spacing_mm, width_filling_strip

    width, _ = width_filling_strip(strip_mm, width_mm, height_mm, min_width_mm=0.75 * width_mm)
    spacing = line_spacing_mm(width, height_mm)
    islands, loops = [], []
    for region in pieces:
        x0, y0, x1, y1 = region.bounds()
        islands.append(Island(centre=np.array([(x0 + x1) / 2.0, (y0 + y1) / 2.0]), outline=to_loops(region)))
        loops.append(concentric_loops(region, width / 2.0, spacing))
    for island, own in zip(islands, _merged(loops) if optimise else loops):
        island.paths += [Path(loop, True, "connector", width, speed_mm_s) for loop in own]
    return islands


def _merged(loops: list[list[np.ndarray]]) -> list[list[np.ndarray]]:
    """Every island's loops with their collinear steps merged, all in one :func:`merge_collinear`."""
    flat = merge_collinear([loop for own in loops for loop in own])
    bounds = np.cumsum([0] + [len(own) for own in loops])
    return [flat[i:j] for i, j in zip(bounds[:-1], bounds[1:])]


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
