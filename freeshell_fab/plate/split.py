"""Split a layout too large for the printer into parts that each fit: recursive bisection of the tile graph.

A plate larger than the bed is still makeable in parts: each part is printed (and heated) on its
own and the parts are snapped together afterwards by the same interlocks every cut linkage
carries. :func:`split_layout` chooses which retained linkages to cut:

- the tile graph (tiles joined by retained linkages, i.e. connectors) is bisected recursively;
  each bisection is a sweep of a straight line across the part (24 directions) or along the
  graph's Fiedler vector (the spectral cut), every threshold scored at once: the linkages cut,
  whether both sides stay one connected piece, and whether each side fits (its footprint at 90
  rotations, prefix minima and maxima along the sweep);
- among the bisections whose sides are connected and no smaller than ``MIN_PART_TILES`` (and
  ``MIN_PART_FRACTION`` of the layout), one whose two sides both fit ends the recursion;
  otherwise the few of best ratio cut (linkages cut per pair of tiles separated) that leave one
  side fitting, and the best balanced ones, are followed, and the result with the fewest parts,
  then the fewest cut linkages, is kept; sides wrapping around a hole (more than
  ``WRAP_FRACTION`` of its rim, not all of it) rank last;
- a final pass moves single boundary tiles to the part they hold on to more (fewer cut
  linkages, no teeth), keeping every part connected and fitting.

Every retained linkage inside a part keeps its connector, so its needed shrink is unchanged; the
cut ones between parts become the ``joins`` of :class:`~freeshell_fab.layout.Split`, numbered in
the order to snap the parts together: part 1 is the largest, and each next part is the one
holding on to the assembled ones by the most joins.

Footprints are the bevelled tiles' (:func:`~freeshell_fab.plate.tiles.tile_geometry`) grown by
``SLACK_MM`` on every side, room for the snap tabs on the joins.

Example
-------
>>> layout = load_layout("layout.json")         # the example mask, flattened for the MK4
>>> fits_area(layout, part_area(resolve_profile("ender3-pla").printer))
False
>>> parts = fit_layout(layout, resolve_profile("ender3-pla"))
>>> len(parts.split.parts), len(parts.split.joins), parts.metrics["cut"] - layout.metrics["cut"]
(2, 10, 2)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from freeshell_fab.errors import PlateError
from freeshell_fab.layout import Layout, Linkage, PartJoin, SnapStep, Split
from freeshell_fab.plate.interlocks import INTERLOCK_LENGTH_MM

#: Room (mm) around a part's tiles for the snap tabs on its joins, and a little play.
SLACK_MM = INTERLOCK_LENGTH_MM + 0.5
#: Rotations tried when fitting a part: every 2 degrees over a half turn.
ANGLE_STEP_DEG = 2.0
#: Directions of the straight sweeps (over a half turn).
SWEEP_DIRECTIONS = 24
#: Bisections followed further at each level when no bisection fits both sides.
BRANCHES = 3
#: A part has at least this many tiles (and this fraction of the whole): no slivers.
MIN_PART_TILES = 6
MIN_PART_FRACTION = 0.04
#: A part holding more than this fraction of a hole's rim, but not all of it, wraps around the hole.
WRAP_FRACTION = 0.6


@dataclass(frozen=True)
class PartArea:
    """Where a part must fit (mm): ``short`` x ``long`` (any rotation), and for a round bed its
    ``diameter`` (else None)."""

    short: float
    long: float
    diameter: float | None = None


def part_area(printer, max_plate_mm: tuple[float, float] | None = None) -> PartArea:
    """The area a part must fit: the printer's bed less its margins, and within ``max_plate_mm``
    (width, depth; mm) when given. Example: ``part_area(resolve_profile("ender3-pla").printer)``
    is PartArea(short=210.0, long=210.0)."""
    usable = sorted(printer.usable_bed_mm)
    diameter = printer.usable_bed_mm[0] if printer.bed_shape == "circular" else None
    if max_plate_mm is not None:
        limit = sorted(max_plate_mm)
        usable = [min(usable[0], limit[0]), min(usable[1], limit[1])]
    return PartArea(short=float(usable[0]), long=float(usable[1]), diameter=diameter)


def parse_plate_size(text: str) -> tuple[float, float]:
    """``'180x180'`` -> (180.0, 180.0) mm; raises PlateError for anything else.

    >>> parse_plate_size("150x120")
    (150.0, 120.0)
    """
    parts = text.lower().replace("*", "x").split("x")
    try:
        width, depth = (float(p) for p in parts)
    except ValueError:
        raise PlateError(f"--max-plate {text!r}: expected WIDTHxDEPTH in mm, e.g. 180x180") from None
    if not (width >= 20 and depth >= 20 and np.isfinite(width) and np.isfinite(depth)):
        raise PlateError(f"--max-plate {text!r}: both sides must be at least 20 mm")
    return width, depth


def footprint_points(layout: Layout, thickness_mm: float | None = None) -> np.ndarray:
    """Every tile's six bevelled corners in the layout plane, (m, 6, 2) mm."""
    from freeshell_fab.plate.tiles import tile_geometry

    link_faces, link_verts, _ = layout.linkage_arrays()
    t = thickness_mm or float(layout.params.get("tile_thickness_mm", 2.4))
    geom = tile_geometry(layout.vertex_array(), layout.face_array(), layout.tile_array(), link_faces, link_verts, t)
    return geom.flat_vertices[..., :2]


