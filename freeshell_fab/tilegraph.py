"""The tiles as a graph: tiles are nodes, linkages (pairs of tiles sharing an edge) are arcs.

Whether the tiles hold together, which linkages can be cut without the plate falling apart, and
what a bridge holds. The paper (section 5.1.1) removes the selected linkages one by one in
decreasing gap order and puts one back whenever a depth-first search finds the graph
disconnected; that is the reverse-delete algorithm, so it equals a minimum spanning tree in which
unselected linkages weigh ~0 and selected ones 1 + their gap: a selected linkage is cut iff it
is not in that tree. O(L log L), no recursion. Used
by the flattening (:mod:`~freeshell_fab.flatten.cutting`, the closing design) and by the closing
odds (:mod:`~freeshell_fab.fidelity.tolerances`); it imports no other stage.

Example
-------
>>> is_connected(3, np.array([[0, 1], [1, 2]]))
True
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
