"""Measurements of a 2D layout: gaps, required shrink, congruence, overlaps, bevels, connectivity.

Required shrink of a linkage (f, g) is ``1 - |c_f - c_g|_3D / |c_f - c_g|_2D`` (c = tile
centroids): the chord form, a little larger than the folded-strip length the connector really
needs, so it is the conservative figure. Every retained linkage must need a shrink in
[0, material rate].

Example
-------
>>> from freeshell_fab.flatten.tiles import build_tile_graph
>>> layout = load_layout("layout.json")                 # the example mask, 241 tiles
>>> graph, X = build_tile_graph(layout.vertex_array(), layout.face_array()), layout.tile_array()
>>> retained = layout.linkage_arrays()[2]
>>> required_shrink(X, graph).shape             # one per linkage
(330,)
>>> overlapping_pairs(X).shape                  # (K, 2) tile pairs whose interiors overlap: none
(0, 2)
"""

from __future__ import annotations

import numpy as np

from freeshell_fab.flatten.energies import edge_lines, signed_edge_distances
from freeshell_fab.flatten.rigid import congruence_error
from freeshell_fab.flatten.tiles import TileGraph
from freeshell_fab.tilegraph import is_connected

#: Extra mid-plane gap (mm) on top of t tan(phi / 2), so printed bevels do not fuse.
BEVEL_CLEARANCE_MM = 0.1


def copy_distances(X: np.ndarray, graph: TileGraph) -> np.ndarray:
    """Distances (L, 2) mm between the two 2D copies of each linkage's vertices i and j."""
    P = X.reshape(-1, 2)
    return np.linalg.norm(P[graph.copies[..., 0]] - P[graph.copies[..., 1]], axis=2)


def gaps(X: np.ndarray, graph: TileGraph) -> np.ndarray:
    """The paper's gap a = (|e_im| + |e_jk|) / 2 per linkage: (L,) mm."""
    return copy_distances(X, graph).mean(axis=1)


def centroid_distances(X: np.ndarray, graph: TileGraph) -> np.ndarray:
    """Flat connector length |c_f - c_g|_2D per linkage, (L,) mm."""
    c = X.mean(axis=1)
    return np.linalg.norm(c[graph.link_faces[:, 0]] - c[graph.link_faces[:, 1]], axis=1)


def required_shrink(X: np.ndarray, graph: TileGraph) -> np.ndarray:
    """Shrink each linkage's connector needs: 1 - chord_3D / |c_f - c_g|_2D, (L,) (fraction)."""
    return 1.0 - graph.chord_mm / np.maximum(centroid_distances(X, graph), 1e-12)


def bevel_gap_mm(graph: TileGraph, tile_thickness_mm: float, clearance_mm: float = BEVEL_CLEARANCE_MM) -> np.ndarray:
    """Smallest mid-plane gap (L,) mm at which two bevelled tiles of thickness t clear each other
    in the flat plate: t tan(phi / 2) + clearance (notes section 1)."""
    return tile_thickness_mm * np.tan(np.radians(graph.dihedral_deg) / 2.0) + clearance_mm


def edge_clearances(X: np.ndarray, graph: TileGraph) -> np.ndarray:
    """Narrowest mid-plane gap (L,) mm of each linkage: the smallest distance of a tile's two
    shared-edge corners beyond the neighbour's edge line, both ways (negative: they overlap).
    Equals the gap for a shear-free pair; less when the tiles are turned against each other."""
    lines, points = edge_lines(graph, np.arange(graph.n_links))
    s = signed_edge_distances(X.reshape(-1, 2), lines, points)
    return s.reshape(4, graph.n_links).min(axis=0)