def overflow_mm(points: np.ndarray, area: PartArea, slack_mm: float = 0.0, step_deg: float = ANGLE_STEP_DEG) -> tuple[float, float]:
    """How far (mm) the footprint of ``points`` (n, 2) mm grown by ``slack_mm`` overflows ``area``
    at its best rotation (<= 0: it fits), and that rotation in degrees."""
    extents = rotated_extents(points.reshape(1, -1, 2), half_turn(step_deg))
    over = _overflow(extents[0, :, 0], extents[0, :, 1], extents[0, :, 2], extents[0, :, 3], area, slack_mm)
    best = int(np.argmin(over))
    return float(over[best]), float(best * step_deg)


def fits_area(layout: Layout, area: PartArea, points: np.ndarray | None = None) -> bool:
    """Whether the whole layout fits ``area`` at some rotation (1 degree steps, no slack: the
    one-plate test of :func:`~freeshell_fab.plate.build.build_plate`)."""
    points = footprint_points(layout) if points is None else points
    return overflow_mm(points.reshape(-1, 2), area, 0.0, 1.0)[0] <= 1e-6


def fit_layout(layout: Layout, profile, max_plate_mm: tuple[float, float] | None = None) -> Layout:
    """``layout`` itself when it fits the profile printer's bed (and ``max_plate_mm``, mm) in one
    piece at some rotation, else :func:`split_layout` of it into parts that do. A layout already
    split is returned as it is when its parts fit; parts that do not are split further.

    >>> fit_layout(load_layout("layout.json"), resolve_profile("ender3-pla")).split is not None
    True
    """
    printer = profile.printer
    area = part_area(printer, max_plate_mm)
    points = footprint_points(layout, profile.process.tile_thickness_mm)
    if layout.split is not None:
        if all(overflow_mm(points[tiles].reshape(-1, 2), area, SLACK_MM)[0] <= 0 for tiles in layout.split.parts):
            return layout
    elif fits_area(layout, area, points):
        return layout
    where = (f"printer '{printer.name}' (printable area {area.long:g} x {area.short:g} mm: bed {printer.bed_x_mm:g} x "
             f"{printer.bed_y_mm:g} mm less {printer.bed_margin_mm:g} mm margins"
             f"{', within --max-plate' if max_plate_mm else ''})")
    try:
        return split_layout(layout, area, points=points, where=where)
    except PlateError as error:
        flat = points.reshape(-1, 2)
        turned = rotated_extents(flat[None], np.radians([overflow_mm(flat, area, 0.0, 1.0)[1]]))[0, 0]
        raise PlateError(f"{error}{printers_that_fit(turned[[1, 3]] - turned[[0, 2]])}") from None


