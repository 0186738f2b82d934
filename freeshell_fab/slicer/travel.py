"""Travel between extrusions: the order islands print in, and which travels may skip the retraction.

- :func:`order_points`: a short open tour over points (island centres, mm) from a start position:
  nearest neighbour, then 2-opt moves over each point's nearest neighbours until none shortens it.
- :func:`segments_inside`: whether each straight travel lies inside a given region's outline
  (vectorised segment/edge crossing and even-odd point tests). A travel inside the island it
  leaves and enters runs over that island's own printed material, so it needs no retraction and
  no z-hop (combing): what oozes lands where the island's own beads are or will be.

Example
-------
>>> import numpy as np
>>> order_points(np.array([[0.0, 0.0], [3.0, 0.0], [1.0, 0.0], [2.0, 0.0]]), np.array([0.0, 0.0])).tolist()
[0, 2, 3, 1]
>>> square = [np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]])]
>>> segments_inside(np.array([[1.0, 1.0], [1.0, 1.0]]), np.array([[3.0, 3.0], [5.0, 1.0]]),
...                 np.array([0, 0]), [square]).tolist()
[True, False]
"""

from __future__ import annotations

import math

import numpy as np

#: nearest neighbours each point tries as 2-opt partners
TWO_OPT_NEIGHBOURS = 8


def order_points(points: np.ndarray, start: np.ndarray) -> np.ndarray:
    """A visiting order (indices) of ``points`` (n, 2) mm for an open tour from ``start`` (2,) mm:
    nearest neighbour first, then 2-opt (reverse a stretch of the tour when that shortens it),
    trying each tour edge against the edges leaving its ``TWO_OPT_NEIGHBOURS`` nearest points.
    The result is never longer than the nearest-neighbour tour.
    """
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=float).reshape(-1, 2)
    n = len(points)
    if n <= 2:
        return np.argsort(np.hypot(*(points - start).T), kind="stable")
    left = np.ones(n, dtype=bool)
    order = np.empty(n, dtype=np.int64)
    position = np.asarray(start, dtype=float)
    for k in range(n):
        distance = np.where(left, np.hypot(*(points - position).T), np.inf)
        order[k] = pick = int(np.argmin(distance))
        left[pick] = False
        position = points[pick]
    # 2-opt on the tour with the start as node 0: edges (t[i], t[i+1]); reversing t[i+1..j] swaps
    # the edges (i, i+1), (j, j+1) for (i, j), (i+1, j+1); the open end has no edge (j = last)
    tour = np.concatenate([[n], order])
    xy = np.concatenate([points, np.asarray(start, dtype=float)[None]])
    k = min(TWO_OPT_NEIGHBOURS + 1, n + 1)
    _, near = cKDTree(xy).query(xy, k=k)
    near = near.reshape(n + 1, -1)[:, 1:].tolist()
    xs, ys = xy[:, 0].tolist(), xy[:, 1].tolist()
    rank = np.empty(n + 1, dtype=np.int64)

    def d(a: int, b: int) -> float:
        return math.hypot(xs[a] - xs[b], ys[a] - ys[b])

    improved = True
    while improved:
        improved = False
        rank[tour] = np.arange(n + 1)
        for i in range(n):
            a, b = int(tour[i]), int(tour[i + 1])
            ab = d(a, b)
            for c in near[a]:
                j = int(rank[c])
                if j <= i + 1:
                    continue
                # new edge a-c; the old one leaving c (j, j+1) becomes b-(j+1)
                after = d(b, int(tour[j + 1])) if j < n else 0.0
                before = d(c, int(tour[j + 1])) if j < n else 0.0
                if d(a, c) + after < ab + before - 1e-9:
                    tour[i + 1: j + 1] = tour[i + 1: j + 1][::-1].copy()
                    rank[tour] = np.arange(n + 1)
                    b = c
                    ab = d(a, b)
                    improved = True
    return tour[1:]


