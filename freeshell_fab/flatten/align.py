"""Alignment (paper section 5.1.2): magnify, weld retained linkages, contract later.

Tiles are first solved at ``m = 1 + sqrt(3) d / E`` times their size with the gap target 0
(pull the copies together) and no fairness; the copies of every retained linkage are then welded
(averaged), auto-cutting releases the linkages that cannot close, and the loop repeats. When the
tiles later contract to their true size about their own centres, each neighbour pair keeps a gap
near d and no tile crosses another.

Example
-------
>>> from freeshell_fab.flatten.core import lbfgs_solver
>>> from freeshell_fab.flatten.initial import initial_map
>>> from freeshell_fab.flatten.rigid import snap_tiles
>>> from freeshell_fab.flatten.tiles import build_tile_graph, split_tiles
>>> from freeshell_fab.mesh import remesh
>>> V, F = remesh(*make_example("hemisphere"), faces=152)
>>> graph = build_tile_graph(V, F)
>>> X0 = snap_tiles(split_tiles(initial_map(V, F), F), graph.canonical)
>>> X, retained = align(X0, graph, 0.87, np.ones(graph.n_links, bool), cutting_rate=0.1, solve=lbfgs_solver())
>>> X.shape, int(retained.sum()) == graph.n_links     # no cut: alignment alone cuts nothing
((165, 3, 2), True)
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from freeshell_fab.flatten.cutting import auto_cut, cut_threshold
from freeshell_fab.flatten.energies import PairTerms
from freeshell_fab.flatten.metrics import gaps
from freeshell_fab.flatten.rigid import snap_tiles
from freeshell_fab.flatten.tiles import TileGraph

Solver = Callable[[PairTerms, np.ndarray, np.ndarray], np.ndarray]


def magnification(target_gap_mm: float, mean_edge_mm: float) -> float:
    """Eq. 7: m = 1 + sqrt(3) d / E (d target gap, E mean edge, both mm)."""
    return 1.0 + np.sqrt(3.0) * target_gap_mm / mean_edge_mm


def corner_classes(graph: TileGraph, retained: np.ndarray) -> np.ndarray:
    """Label (3 m,) per corner: corners joined through retained linkages share a label."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    pairs = graph.copies[retained].reshape(-1, 2)
    n = 3 * graph.n_tiles
    adjacency = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return connected_components(adjacency, directed=False)[1]


def weld(X: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Move every corner to the mean of its class (see :func:`corner_classes`): (m, 3, 2) mm."""
    P = X.reshape(-1, 2)
    count = np.bincount(labels)
    mean = np.stack([np.bincount(labels, weights=P[:, k]) for k in range(2)], 1) / count[:, None]
    return mean[labels].reshape(X.shape)


def align(
    X: np.ndarray,
    graph: TileGraph,
    target_gap_mm: float,
    retained: np.ndarray,
    cutting_rate: float,
    solve: Solver,
    tolerance: float = 0.05,
    max_rounds: int = 3,
    rigid: bool = True,
    cut: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Run the alignment loop on tiles X (m, 3, 2) mm; returns (welded X, retained mask).

    ``solve(terms, X, shape)`` is a solver from :func:`~freeshell_fab.flatten.core.lbfgs_solver`;
    with ``rigid`` poses the tiles are exactly the magnified triangles and E_rigid is left out.
    Each round: solve 100 E_rigid(m) + 10 E_gap(target 0) over the retained linkages, measure
    the gaps, auto-cut (eq. 6) if ``cut``, weld, and re-place each tile as its proper magnified
    triangle; stop when no retained gap exceeds (1 + tol) d, or after ``max_rounds``.
    The paper cuts here too; measured on the half hyperboloid (162 faces) that leaves 77
    overlapping tile pairs against 18 when only the contraction cuts, and the same cuts and no
    overlaps either way on the hemisphere, car and mask, so ``cut`` is off by default.
    """
    mag = magnification(target_gap_mm, graph.mean_edge_mm)
    retained = retained.copy()
    for _ in range(max_rounds):
        links = np.flatnonzero(retained)
        terms = PairTerms.gap(graph, np.zeros(graph.n_links), links, weight=10.0)
        if not rigid:
            terms = PairTerms.rigid(graph, mag, 100.0) + terms
        X = solve(terms, X, graph.canonical * mag)
        a = gaps(X, graph)
        a_max = float(a[retained].max()) if retained.any() else 0.0
        if cut:
            retained = auto_cut(graph.n_tiles, graph.link_faces, retained, a, cut_threshold(target_gap_mm, a, retained, cutting_rate, tolerance))
        # welding copies that did not meet can fold a tile over; a length-only energy cannot undo
        # a mirror image, so every welded tile is re-placed as its proper magnified triangle
        X = snap_tiles(weld(X, corner_classes(graph, retained)), graph.canonical * mag)
        if a_max <= (1.0 + tolerance) * target_gap_mm:
            break
    return X, retained


def contract_start(X: np.ndarray, graph: TileGraph) -> np.ndarray:
    """True-size tiles placed where the magnified tiles X are (same centroid and rotation): the
    start of the contraction, with gaps near d between aligned neighbours. (m, 3, 2) mm."""
    return snap_tiles(X, graph.canonical)