def printers_that_fit(size_mm: np.ndarray) -> str:
    """``', such as printer 'x''`` for the rectangular printer profiles whose usable bed holds a
    ``size_mm`` (2,) footprint (turned either way), or ``''``: the end of a too-large message.

    >>> printers_that_fit(np.array([300.0, 300.0]))
    ", such as printer 'cr10-s5' (--printer NAME --material NAME)"
    """
    from freeshell_fab.profiles.loader import list_profiles, load_printer

    fitting = []
    for name in sorted(list_profiles()["printer"]):
        other = load_printer(name)
        if other.bed_shape == "rectangular" and np.all(np.sort(size_mm) <= np.sort(other.usable_bed_mm)):
            fitting.append(f"'{name}'")
    return f", such as printer {' or '.join(fitting)} (--printer NAME --material NAME)" if fitting else ""


def split_layout(layout: Layout, area: PartArea, slack_mm: float = SLACK_MM, points: np.ndarray | None = None,
                 where: str = "the plate") -> Layout:
    """The layout split into the fewest compact parts that each fit ``area`` (see the module docstring).

    Input: a Layout whose retained linkages join all tiles (or, for a layout already split, the
    tiles of each part) (mm), the :class:`PartArea`. Output: a copy with the linkages between
    parts cut and ``split`` set (parts that already fit stay as they are); its metrics updated (``cut``,
    ``retained``, the needed shrink over the retained linkages, ``parts``, ``part_joins``).
    Raises PlateError when no such parts exist (``where`` names the area in the message).

    >>> printer = resolve_profile("ender3-pla").printer
    >>> split_layout(load_layout("layout.json"), part_area(printer)).split.snap_order
    [SnapStep(part=2, onto=[1], joins=[1, 2, ..., 10])]
    """
    points = footprint_points(layout) if points is None else points
    link_faces, _, retained = layout.linkage_arrays()
    graph = _Graph(len(layout.tiles), link_faces[retained], layout.tile_array().mean(axis=1), points, area, slack_mm,
                   hole_rims(layout))
    minimum = max(MIN_PART_TILES, int(np.ceil(MIN_PART_FRACTION * graph.n)))
    search = _Search(graph, minimum)
    parts = []
    for start in _pieces(graph, layout):
        found = search.solve(start)
        if found is None:
            parts = None
            break
        parts += found
    if parts is None:
        over, _ = overflow_mm(points.reshape(-1, 2), area, 0.0, 1.0)
        raise PlateError(f"plate is {over:.1f} mm too large for {where} and cannot be split into connected parts of "
                         f"at least {minimum} tiles that each fit it with room for their snap tabs; scale the mesh "
                         "down (--size) or use a larger printer or --max-plate")
    label = np.empty(graph.n, dtype=np.int64)
    for index, tiles in enumerate(parts):
        label[tiles] = index
    label = _smooth(graph, label, minimum)
    return _with_split(layout, label, area, link_faces)


