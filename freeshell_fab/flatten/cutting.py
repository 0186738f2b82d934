"""Auto-cutting (paper section 5.1.1, eq. 6): which linkages are too wide to keep.

:func:`cut_threshold` is the paper's eq. 6 and :func:`auto_cut` one pass of it; the cutting
itself never disconnects the tile graph (:func:`freeshell_fab.tilegraph.cut_selected`: the
paper's one-by-one removal with a depth-first search is reverse-delete, a minimum spanning tree).

Example
-------
>>> from freeshell_fab.flatten.metrics import gaps
>>> from freeshell_fab.flatten.tiles import build_tile_graph
>>> from freeshell_fab.tilegraph import is_connected
>>> layout = load_layout("layout.json")                 # the example mask, 241 tiles
>>> graph, X = build_tile_graph(layout.vertex_array(), layout.face_array()), layout.tile_array()
>>> retained = layout.linkage_arrays()[2]
>>> kept = auto_cut(graph.n_tiles, graph.link_faces, retained, gaps(X, graph), threshold=1.2)
>>> bool(kept.sum() < retained.sum()), is_connected(graph.n_tiles, graph.link_faces[kept])
(True, True)
"""
from __future__ import annotations

import numpy as np

from freeshell_fab.tilegraph import cut_selected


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
