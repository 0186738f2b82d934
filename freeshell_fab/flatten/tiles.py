"""Split a triangle mesh into tiles and linkages.

Every face f becomes a tile with its own three 2D corners (corner ``3 f + k`` holds the position
of vertex ``F[f, k]``); every interior edge (i, j) shared by faces f < g becomes a linkage. The
tile graph (tiles = nodes, linkages = edges) is what auto-cutting keeps connected.

Example
-------
>>> from freeshell_fab.flatten.initial import initial_map
>>> V, F = make_example("hemisphere")
>>> graph = build_tile_graph(V, F)
>>> graph.link_faces.shape, round(float(graph.dihedral_deg.max()), 1)
((2657, 2), 6.2)
>>> split_tiles(initial_map(V, F), F).shape     # (m, 3, 2) mm
(1823, 3, 2)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from freeshell_fab.errors import LayoutError


@dataclass(frozen=True)
class TileGraph:
    """Tiles and linkages of a target mesh (all lengths in mm, angles in degrees).

    ``link_faces`` (L, 2) tiles f < g; ``link_vertices`` (L, 2) the shared edge (i, j);
    ``copies`` (L, 2, 2) corner ids: ``copies[l, 0] = (corner of i in f, corner of i in g)``,
    ``copies[l, 1]`` the same for j (the paper's short edges e_im, e_jk); ``diagonals`` (L, 2, 2)
    the hypotenuses (i in f, j in g) and (j in f, i in g); ``apexes`` (L, 2) the corners opposite
    the shared edge in f and g; ``fan_pairs`` (P, 2) the other pairs of corners that copy one mesh
    vertex (tiles sharing only that vertex, or across a linkage's diagonal); ``apex_along_mm``,
    ``apex_height_mm`` (L, 2) where each apex sits in its own tile's plane: along the edge from i,
    and its distance from the edge line. ``edge_mm`` (L,) the 3D edge length,
    ``dihedral_deg`` (L,) the angle between the face normals, ``chord_mm`` (L,) |c_f - c_g| in 3D,
    ``across_mm`` (L,) the in-plane distances of both centroids to the edge line, summed,
    ``along_mm`` (L,) the offset of the centroids along the edge. ``canonical`` (m, 3, 2) each
    target triangle laid flat (counter-clockwise), ``tile_edges_mm`` (m, 3) the lengths of
    corner pairs (0,1), (1,2), (2,0), ``mean_edge_mm`` the mean over unique mesh edges.
    """

    faces: np.ndarray
    link_faces: np.ndarray
    link_vertices: np.ndarray
    copies: np.ndarray
    diagonals: np.ndarray
    apexes: np.ndarray
    apex_along_mm: np.ndarray
    apex_height_mm: np.ndarray
    fan_pairs: np.ndarray
    edge_mm: np.ndarray
    dihedral_deg: np.ndarray
    chord_mm: np.ndarray
    across_mm: np.ndarray
    along_mm: np.ndarray
    canonical: np.ndarray
    tile_edges_mm: np.ndarray
    mean_edge_mm: float

    @property
    def n_tiles(self) -> int:
        return int(self.faces.shape[0])

    @property
    def n_links(self) -> int:
        return int(self.link_faces.shape[0])


def canonical_triangles(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Each 3D triangle laid flat in its own plane: (m, 3, 2) mm, corner 0 at the origin,
    corner 1 on +x, corner 2 above (counter-clockwise). Congruent to the 3D triangle.

    >>> canonical_triangles(np.eye(3), np.array([[0, 1, 2]]))[0, 1]
    array([1.41421356, 0.        ])
    """
    p0, p1, p2 = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    e1, e2 = p1 - p0, p2 - p0
    l1 = np.linalg.norm(e1, axis=1)
    x2 = np.einsum("ij,ij->i", e1, e2) / l1
    y2 = np.linalg.norm(np.cross(e1, e2), axis=1) / l1
    out = np.zeros((F.shape[0], 3, 2))
    out[:, 1, 0] = l1
    out[:, 2, 0], out[:, 2, 1] = x2, y2
    return out


def build_tile_graph(V: np.ndarray, F: np.ndarray) -> TileGraph:
    """Linkages and per-linkage 3D geometry of a manifold triangle mesh.

    Input: V (n, 3) mm, F (m, 3) int. Output: :class:`TileGraph`. Raises LayoutError on an edge
    shared by more than two faces.

    >>> build_tile_graph(*make_example("hemisphere")).n_links     # = interior edges
    2657
    """
    V = np.asarray(V, dtype=float)
    F = np.asarray(F, dtype=np.int64)
    m = F.shape[0]
    a, b = F.reshape(-1), F[:, [1, 2, 0]].reshape(-1)  # half-edge 3f+k runs from corner k to k+1
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    order = np.lexsort((hi, lo))
    lo_s, hi_s = lo[order], hi[order]
    same = (lo_s[1:] == lo_s[:-1]) & (hi_s[1:] == hi_s[:-1])
    if np.any(same[1:] & same[:-1]):
        k = int(np.flatnonzero(same[1:] & same[:-1])[0])
        raise LayoutError(f"edge {lo_s[k]}-{hi_s[k]} is shared by more than two faces (non-manifold)")
    first = np.flatnonzero(same)
    h1, h2 = order[first], order[first + 1]
    f, g = h1 // 3, h2 // 3
    swap = f > g
    h1, h2 = np.where(swap, h2, h1), np.where(swap, h1, h2)
    f, g = h1 // 3, h2 // 3
    vi, vj = a[h1], b[h1]  # the edge as tile f runs it
    ci_f, cj_f = h1, 3 * f + (h1 % 3 + 1) % 3
    # corner ids of i and j in g: its half-edge runs j->i (consistent orientation) or i->j
    g_start, g_end = h2, 3 * g + (h2 % 3 + 1) % 3
    consistent = a[h2] == vj
    ci_g = np.where(consistent, g_end, g_start)
    cj_g = np.where(consistent, g_start, g_end)

    copies = np.stack([np.stack([ci_f, ci_g], 1), np.stack([cj_f, cj_g], 1)], 1)
    # the corner of a tile that is neither i nor j: ids of a tile's corners sum to 9 f + 3
    apexes = np.stack([9 * f + 3 - ci_f - cj_f, 9 * g + 3 - ci_g - cj_g], 1)
    diagonals = np.stack([np.stack([ci_f, cj_g], 1), np.stack([cj_f, ci_g], 1)], 1)

    Pi, Pj = V[vi], V[vj]
    edge = Pj - Pi
    edge_len = np.linalg.norm(edge, axis=1)
    direction = edge / edge_len[:, None]
    cen = V[F].mean(axis=1)
    cf, cg = cen[f], cen[g]
    normals = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    nf, ng = normals[f], normals[g]
    # with inconsistent orientation a normal points the other way: compare the oriented pair
    ng = np.where(consistent[:, None], ng, -ng)
    dihedral = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", nf, ng), -1.0, 1.0)))
    rel_f, rel_g = cf - Pi, cg - Pi
    along_f, along_g = np.einsum("ij,ij->i", rel_f, direction), np.einsum("ij,ij->i", rel_g, direction)
    perp_f = np.linalg.norm(rel_f - along_f[:, None] * direction, axis=1)
    perp_g = np.linalg.norm(rel_g - along_g[:, None] * direction, axis=1)

    canonical = canonical_triangles(V, F)
    tile_edges = np.linalg.norm(canonical[:, [1, 2, 0]] - canonical, axis=2)
    unique_edges = np.concatenate([edge_len, np.linalg.norm(V[a] - V[b], axis=1)[_boundary_halfedges(order, same)]])
    return TileGraph(
        faces=F,
        link_faces=np.stack([f, g], 1),
        link_vertices=np.stack([vi, vj], 1),
        copies=copies,
        diagonals=diagonals,
        apexes=apexes,
        apex_along_mm=np.stack([3 * along_f - edge_len, 3 * along_g - edge_len], 1),
        apex_height_mm=np.stack([3 * perp_f, 3 * perp_g], 1),
        fan_pairs=_fan_pairs(a, copies),
        edge_mm=edge_len,
        dihedral_deg=dihedral,
        chord_mm=np.linalg.norm(cf - cg, axis=1),
        across_mm=perp_f + perp_g,
        along_mm=np.abs(along_f - along_g),
        canonical=canonical,
        tile_edges_mm=tile_edges,
        mean_edge_mm=float(unique_edges.mean()) if m else 0.0,
    )


def _boundary_halfedges(order: np.ndarray, same: np.ndarray) -> np.ndarray:
    """Half-edge ids that have no twin (boundary edges), from the sorted pairing."""
    paired = np.zeros(order.size, dtype=bool)
    paired[np.flatnonzero(same)] = True
    paired[np.flatnonzero(same) + 1] = True
    return order[~paired]


def _fan_pairs(corner_vertex: np.ndarray, copies: np.ndarray) -> np.ndarray:
    """All pairs of corners copying the same vertex, minus the linkage copies: (P, 2).

    Corners are sorted by vertex; shifting the sorted list by 1, 2, ... up to the largest valence
    pairs every corner with the later corners of its vertex (a loop over valences, not faces)."""
    order = np.argsort(corner_vertex, kind="stable")
    v = corner_vertex[order]
    pairs = []
    for shift in range(1, int(np.bincount(v).max()) if v.size else 1):
        same = v[shift:] == v[:-shift]
        if not same.any():
            break
        pairs.append(np.stack([order[:-shift][same], order[shift:][same]], 1))
    if not pairs:
        return np.zeros((0, 2), dtype=np.int64)
    pairs = np.sort(np.concatenate(pairs), axis=1)
    n = corner_vertex.size
    linked = np.sort(copies.reshape(-1, 2), axis=1)
    keep = ~np.isin(pairs[:, 0] * n + pairs[:, 1], linked[:, 0] * n + linked[:, 1])
    return pairs[keep]


def split_tiles(UV: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Give every face its own corners: (m, 3, 2) = UV[F] (mm).

    >>> split_tiles(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]), np.array([[0, 1, 2], [1, 3, 2]]))[1]
    array([[1., 0.],
           [1., 1.],
           [0., 1.]])
    """
    return np.asarray(UV, dtype=float)[np.asarray(F)].copy()