def _pieces(graph: "_Graph", layout: Layout) -> list[np.ndarray]:
    """The pieces to split: the connected pieces of each existing part (of the whole layout when
    it has no parts), through retained linkages."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = graph.n
    edges = graph.edges
    piece = connected_components(coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n)),
                                 directed=False)[1]
    part = layout.part_array()
    key = part * n + piece
    return [np.flatnonzero(key == k) for k in np.unique(key)]


# --- the search ------------------------------------------------------------------------------


class _Graph:
    """The retained tile graph with what the bisections need: adjacency lists, tile centroids
    (m, 2) mm, and every tile's footprint extents along the rotated axes, (m, A, 4) mm."""

    def __init__(self, n: int, edges: np.ndarray, centroids: np.ndarray, points: np.ndarray, area: PartArea, slack_mm: float,
                 rims: np.ndarray):
        self.n, self.edges, self.centroids, self.area, self.slack = n, edges, centroids, area, slack_mm
        self.rims, self.rim_total = rims, np.maximum(rims.sum(axis=0), 1)
        self.neighbours: list[list[int]] = [[] for _ in range(n)]
        for f, g in edges.tolist():
            self.neighbours[f].append(g)
            self.neighbours[g].append(f)
        self.extents = rotated_extents(points, half_turn(ANGLE_STEP_DEG))
        corners = points[:, :3]  # the bottom face of each bevelled tile
        d1, d2 = corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]
        self.tile_area = 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])

    def overflow(self, tiles: np.ndarray) -> float:
        """The tiles' footprint overflow at their best rotation (mm; <= 0 fits)."""
        e = self.extents[tiles]
        return float(_overflow(e[..., 0].min(axis=0), e[..., 1].max(axis=0), e[..., 2].min(axis=0), e[..., 3].max(axis=0),
                               self.area, self.slack).min())

    def wraps(self, tiles: np.ndarray) -> bool:
        """Whether the tiles wrap around a hole: hold more than ``WRAP_FRACTION`` of its rim, but not all."""
        return bool(_wrapping(self.rims[tiles].sum(axis=0) / self.rim_total).any())

    def connected(self, tiles: np.ndarray) -> bool:
        inside = np.zeros(self.n, dtype=bool)
        inside[tiles] = True
        seen, stack = {int(tiles[0])}, [int(tiles[0])]
        while stack:
            for g in self.neighbours[stack.pop()]:
                if inside[g] and g not in seen:
                    seen.add(g)
                    stack.append(g)
        return len(seen) == len(tiles)


@dataclass(frozen=True)
class _Cut:
    """A bisection of a tile set: the two sides (tile ids), the linkages cut, each side's overflow."""

    side_a: np.ndarray
    side_b: np.ndarray
    cut: int
    over_a: float
    over_b: float

    @property
    def fitting(self) -> int:
        return int(self.over_a <= 0) + int(self.over_b <= 0)


class _Search:
    """Recursive bisection with memo and bounds: ``solve(tiles)`` -> the parts (tile-id arrays) or None.

    A set is explored further only while the fewest parts it could still give (its tile area over
    the part area) does not exceed the best result found; after ``budget`` sets have been split,
    only the cheapest bisection of each is followed."""

    def __init__(self, graph: _Graph, minimum: int, budget: int = 120):
        self.graph, self.minimum, self.budget = graph, minimum, budget
        self.memo: dict[bytes, tuple[list[np.ndarray], int] | None] = {}

    def solve(self, tiles: np.ndarray) -> list[np.ndarray] | None:
        found = self._solve(np.sort(tiles))
        return None if found is None else found[0]

    def _fewest(self, tiles: np.ndarray) -> int:
        """A lower bound on the parts ``tiles`` need: 1 if it fits, else its area over the part area, at least 2."""
        if self.graph.overflow(tiles) <= 0:
            return 1
        return max(2, int(np.ceil(self.graph.tile_area[tiles].sum() / (self.graph.area.short * self.graph.area.long))))

    def _solve(self, tiles: np.ndarray) -> tuple[list[np.ndarray], int] | None:
        key = tiles.tobytes()
        if key in self.memo:
            return self.memo[key]
        if self.graph.overflow(tiles) <= 0:
            self.memo[key] = ([tiles], 0)
            return self.memo[key]
        cuts = _bisections(self.graph, tiles, self.minimum, greedy=len(self.memo) >= self.budget)
        result = None
        for cut in cuts:
            if cut.fitting == 2:  # two parts is the fewest for a set that does not fit
                result = ([cut.side_a, cut.side_b], cut.cut)
                break
            if result is not None and self._fewest(cut.side_a) + self._fewest(cut.side_b) > len(result[0]):
                continue
            a = self._solve(cut.side_a)
            if a is None or (result is not None and len(a[0]) + self._fewest(cut.side_b) > len(result[0])):
                continue
            b = self._solve(cut.side_b)
            if b is None:
                continue
            trial = (a[0] + b[0], a[1] + b[1] + cut.cut)
            if result is None or (len(trial[0]), trial[1]) < (len(result[0]), result[1]):
                result = trial
        self.memo[key] = result
        return result