def _crossing(p: np.ndarray, q: np.ndarray, c: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Whether segment p-q crosses or touches segment c-e, row by row ((k, 2) arrays, mm)."""

    def cross(u, v, w):  # z of (v - u) x (w - u)
        return (v[:, 0] - u[:, 0]) * (w[:, 1] - u[:, 1]) - (v[:, 1] - u[:, 1]) * (w[:, 0] - u[:, 0])

    o1, o2, o3, o4 = cross(p, q, c), cross(p, q, e), cross(c, e, p), cross(c, e, q)
    return (o1 * o2 <= 0) & (o3 * o4 <= 0)


def _cells(lo: np.ndarray, hi: np.ndarray, cell_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """The grid cells (keys) each box ``lo``-``hi`` ((k, 2) mm) covers, and which box each is of."""
    i0, i1 = np.floor(lo / cell_mm).astype(np.int64), np.floor(hi / cell_mm).astype(np.int64)
    nx, ny = i1[:, 0] - i0[:, 0] + 1, i1[:, 1] - i0[:, 1] + 1
    counts = nx * ny
    box = np.repeat(np.arange(len(lo)), counts)
    local = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    ix, iy = i0[box, 0] + local // ny[box], i0[box, 1] + local % ny[box]
    return ix * (1 << 32) + iy, box


def segments_clear(a: np.ndarray, b: np.ndarray, outline: list[np.ndarray], cell_mm: float = 2.0) -> np.ndarray:
    """For each segment ``a[t] -> b[t]`` ((m, 2) mm), whether it neither crosses nor touches an edge
    of the contours ``outline`` (closed loops, (n, 2) mm): with ``a`` inside that region, the whole
    segment is. Edges and segments meet in a grid of ``cell_mm`` cells, so a big region costs only
    the edges near each segment.

    >>> ring = [np.array([[0.0, 0.0], [9.0, 0.0], [9.0, 9.0], [0.0, 9.0]]),
    ...         np.array([[3.0, 3.0], [3.0, 6.0], [6.0, 6.0], [6.0, 3.0]])]
    >>> segments_clear(np.array([[1.0, 1.0], [1.0, 1.0]]), np.array([[8.0, 1.0], [8.0, 8.0]]), ring).tolist()
    [True, False]
    """
    a, b = np.asarray(a, dtype=float).reshape(-1, 2), np.asarray(b, dtype=float).reshape(-1, 2)
    e0, e1, _ = outline_edges([outline])
    if len(a) == 0 or len(e0) == 0:
        return np.ones(len(a), dtype=bool)
    edge_keys, edge_of = _cells(np.minimum(e0, e1), np.maximum(e0, e1), cell_mm)
    order = np.argsort(edge_keys, kind="stable")
    edge_keys, edge_of = edge_keys[order], edge_of[order]
    keys, seg_of = _cells(np.minimum(a, b), np.maximum(a, b), cell_mm)
    lo, hi = np.searchsorted(edge_keys, keys, "left"), np.searchsorted(edge_keys, keys, "right")
    counts = hi - lo
    seg = np.repeat(seg_of, counts)
    edge = edge_of[np.repeat(lo, counts) + np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)]
    hits = _crossing(a[seg], b[seg], e0[edge], e1[edge])
    return np.bincount(seg, weights=hits, minlength=len(a)) == 0


def outline_edges(outlines: list[list[np.ndarray]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The edges of each region's contours: start points (k, 2), end points (k, 2) mm and the CSR
    offsets (len(outlines) + 1,) of each region's run of edges."""
    loops = [loop for own in outlines for loop in own]
    counts = [sum(len(loop) for loop in own) for own in outlines]
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    if not loops:
        return np.zeros((0, 2)), np.zeros((0, 2)), offsets
    sizes = np.array([len(loop) for loop in loops])
    starts = np.concatenate(loops)
    first = np.repeat(np.cumsum(sizes) - sizes, sizes)
    index = np.arange(len(starts))
    return starts, starts[np.where(index == first + np.repeat(sizes, sizes) - 1, first, index + 1)], offsets


def segments_inside(a: np.ndarray, b: np.ndarray, owner: np.ndarray, outlines: list[list[np.ndarray]]) -> np.ndarray:
    """For each segment ``a[t] -> b[t]`` ((m, 2) mm), whether it lies inside region ``owner[t]``,
    given as its contours ``outlines[owner[t]]`` (closed loops, (n, 2) mm, holes included; the
    even-odd rule). Inside means: ``a`` inside, and the segment neither crosses nor touches a
    contour edge (touching counts as leaving, so the answer errs towards a retraction). A region
    without contours contains nothing.
    """
    a, b = np.asarray(a, dtype=float).reshape(-1, 2), np.asarray(b, dtype=float).reshape(-1, 2)
    owner = np.asarray(owner, dtype=np.int64)
    e0, e1, offsets = outline_edges(outlines)
    counts = offsets[owner + 1] - offsets[owner]
    if len(a) == 0 or counts.sum() == 0:
        return np.zeros(len(a), dtype=bool)
    seg = np.repeat(np.arange(len(a)), counts)
    edge = offsets[owner][seg] + np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    p, q, c, e = a[seg], b[seg], e0[edge], e1[edge]
    hits = _crossing(p, q, c, e)
    # even-odd ray from a towards +x
    straddle = (c[:, 1] > p[:, 1]) != (e[:, 1] > p[:, 1])
    dy = np.where(straddle, e[:, 1] - c[:, 1], 1.0)
    x_at = c[:, 0] + (p[:, 1] - c[:, 1]) * (e[:, 0] - c[:, 0]) / dy
    ray = straddle & (x_at > p[:, 0])
    crossings = np.bincount(seg, weights=hits, minlength=len(a))
    parity = np.bincount(seg, weights=ray, minlength=len(a)) % 2
    return (crossings == 0) & (parity == 1)


def reflex_vertices(loops: list[np.ndarray]) -> np.ndarray:
    """The vertices (k, 2) mm of closed ``loops`` (outer loops counter-clockwise, holes clockwise,
    as manifold3d gives them) where the region they bound turns inwards: the only places a shortest
    route inside the region bends.

    >>> notch = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [2.0, 1.0], [0.0, 4.0]])
    >>> reflex_vertices([notch]).tolist()
    [[2.0, 1.0]]
    """
    if not loops:
        return np.zeros((0, 2))
    sizes = np.array([len(loop) for loop in loops])
    points = np.concatenate(loops)
    first = np.repeat(np.cumsum(sizes) - sizes, sizes)
    size = np.repeat(sizes, sizes)
    index = np.arange(len(points))
    before = points - points[np.where(index == first, index + size - 1, index - 1)]
    after = points[np.where(index == first + size - 1, first, index + 1)] - points
    return points[before[:, 0] * after[:, 1] - before[:, 1] * after[:, 0] < 0]


def comb_routes(a: np.ndarray, b: np.ndarray, owner: np.ndarray, outlines: list[list[np.ndarray]],
                vias: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Routes for travels ``a[t] -> b[t]`` ((m, 2) mm) that stay inside region ``owner[t]``
    (contours ``outlines[owner[t]]``, as in :func:`segments_inside`): straight where the segment is
    inside, else through the one point of ``vias[owner[t]]`` ((k, 2) mm candidate bends, e.g. the
    vertices of the region's outer loop) that keeps both legs inside with the shortest route.

    Returns ``inside`` (m,) bool, whether the travel stays inside by either route, and ``via``
    (m, 2) mm, the bend point of a bent route (NaN for a straight one or none).
    """
    a, b = np.asarray(a, dtype=float).reshape(-1, 2), np.asarray(b, dtype=float).reshape(-1, 2)
    owner = np.asarray(owner, dtype=np.int64)
    inside = segments_inside(a, b, owner, outlines)
    via = np.full((len(a), 2), np.nan)
    bent = np.flatnonzero(~inside)
    sizes = np.array([len(v) for v in vias], dtype=np.int64)
    counts = sizes[owner[bent]] if len(bent) else np.zeros(0, dtype=np.int64)
    if counts.sum() == 0:
        return inside, via
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    points = np.concatenate([np.asarray(v, dtype=float).reshape(-1, 2) for v in vias])
    travel = np.repeat(bent, counts)
    candidate = points[offsets[owner[travel]] + np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)]
    ok = segments_inside(a[travel], candidate, owner[travel], outlines)
    ok[ok] = segments_inside(candidate[ok], b[travel[ok]], owner[travel[ok]], outlines)
    if not ok.any():
        return inside, via
    travel, candidate = travel[ok], candidate[ok]
    length = np.hypot(*(candidate - a[travel]).T) + np.hypot(*(b[travel] - candidate).T)
    order = np.lexsort((length, travel))
    first = order[np.r_[True, travel[order][1:] != travel[order][:-1]]]
    inside[travel[first]] = True
    via[travel[first]] = candidate[first]
    return inside, via
