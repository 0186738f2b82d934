"""Auto-cutting (paper section 5.1.1, eq. 6) that never disconnects the tile graph.

The paper removes the selected linkages one by one in decreasing gap order and puts one back
whenever a depth-first search finds the graph disconnected. That is the reverse-delete algorithm,
so it equals a minimum spanning tree in which unselected linkages weigh ~0 and selected ones
1 + their gap: a selected linkage is cut iff it is not in that tree. O(L log L), no recursion.

Example
-------
>>> from freeshell_fab.flatten.metrics import gaps
>>> from freeshell_fab.flatten.tiles import build_tile_graph
>>> layout = load_layout("layout.json")                 # the example mask, 241 tiles
>>> graph, X = build_tile_graph(layout.vertex_array(), layout.face_array()), layout.tile_array()
>>> retained = layout.linkage_arrays()[2]
>>> kept = auto_cut(graph.n_tiles, graph.link_faces, retained, gaps(X, graph), threshold=1.2)
>>> bool(kept.sum() < retained.sum()), is_connected(graph.n_tiles, graph.link_faces[kept])
(True, True)
"""

from __future__ import annotations

import numpy as np


def _graph(n_tiles: int, pairs: np.ndarray, weights: np.ndarray):
    from scipy.sparse import coo_matrix

    return coo_matrix((weights, (pairs[:, 0], pairs[:, 1])), shape=(n_tiles, n_tiles)).tocsr()


def is_connected(n_tiles: int, pairs: np.ndarray) -> bool:
    """Whether the tiles 0..n_tiles-1 joined by ``pairs`` (K, 2) form one component.

    >>> is_connected(3, np.array([[0, 1], [1, 2]]))
    True
    """
    from scipy.sparse.csgraph import connected_components

    if n_tiles <= 1:
        return True
    count, _ = connected_components(_graph(n_tiles, np.asarray(pairs).reshape(-1, 2), np.ones(len(pairs))), directed=False)
    return count == 1


def cut_selected(n_tiles: int, link_faces: np.ndarray, retained: np.ndarray, severity: np.ndarray) -> np.ndarray:
    """Cut every retained linkage with ``severity > 0`` unless the graph would fall apart.

    Input: link_faces (L, 2) tile pairs; retained (L,) bool; severity (L,) >= 0, larger =
    cut first (0 = not selected). Output: the new retained mask (a subset of ``retained``); the
    retained graph keeps the components it had. Ties in severity do not matter for connectivity.

    >>> cut_selected(3, np.array([[0, 1], [1, 2], [0, 2]]), np.ones(3, bool), np.array([0, 0, 5.]))
    array([ True,  True, False])
    """
    from scipy.sparse.csgraph import minimum_spanning_tree

    retained = np.asarray(retained, dtype=bool)
    selected = retained & (np.asarray(severity) > 0)
    if not selected.any():
        return retained.copy()
    idx = np.flatnonzero(retained)
    # scipy drops explicit zeros, so unselected linkages weigh a tiny positive amount
    weights = np.where(selected[idx], 1.0 + severity[idx], 1e-9)
    lo = np.minimum(link_faces[idx, 0], link_faces[idx, 1])
    hi = np.maximum(link_faces[idx, 0], link_faces[idx, 1])
    tree = minimum_spanning_tree(_graph(n_tiles, np.stack([lo, hi], 1), weights)).tocoo()
    in_tree = np.isin(lo * n_tiles + hi, np.minimum(tree.row, tree.col) * n_tiles + np.maximum(tree.row, tree.col))
    out = retained.copy()
    out[idx[selected[idx] & ~in_tree]] = False
    return out


def cut_threshold(target_gap_mm: float, gaps: np.ndarray, retained: np.ndarray, cutting_rate: float, tolerance: float = 0.05) -> float:
    """The paper's eq. 6: eps = max((1 + tol) d, (1 - c) a_max), a_max over the retained linkages
    whose gap exceeds (1 + tol) d (mm)."""
    base = (1.0 + tolerance) * target_gap_mm
    over = gaps[retained & (gaps > base)]
    if over.size == 0:
        return base
    return max(base, (1.0 - cutting_rate) * float(over.max()))


def auto_cut(n_tiles: int, link_faces: np.ndarray, retained: np.ndarray, gaps: np.ndarray, threshold: float) -> np.ndarray:
    """One auto-cutting pass: cut retained linkages whose gap (mm) exceeds ``threshold`` (mm),
    largest first, keeping the graph connected. Output: the new retained mask (L,) bool.

    >>> auto_cut(3, np.array([[0, 1], [1, 2], [0, 2]]), np.ones(3, bool), np.array([0.9, 1.0, 2.0]), threshold=1.2)
    array([ True,  True, False])
    """
    severity = np.where(gaps > threshold, gaps, 0.0)
    return cut_selected(n_tiles, link_faces, retained, severity)


def bridge_side(n_tiles: int, link_faces: np.ndarray, retained: np.ndarray, link: int) -> np.ndarray | None:
    """The tiles (m,) bool on the smaller side of retained linkage ``link`` if it is a bridge
    (cutting it would split the tile graph in two), else None.

    >>> bridge_side(3, np.array([[0, 1], [1, 2]]), np.array([True, True]), 1)
    array([False, False,  True])
    """
    from scipy.sparse.csgraph import connected_components

    others = retained.copy()
    others[link] = False
    pairs = link_faces[others]
    count, labels = connected_components(_graph(n_tiles, pairs, np.ones(len(pairs))), directed=False)
    if count == 1:
        return None
    f, g = link_faces[link]
    side_f, side_g = labels == labels[f], labels == labels[g]
    return side_g if side_g.sum() <= side_f.sum() else side_f