def _bisections(graph: _Graph, tiles: np.ndarray, minimum: int, greedy: bool = False) -> list[_Cut]:
    """The sweep bisections of ``tiles`` worth following (sides connected, at least ``minimum``
    tiles): the cheapest whose sides both fit if there is one; else the ``BRANCHES`` of best ratio
    cut leaving one side fitting, the one leaving the smallest rest, and the balanced ones (the
    smaller side at least 30 %) of best ratio cut. ``greedy``: only the first of these."""
    n = len(tiles)
    if n < 2 * minimum:
        return []
    local = np.full(graph.n, -1, dtype=np.int64)
    local[tiles] = np.arange(n)
    edges = local[graph.edges]
    edges = edges[(edges >= 0).all(axis=1)]
    angles = np.radians(np.arange(SWEEP_DIRECTIONS) * 180.0 / SWEEP_DIRECTIONS)
    keys = graph.centroids[tiles] @ np.stack([np.cos(angles), np.sin(angles)])
    orders = [np.argsort(keys[:, k], kind="stable") for k in range(SWEEP_DIRECTIONS)]
    fiedler = _fiedler(n, edges)
    if fiedler is not None:
        orders.append(np.argsort(fiedler, kind="stable"))
    extents, rims = graph.extents[tiles], graph.rims[tiles]
    rows = []  # (order, prefix size, cut, overflow of the prefix, of the rest, a side wraps a hole)
    for index, order in enumerate(orders):
        rank = np.empty(n, dtype=np.int64)
        rank[order] = np.arange(n)
        lo, hi = np.sort(rank[edges], axis=1).T
        # prefix k (tiles of rank < k) cuts the edges with lo < k <= hi
        cut = np.cumsum(np.bincount(lo + 1, minlength=n + 1) - np.bincount(hi + 1, minlength=n + 1))
        head = _components(order, rank, edges)
        tail = _components(order[::-1], n - 1 - rank, edges)[::-1]
        k = np.arange(minimum, n - minimum + 1)
        k = k[(head[k] == 1) & (tail[k] == 1)]
        if len(k) == 0:
            continue
        e = extents[order]
        over_head = _prefix_overflow(e, graph)[k - 1]
        over_tail = _prefix_overflow(e[::-1], graph)[::-1][k]
        held = np.cumsum(rims[order], axis=0)[k - 1]  # rim edges of each hole the prefix holds
        wrap = (_wrapping(held / graph.rim_total) | _wrapping((rims.sum(axis=0) - held) / graph.rim_total)).any(axis=1)
        rows.append(np.column_stack([np.full(len(k), index), k, cut[k], over_head, over_tail, wrap]))
    if not rows:
        return []
    table = np.concatenate(rows)
    size = table[:, 1]
    cut, worst = table[:, 2], np.maximum(table[:, 3], table[:, 4])
    # the ratio cut: linkages cut per pair of tiles separated, so a cheap cut that only peels a
    # sliver does not look better than one that halves the part
    ratio = cut * n / (size * (n - size))
    fitting = (table[:, 3] <= 0).astype(int) + (table[:, 4] <= 0).astype(int)
    wrap = table[:, 5]  # sides wrapping around a hole come last in every ranking
    picks: list[int] = []
    both = np.flatnonzero(fitting == 2)
    if len(both):
        picks = [int(both[np.lexsort((worst[both], cut[both], wrap[both]))[0]])]
    else:
        one = np.flatnonzero(fitting == 1)
        picks += one[np.lexsort((worst[one], ratio[one], wrap[one]))][:BRANCHES].tolist()
        if len(one):
            picks.append(int(one[np.lexsort((ratio[one], worst[one], wrap[one]))[0]]))
        balanced = np.flatnonzero(np.minimum(size, n - size) >= 0.3 * n)
        picks += balanced[np.lexsort((worst[balanced], ratio[balanced], wrap[balanced]))][:BRANCHES - 1].tolist()
    if greedy:
        picks = picks[:1]
    chosen: dict[bytes, _Cut] = {}
    for row in dict.fromkeys(picks):
        index, k = int(table[row, 0]), int(table[row, 1])
        side_a, side_b = np.sort(tiles[orders[index][:k]]), np.sort(tiles[orders[index][k:]])
        chosen.setdefault(side_a.tobytes(), _Cut(side_a, side_b, int(cut[row]), float(table[row, 3]), float(table[row, 4])))
    return list(chosen.values())