def separating_edges(X: np.ndarray, pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each tile pair (K, 2), the edge of either tile whose line, with the other tile moved
    outside it, parts them with the least movement (two convex polygons that do not overlap are
    always parted by the line of one of their edges), and the other tile's corners: lines (K, 3)
    corner ids (a, b, apex of the edge's tile), points (K, 3) corner ids. X (m, 3, 2) mm."""
    k = np.arange(3)
    candidates = []  # (K, 6): how far the other tile reaches inside each of the six edge lines
    for owner, other in ((0, 1), (1, 0)):
        for e in range(3):
            lines = np.stack([3 * pairs[:, owner] + e, 3 * pairs[:, owner] + (e + 1) % 3, 3 * pairs[:, owner] + (e + 2) % 3], axis=1)
            inside = [-signed_edge_distances(X.reshape(-1, 2), lines, 3 * pairs[:, other] + c) for c in k]
            candidates.append(np.max(inside, axis=0))
    best = np.argmin(np.stack(candidates, axis=1), axis=1)
    owner = np.where(best < 3, pairs[:, 0], pairs[:, 1])
    other = np.where(best < 3, pairs[:, 1], pairs[:, 0])
    e = best % 3
    lines = np.stack([3 * owner + e, 3 * owner + (e + 1) % 3, 3 * owner + (e + 2) % 3], axis=1)
    return lines, 3 * other[:, None] + k


def overlapping_pairs(X: np.ndarray, tolerance_mm: float = 1e-6) -> np.ndarray:
    """Tile pairs (K, 2), i < j, whose interiors overlap by more than ``tolerance_mm``.

    Candidate pairs come from a cKDTree over the centroids (radius: twice the largest
    centroid-corner distance), kept when the two tiles' centroid discs meet; each candidate gets
    a vectorised separating-axis test on the six edge normals. Input X (m, 3, 2) mm.
    """
    from scipy.spatial import cKDTree

    c, reach = _centroid_discs(X)
    pairs = cKDTree(c).query_pairs(2.0 * float(reach.max(initial=0.0)) + tolerance_mm, output_type="ndarray")
    if pairs.size:  # keep only pairs whose bounding discs meet
        pairs = pairs[np.linalg.norm(c[pairs[:, 0]] - c[pairs[:, 1]], axis=1) < reach[pairs[:, 0]] + reach[pairs[:, 1]] + tolerance_mm]
    if pairs.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    return pairs[_interiors_overlap(X[pairs[:, 0]], X[pairs[:, 1]], tolerance_mm)].astype(np.int64)


def _centroid_discs(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each tile's centroid (m, 2) mm and its reach, the centroid-corner radius (m,) mm: the
    disc that holds the tile, for the candidate search of the overlap tests."""
    c = X.mean(axis=1)
    return c, np.linalg.norm(X - c[:, None], axis=2).max(axis=1)


class OverlapIndex:
    """A layout X (m, 3, 2) mm indexed for the question "how many overlaps does moving these few
    tiles rigidly change": a cKDTree over the tile centroids, built once per layout, so a query
    of k tiles costs O(k log m) instead of a new :func:`overlapping_pairs` over all m.

    >>> X = load_layout("layout.json").tile_array()
    >>> index, side = OverlapIndex(X), np.arange(5)
    >>> index.between(side, X[side]), index.between(side, X[side] + [1000.0, 0.0])   # in place, far away
    (0, 0)
    """

    def __init__(self, X: np.ndarray):
        from scipy.spatial import cKDTree

        self.X = X
        self.centroids, self.reach = _centroid_discs(X)  # a rigid move keeps each tile's reach
        self.tree = cKDTree(self.centroids)

    def between(self, tiles: np.ndarray, moved: np.ndarray, tolerance_mm: float = 1e-6) -> int:
        """Overlapping pairs of a ``tiles`` (k,) tile at its corners ``moved`` (k, 3, 2) mm and a
        tile not among ``tiles``, where it is in the indexed layout."""
        from scipy.spatial import cKDTree

        c_moved = moved.mean(axis=1)
        radius = 2.0 * float(self.reach.max(initial=0.0)) + tolerance_mm
        near = cKDTree(c_moved).sparse_distance_matrix(self.tree, radius, output_type="ndarray")
        i, j = near["i"], near["j"]
        inside = np.zeros(len(self.X), dtype=bool)
        inside[tiles] = True
        keep = ~inside[j] & (np.linalg.norm(c_moved[i] - self.centroids[j], axis=1) < self.reach[tiles][i] + self.reach[j] + tolerance_mm)
        return int(np.count_nonzero(_interiors_overlap(moved[i[keep]], self.X[j[keep]], tolerance_mm)))


def _interiors_overlap(A: np.ndarray, B: np.ndarray, tolerance_mm: float) -> np.ndarray:
    """Whether triangles A and B (K, 3, 2) mm overlap by more than ``tolerance_mm`` on every one
    of their six edge normals (separating-axis test): (K,) bool. A's three normals first, B's
    only for the pairs they do not part: a layout's neighbours are parted by their shared edge,
    which is A's too, so the second half runs on few pairs (16k faces: 0.089 -> 0.066 s a call)."""
    overlap = _overlap_along_edges_of(A, B, tolerance_mm)
    both = np.flatnonzero(overlap)
    overlap[both] = _overlap_along_edges_of(B[both], A[both], tolerance_mm)
    return overlap


def _overlap_along_edges_of(A: np.ndarray, B: np.ndarray, tolerance_mm: float) -> np.ndarray:
    """(K,) bool: A and B overlap by more than ``tolerance_mm`` along each of A's edge normals."""
    edges = A[:, [1, 2, 0]] - A  # (K, 3, 2)
    nx, ny = -edges[..., 1:2], edges[..., 0:1]  # the three edge normals, (K, 3, 1) each
    # projections (K, 3 axes, 3 corners) written out: 5x faster than einsum and max/min over an
    # axis of length 3 (measured 0.25 against 1.35 ms on 650 pairs), with identical values
    pa = nx * A[:, None, :, 0] + ny * A[:, None, :, 1]
    pb = nx * B[:, None, :, 0] + ny * B[:, None, :, 1]
    norm = np.sqrt(nx[..., 0] ** 2 + ny[..., 0] ** 2)
    depth = np.minimum(_corner_max(pa) - _corner_min(pb), _corner_max(pb) - _corner_min(pa)) / np.maximum(norm, 1e-300)
    return np.all(depth > tolerance_mm, axis=1)


def _corner_max(p: np.ndarray) -> np.ndarray:
    return np.maximum(np.maximum(p[..., 0], p[..., 1]), p[..., 2])


def _corner_min(p: np.ndarray) -> np.ndarray:
    return np.minimum(np.minimum(p[..., 0], p[..., 1]), p[..., 2])


def layout_metrics(X: np.ndarray, graph: TileGraph, retained: np.ndarray, shrink_rate: float, tile_thickness_mm: float) -> dict:
    """The metrics the layout reports (mm, fractions) for tiles X (m, 3, 2) and retained (L,).

    Keys: faces, linkages, retained, cut, mean_gap_mm, max_gap_mm, min_gap_mm (retained
    linkages), required_shrink_min/mean/max (retained), shrink_violations (retained linkages
    outside [0, rate]), max_congruence_error_mm, overlapping_pairs, connected,
    bevel_violations (retained linkages whose :func:`edge_clearances` is below t tan(phi/2) +
    clearance: the plate's bevelled tiles would touch).
    """
    a = gaps(X, graph)[retained]
    shrink = required_shrink(X, graph)[retained]
    bevel = bevel_gap_mm(graph, tile_thickness_mm)
    kept = int(retained.sum())

    def stat(values: np.ndarray, fn) -> float:
        return float(fn(values)) if values.size else 0.0

    return {
        "faces": graph.n_tiles,
        "linkages": graph.n_links,
        "retained": kept,
        "cut": graph.n_links - kept,
        "mean_gap_mm": stat(a, np.mean),
        "min_gap_mm": stat(a, np.min),
        "max_gap_mm": stat(a, np.max),
        "required_shrink_min": stat(shrink, np.min),
        "required_shrink_mean": stat(shrink, np.mean),
        "required_shrink_max": stat(shrink, np.max),
        "shrink_violations": int(np.count_nonzero((shrink < 0) | (shrink > shrink_rate + 1e-12))),
        "max_congruence_error_mm": float(congruence_error(X, graph.canonical).max()) if graph.n_tiles else 0.0,
        "overlapping_pairs": int(len(overlapping_pairs(X))),
        "connected": bool(is_connected(graph.n_tiles, graph.link_faces[retained])),
        "bevel_violations": int(np.count_nonzero(edge_clearances(X, graph)[retained] < bevel[retained] - 1e-6)),
    }
