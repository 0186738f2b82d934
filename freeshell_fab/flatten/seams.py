"""Seams for surfaces that no disc map can lay flat: cut paths from the boundary, then re-map.

A deep, closed-up surface (a whole head scan open only at the neck, a camel's head) has far more
area than its boundary can hold: ARAP of the uncut mesh then squeezes most triangles to a
quarter of their area and folds some, and no amount of gap optimisation recovers from that start.
Like bounded-distortion parametrisation (Sorkine et al. 2002), each round finds the most
compressed interior vertex, cuts the shortest edge path from the boundary to it (scipy
Dijkstra), and re-maps the cut mesh (libigl LSCM with a free boundary, then ARAP), until every
triangle keeps at least ``min_area_ratio`` of its area. The seam linkages start out cut; the
flattening keeps the tile graph connected as before (a seam is a slit, the mesh stays one piece).

Measured (initial map only): face.obj at 200 mm / 248 faces, area ratio min -0.06, median 0.27
uncut; after 5 seams (52 mm.. edges) min 0.63, median 0.97. The paper's models need none
(hemisphere min 0.72, the others >= 0.92).

Example
-------
>>> levels = seam_levels(*make_example("hemisphere"))
>>> trial_order(levels), levels[trial_order(levels)[0]].seam_edges.shape   # no seam needed
([0, 1], (0, 2))
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from freeshell_fab.flatten.initial import arap_from, area_ratios, boundary_loops, initial_map, lscm_map
from freeshell_fab.flatten.metrics import overlapping_pairs
from freeshell_fab.mesh import boundary_edges


def _edge_graph(V: np.ndarray, F: np.ndarray):
    """Symmetric sparse (n, n) matrix of mesh edge lengths (mm)."""
    from scipy.sparse import coo_matrix

    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    length = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    G = coo_matrix((length, (E[:, 0], E[:, 1])), shape=(len(V), len(V))).tocsr()
    return G.maximum(G.T)


def disc_cuts(G, loops: list[np.ndarray]) -> np.ndarray:
    """Seams (K, 2) sorted vertex pairs that make a mesh with several boundary loops a disc: the
    shortest edge path from each further loop to the first or to one joined before it.

    A tube open at both ends (the half tunnel) has no disc map: its harmonic or ARAP map wraps
    the second loop inside the first, and measured at 400 mm / 2.5k faces 2490 tile pairs of
    that map lie on each other; cut open along the shortest paths between its loops it unrolls
    (172 pairs left, around its small hole). A plain tube maps to an annulus instead, squeezing
    its inner end (a 500 mm tube to 0.002 of the area). Small holes in a disc (the mask's eyes)
    map well uncut, so :func:`seam_levels` keeps the cut map only when it lays fewer tiles on
    each other or keeps clearly more area. ``G`` the mesh's sparse edge-length graph, ``loops`` its boundary
    loops (vertex arrays), the first the outer one.

    >>> V, F = make_example("hemisphere")
    >>> disc_cuts(_edge_graph(V, F), boundary_loops(F)).shape   # no cut for one loop
    (0, 2)
    """
    from scipy.sparse.csgraph import dijkstra

    cuts = [np.zeros((0, 2), dtype=np.int64)]
    if len(loops) < 2:
        return cuts[0]
    joined = np.zeros(G.shape[0], dtype=bool)
    joined[loops[0]] = True
    for loop in loops[1:]:
        distance, previous, _ = dijkstra(G, directed=False, indices=loop, return_predecessors=True, min_only=True)
        target = int(np.flatnonzero(joined)[np.argmin(distance[joined])])
        path = [target]
        while previous[path[-1]] >= 0:
            path.append(int(previous[path[-1]]))
        cuts.append(np.sort(np.stack([path[:-1], path[1:]], axis=1), axis=1))
        joined[loop] = True
        joined[path] = True
    return np.unique(np.concatenate(cuts), axis=0)


def _path_to_boundary(G, boundary: np.ndarray, target: int) -> np.ndarray:
    """Edges (K, 2) of the shortest path from any of ``boundary`` to vertex ``target``."""
    from scipy.sparse.csgraph import dijkstra

    _, previous, _ = dijkstra(G, directed=False, indices=boundary, return_predecessors=True, min_only=True)
    path = [target]
    while previous[path[-1]] >= 0:
        path.append(int(previous[path[-1]]))
    return np.sort(np.stack([path[:-1], path[1:]], axis=1), axis=1)


@dataclass(frozen=True)
class SeamLevel:
    """One initial map: tile ``corners`` (m, 3, 2) mm, ``seam_edges`` (K, 2) sorted vertex pairs
    cut so far, and the smallest area ratio of any triangle in that map."""

    corners: np.ndarray
    seam_edges: np.ndarray
    min_area_ratio: float


def seam_levels(V: np.ndarray, F: np.ndarray, stop_ratio: float = 0.8, max_seams: int = 24) -> list[SeamLevel]:
    """Initial maps with 0, 1, 2, ... seams, until every triangle keeps ``stop_ratio`` of its area.

    Input: V (n, 3) mm, F (m, 3) int64 (a manifold mesh with a boundary). Level 0 is
    :func:`initial_map` of the whole mesh; each next level cuts the shortest path from the current
    boundary to the interior vertex whose faces are squeezed most (mean log area ratio) and
    re-maps the cut mesh (:func:`lscm_map`, then ARAP). Stops after ``max_seams`` paths or when
    no interior vertex is left. ``corners[f, k]`` is the 2D position of ``F[f, k]``, faces
    counter-clockwise. :class:`SeamLevels` computes the same levels one at a time, as needed.

    >>> [round(level.min_area_ratio, 2) for level in seam_levels(*make_example("hemisphere"))]
    [0.72, 0.88]
    """
    return list(_iter_seam_levels(V, F, stop_ratio, max_seams))


class SeamLevels:
    """The levels of :func:`seam_levels`, each computed when first asked for (one ARAP solve a
    level: 0.33 s at 16k faces), so a flattening whose first trial succeeds maps no more levels
    than it uses. ``levels[k]`` raises IndexError beyond the last level, like a list.

    >>> round(SeamLevels(*make_example("hemisphere"))[0].min_area_ratio, 2)
    0.72
    """

    def __init__(self, V: np.ndarray, F: np.ndarray, stop_ratio: float = 0.8, max_seams: int = 24):
        self._next = _iter_seam_levels(V, F, stop_ratio, max_seams)
        self._levels: list[SeamLevel] = []

    def __getitem__(self, k: int) -> SeamLevel:
        while len(self._levels) <= k:
            level = next(self._next, None)
            if level is None:
                raise IndexError(f"seam level {k} is beyond the last, {len(self._levels) - 1}")
            self._levels.append(level)
        return self._levels[k]


def _iter_seam_levels(V: np.ndarray, F: np.ndarray, stop_ratio: float, max_seams: int):
    """The levels of :func:`seam_levels`, one at a time."""
    import igl

    V = np.ascontiguousarray(V, dtype=float)
    F = np.ascontiguousarray(F, dtype=np.int64)
    G = _edge_graph(V, F)
    UV, Fc, original = initial_map(V, F), F, np.arange(len(V))
    seams = np.zeros((0, 2), dtype=np.int64)
    loops = boundary_loops(F)
    uncut = (len(overlapping_pairs(UV[F])), float(area_ratios(V, F, UV[F]).min())) if len(loops) > 1 else None
    if uncut is not None and (uncut[0] or uncut[1] < stop_ratio):  # the loops may wrap around each other
        cuts = disc_cuts(G, loops)
        Vc, Fc_cut, original_cut = igl.cut_mesh(V, F, _face_edge_flags(F, cuts))
        UV_cut = arap_from(Vc, Fc_cut, lscm_map(Vc, Fc_cut))
        cut = len(overlapping_pairs(UV_cut[Fc_cut])), float(area_ratios(V, F, UV_cut[Fc_cut]).min())
        # a clear gain only: the mask's eye holes give +-0.04 of area ratio either way
        if cut[0] < uncut[0] or (cut[0] == uncut[0] and cut[1] > uncut[1] + 0.1):
            UV, Fc, original, seams = UV_cut, Fc_cut, original_cut, cuts
    for count in range(max_seams + 1):
        ratio = area_ratios(V, F, UV[Fc])
        yield SeamLevel(UV[Fc], seams, float(ratio.min()))
        if ratio.min() >= stop_ratio or count == max_seams:
            return
        log_ratio = np.log(np.clip(ratio, 1e-3, None))
        squeeze = np.bincount(F.ravel(), np.repeat(log_ratio, 3), len(V)) / np.maximum(np.bincount(F.ravel(), minlength=len(V)), 1)
        boundary = np.unique(original[boundary_edges(Fc)])
        squeeze[boundary] = np.inf
        if not np.isfinite(squeeze).any():
            return
        seams = np.unique(np.concatenate([seams, _path_to_boundary(G, boundary, int(np.argmin(squeeze)))]), axis=0)
        Vc, Fc, original = igl.cut_mesh(V, F, _face_edge_flags(F, seams))
        UV = arap_from(Vc, Fc, lscm_map(Vc, Fc))


def preferred_area_ratio(faces: int) -> float:
    """The least area ratio a start map should keep, by mesh size: 0.7 below 1000 faces, 0.93 from
    there. The solver can spread a squeezed region over a small mesh, but the outward push has to
    cross the whole mesh, and on a large one the squeezed tiles end up lying on each other.
    Measured on the hemisphere at 12 mm edges, 4k faces: from the uncut map (ratio 0.72) 35 s,
    581 cuts and 10 overlapping pairs; from 4 seams (0.94) 9.4 s, 212 cuts, none; at 1k faces
    1.4 s and 89 cuts against 0.8 s and 74. Below 1000 faces 0.7 keeps the paper's models as they
    were (the face scan needs exactly that level; the hyperboloid would gain 3 cuts at 0.93)."""
    return 0.7 if faces < 1000 else 0.93


def trial_order(levels, preferred_ratio: float = 0.7, trials: int = 4) -> list[int]:
    """Which levels to flatten, in order: first the fewest seams that keep ``preferred_ratio`` of
    every triangle's area (else the last level), then its neighbours, one more seam before one
    fewer, ``trials`` at most. ``levels``: a list of :class:`SeamLevel` or :class:`SeamLevels`.

    >>> trial_order(seam_levels(*make_example("hemisphere")))   # level 0 already keeps 0.72
    [0, 1]
    """
    return list(iter_trial_order(levels, preferred_ratio, trials))


def iter_trial_order(levels, preferred_ratio: float = 0.7, trials: int = 4):
    """:func:`trial_order` one level at a time: a level beyond the first is looked at (and, in a
    :class:`SeamLevels`, computed) only when the trial before it has run."""
    first = 0
    while _has(levels, first) and levels[first].min_area_ratio < preferred_ratio:
        first += 1
    if not _has(levels, first):
        first -= 1  # none reaches the ratio: the last level first
    yield first
    given, step = 1, 1
    while given < trials and (first - step >= 0 or _has(levels, first + step)):
        for k in (first + step, first - step):
            if given < trials and k >= 0 and _has(levels, k):
                given += 1
                yield k
        step += 1


def _has(levels, k: int) -> bool:
    try:
        levels[k]
    except IndexError:
        return False
    return True


def _face_edge_flags(F: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """(m, 3) bool: face edge (k, k+1) is one of ``edges`` (K, 2) sorted vertex pairs."""
    n = int(F.max()) + 1
    keys = edges[:, 0] * n + edges[:, 1]
    a, b = F, np.roll(F, -1, axis=1)
    return np.isin(np.minimum(a, b) * n + np.maximum(a, b), keys)