def _components(order: np.ndarray, rank: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Connected components of each prefix of ``order``: (n + 1,) counts for prefixes 0..n.

    Union-find over plain lists (numpy scalar indexing made it 3x slower on 2205 tiles)."""
    n = len(order)
    parent = list(range(n))

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    later: list[list[int]] = [[] for _ in range(n)]  # each edge attached at the later of its two tiles
    a, b = edges[:, 0], edges[:, 1]
    swap = rank[a] < rank[b]
    for tile, other in zip(np.where(swap, b, a).tolist(), np.where(swap, a, b).tolist()):
        later[tile].append(other)
    counts = [0] * (n + 1)
    components = 0
    for step, tile in enumerate(order.tolist(), 1):
        components += 1
        for other in later[tile]:
            ra, rb = find(tile), find(other)
            if ra != rb:
                parent[ra] = rb
                components -= 1
        counts[step] = components
    return np.array(counts, dtype=np.int64)


def _prefix_overflow(extents: np.ndarray, graph: _Graph) -> np.ndarray:
    """Overflow (mm) of every prefix of tiles with extents (n, A, 4), at its best rotation: (n,)."""
    umin = np.minimum.accumulate(extents[..., 0], axis=0)
    umax = np.maximum.accumulate(extents[..., 1], axis=0)
    vmin = np.minimum.accumulate(extents[..., 2], axis=0)
    vmax = np.maximum.accumulate(extents[..., 3], axis=0)
    return _overflow(umin, umax, vmin, vmax, graph.area, graph.slack).min(axis=-1)


def _fiedler(n: int, edges: np.ndarray) -> np.ndarray | None:
    """The Fiedler vector of the graph's Laplacian (n,), or None for a graph too small to cut.
    Dense below ``_DENSE_FIEDLER`` nodes; above, shift-invert Lanczos on the sparse Laplacian
    (2205 tiles: 12.4 s dense, well under a second sparse)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import laplacian

    if n < 3 or len(edges) == 0:
        return None
    adjacency = coo_matrix((np.ones(2 * len(edges)), (np.r_[edges[:, 0], edges[:, 1]], np.r_[edges[:, 1], edges[:, 0]])),
                           shape=(n, n))
    lap = laplacian(adjacency.tocsc())
    if n <= _DENSE_FIEDLER:
        from scipy.linalg import eigh

        return eigh(lap.toarray(), subset_by_index=[1, 1])[1][:, 0]
    from scipy.sparse.linalg import eigsh

    # the two eigenvalues nearest just below 0: 0 itself (the constant vector) and the Fiedler value
    values, vectors = eigsh(lap.astype(float), k=2, sigma=-1e-3, which="LM", v0=np.linspace(-1.0, 1.0, n))
    return vectors[:, int(np.argsort(values)[1])]


_DENSE_FIEDLER = 600


def hole_rims(layout: Layout) -> np.ndarray:
    """How many edges of each hole's rim every tile holds, (m, H) int: the holes are the target's
    boundary loops except the longest (the outer edge)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    F = layout.face_array()
    V = layout.vertex_array()
    edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    owner = np.tile(np.arange(len(F)), 3)
    unique, inverse, counts = np.unique(edges, axis=0, return_inverse=True, return_counts=True)
    boundary = counts[inverse.ravel()] == 1
    edges, owner = edges[boundary], owner[boundary]
    if len(edges) == 0:
        return np.zeros((len(F), 0), dtype=np.int64)
    n = len(V)
    _, loop_of_vertex = connected_components(coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n)),
                                             directed=False)
    loop = np.unique(loop_of_vertex[edges[:, 0]], return_inverse=True)[1].ravel()
    length = np.bincount(loop, weights=np.linalg.norm(V[edges[:, 0]] - V[edges[:, 1]], axis=1))
    holes = np.flatnonzero(np.arange(len(length)) != int(np.argmax(length)))
    rims = np.zeros((len(F), len(holes)), dtype=np.int64)
    for column, hole in enumerate(holes):
        np.add.at(rims[:, column], owner[loop == hole], 1)
    return rims


def _wrapping(fraction: np.ndarray) -> np.ndarray:
    return (fraction > WRAP_FRACTION) & (fraction < 1.0 - 1e-9)


def half_turn(step_deg: float) -> np.ndarray:
    """The rotations a footprint is tried at: 0 to 180 degrees (a box turned by 180 is the same
    box) every ``step_deg`` degrees, in radians."""
    return np.radians(np.arange(0.0, 180.0, step_deg))


def rotated_extents(points: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Min/max of each point set (m, k, 2) mm along u = (cos a, sin a) and v = (-sin a, cos a) for
    every angle a (A,) radians: (m, A, 4) mm as (u min, u max, v min, v max). The box of the points
    turned by -a; pass -angles for the points turned by +a.

    >>> rotated_extents(np.array([[[0.0, 0.0], [2.0, 1.0]]]), np.radians([0.0, 90.0])).round(6).tolist()
    [[[0.0, 2.0, 0.0, 1.0], [0.0, 1.0, -2.0, 0.0]]]
    """
    c, s = np.cos(angles), np.sin(angles)
    u = points[..., 0, None] * c + points[..., 1, None] * s  # (m, k, A)
    v = -points[..., 0, None] * s + points[..., 1, None] * c
    return np.stack([u.min(axis=1), u.max(axis=1), v.min(axis=1), v.max(axis=1)], axis=-1)


def _overflow(umin, umax, vmin, vmax, area: PartArea, slack: float) -> np.ndarray:
    """Overflow (mm) of the boxes with these extents grown by ``slack``: > 0 does not fit."""
    w, h = umax - umin + 2 * slack, vmax - vmin + 2 * slack
    short, long = np.minimum(w, h), np.maximum(w, h)
    over = np.maximum(short - area.short, long - area.long)
    if area.diameter is not None:
        over = np.maximum(over, np.hypot(w, h) - area.diameter)
    return over


# --- after the search ------------------------------------------------------------------------


def _smooth(graph: _Graph, label: np.ndarray, minimum: int, rounds: int = 4) -> np.ndarray:
    """Move single boundary tiles to the neighbouring part they share more retained linkages with,
    while every part stays connected, fits, and keeps ``minimum`` tiles: a straighter, shorter cut."""
    label = label.copy()
    for _ in range(rounds):
        moved = False
        for tile in range(graph.n):
            own = label[tile]
            counts = np.bincount(label[graph.neighbours[tile]], minlength=label.max() + 1)
            other = int(np.argmax(np.where(np.arange(len(counts)) == own, -1, counts)))
            if counts[other] <= counts[own]:
                continue
            rest = np.flatnonzero(label == own)
            rest = rest[rest != tile]
            joined = np.append(np.flatnonzero(label == other), tile)
            if len(rest) < minimum or not graph.connected(rest) or graph.overflow(joined) > 0:
                continue
            if (graph.wraps(rest) and not graph.wraps(np.append(rest, tile))) or (graph.wraps(joined) and not graph.wraps(joined[:-1])):
                continue
            label[tile] = other
            moved = True
        if not moved:
            break
    return label


def _with_split(layout: Layout, label: np.ndarray, area: PartArea, link_faces: np.ndarray) -> Layout:
    """The layout with parts numbered in snap order, their linkages cut and the joins recorded."""
    n_parts = int(label.max()) + 1
    between = np.flatnonzero(label[link_faces[:, 0]] != label[link_faces[:, 1]])
    pair = label[link_faces[between]]
    strength = np.zeros((n_parts, n_parts), dtype=np.int64)
    np.add.at(strength, (pair[:, 0], pair[:, 1]), 1)
    strength = strength + strength.T
    # part 1 the largest; then each time the part holding on to the assembled ones by most joins
    sizes = np.bincount(label, minlength=n_parts)
    order = [int(np.argmax(sizes))]
    while len(order) < n_parts:
        rest = [p for p in range(n_parts) if p not in order]
        hold = strength[np.ix_(order, rest)].sum(axis=0)
        order.append(rest[int(np.lexsort((-sizes[rest], -hold))[0])])
    number_of = np.empty(n_parts, dtype=np.int64)
    number_of[order] = np.arange(n_parts)
    label = number_of[label]
    pair = label[link_faces[between]]
    later, earlier = pair.max(axis=1), pair.min(axis=1)
    centroids = layout.tile_array().mean(axis=1)
    joins, steps, number = [], [], 1
    for part in range(1, n_parts):
        numbers = []
        for onto in np.unique(earlier[later == part]).tolist():
            rows = between[(later == part) & (earlier == onto)]
            mid = centroids[link_faces[rows]].mean(axis=1)
            if len(rows) > 1:  # along the seam: by position on its main direction
                axis = np.linalg.svd(mid - mid.mean(axis=0), full_matrices=False)[2][0]
                rows = rows[np.argsort(mid @ axis, kind="stable")]
            for row in rows.tolist():
                f, g = link_faces[row]
                joins.append(PartJoin(number=number, linkage=row, parts=(int(label[f]) + 1, int(label[g]) + 1)))
                numbers.append(number)
                number += 1
        onto = sorted(int(q) + 1 for q in np.unique(earlier[later == part]))
        steps.append(SnapStep(part=part + 1, onto=onto, joins=numbers))
    cut = set(between.tolist())
    links = [Linkage(faces=link.faces, vertices=link.vertices, retained=link.retained and i not in cut)
             for i, link in enumerate(layout.linkages)]
    split = Split(area_mm=(area.short, area.long), parts=[np.flatnonzero(label == p).tolist() for p in range(n_parts)],
                  joins=joins, snap_order=steps)
    updated = layout.model_copy(update={"linkages": links, "split": split, "metrics": _split_metrics(layout, links, split)})
    return Layout.model_validate(updated.model_dump())


def _split_metrics(layout: Layout, links: list[Linkage], split: Split) -> dict:
    """The layout's metrics after the split: linkage counts and the retained linkages' needed shrink."""
    retained = np.array([link.retained for link in links], dtype=bool)
    shrink = layout.linkage_shrink()[retained]
    metrics = dict(layout.metrics)
    metrics.update(
        retained=int(retained.sum()),
        cut=int((~retained).sum()),
        required_shrink_min=float(shrink.min()) if len(shrink) else 0.0,
        required_shrink_mean=float(shrink.mean()) if len(shrink) else 0.0,
        required_shrink_max=float(shrink.max()) if len(shrink) else 0.0,
        parts=len(split.parts),
        part_joins=len(split.joins),
    )
    return metrics
