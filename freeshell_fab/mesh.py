"""Mesh intake: load, validate, scale and uniformly remesh the target shell (units: mm).

The first pipeline stage. :func:`prepare_mesh` turns a mesh file into a :class:`PreparedMesh`: one
open, manifold, connected triangle mesh in mm whose edges are about the printable tile size
(the paper's models have 12-14 mm edges). Every problem with the input is a one-line
:class:`~freeshell_fab.errors.MeshError` naming the file and what is wrong.

Remeshing uses gpytoolbox's Botsch-Kobbelt ``remesh_botsch``, which keeps boundary vertices fixed.
So: large scans are first decimated (trimesh's quadric decimation) so remeshing takes a fraction
of a second; a first pass remeshes the interior; the boundary is then resampled to the target
length (short boundary edges collapsed unless at corners or tight bends, long ones split, every
boundary vertex snapped onto the input boundary polyline and slid to even arc-length spacing);
a second pass remeshes the interior against that boundary; Delaunay flips and a relaxation onto
the input surface (libigl closest points) remove the slivers the fixed boundary leaves.

Example
-------
>>> prepared = prepare_mesh("face.obj", MeshOptions(size_mm=200, faces=250))
>>> prepared.stats.faces, prepared.stats.boundary_loops
(248, 1)
>>> save_mesh("face-250.obj", prepared.vertices, prepared.faces)
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict

from freeshell_fab.errors import MeshError
from freeshell_fab.fileio import atomic_path
from freeshell_fab.progress import ProgressCallback, no_progress

DEFAULT_EDGE_MM = 12.0
FORMATS = (".obj", ".stl", ".ply", ".off", ".3mf")
# Remeshing sees at most this many input faces per output face: enough detail for the projection,
# few enough that remesh_botsch stays fast on 50k-face scans.
_DECIMATE_RATIO = 20
_DECIMATE_MIN_FACES = 2000
_MAX_FACES = 200_000
_MIN_FACES = 8
# Botsch-Kobbelt thresholds: an edge is too long above 4/3 h and too short below 4/5 h.
_LONG, _SHORT = 4.0 / 3.0, 4.0 / 5.0
# Boundary corners sharper than this (turning angle, degrees) are kept when coarsening.
_CORNER_DEG = 35.0
# Boundary vertices are only removed where the new chord stays this close (x h) to the boundary.
_SAGITTA = 0.1


@dataclass(frozen=True)
class MeshOptions:
    """Settings of the mesh stage.

    ``size_mm`` scales the mesh so the longest bounding-box side is that many mm; ``scale``
    multiplies the coordinates (give at most one; without either, input units are mm).
    ``edge_mm`` (default 12 mm) or ``faces`` (approximate count) set the remeshing target;
    ``remesh=False`` keeps the mesh's own triangles.

    >>> MeshOptions(size_mm=200, faces=250)
    MeshOptions(size_mm=200, scale=None, edge_mm=None, faces=250, remesh=True)
    """

    size_mm: float | None = None
    scale: float | None = None
    edge_mm: float | None = None
    faces: int | None = None
    remesh: bool = True

    def __post_init__(self) -> None:
        if self.size_mm is not None and self.scale is not None:
            raise MeshError("give either --size or --scale, not both")
        if self.edge_mm is not None and self.faces is not None:
            raise MeshError("give either --edge or --faces, not both")
        if not self.remesh and (self.edge_mm is not None or self.faces is not None):
            raise MeshError("--no-remesh keeps the mesh as it is: drop --edge/--faces")
        for field, option, value in (("size_mm", "--size", self.size_mm), ("scale", "--scale", self.scale),
                                     ("edge_mm", "--edge", self.edge_mm)):
            if value is not None and not (math.isfinite(value) and value > 0):
                raise MeshError(f"{option} ({field}) must be a positive number, got {value}")
        if self.faces is not None and self.faces < _MIN_FACES:
            raise MeshError(f"--faces (faces) must be at least {_MIN_FACES}, got {self.faces}")


class MeshStats(BaseModel):
    """Summary of a prepared mesh (lengths in mm, area in mm^2)."""

    model_config = ConfigDict(frozen=True)
    faces: int
    vertices: int
    boundary_loops: int
    mean_edge_mm: float
    edge_spread: float  # std / mean of the edge lengths
    min_edge_mm: float
    max_edge_mm: float
    area_mm2: float
    bbox_mm: tuple[float, float, float]


@dataclass(frozen=True)
class PreparedMesh:
    """The mesh stage's result: ``vertices`` (n, 3) float64 mm, ``faces`` (m, 3) int64."""

    vertices: np.ndarray
    faces: np.ndarray
    source: str
    stats: MeshStats


# --------------------------------------------------------------------------------------------
# Loading and validation


def load_mesh(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read OBJ, STL, PLY, OFF or 3MF as one triangle mesh with duplicate vertices merged.

    Returns ``V`` (n, 3) float64 in the file's units and ``F`` (m, 3) int64. Raises MeshError
    for a missing, empty, unsupported or unreadable file, or one without triangles. The mesh is
    not validated further: see :func:`check_mesh`.

    >>> V, F = load_mesh("lilium.obj")
    >>> V.shape, F.shape
    ((3389, 3), (6590, 3))
    """
    import trimesh

    path = Path(path)
    if not path.exists():
        raise MeshError(f"{path}: no such file")
    if not path.is_file():
        raise MeshError(f"{path}: not a file")
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise MeshError(f"{path}: unsupported mesh format '{path.suffix}' (use {', '.join(FORMATS)})")
    if path.stat().st_size == 0:
        raise MeshError(f"{path}: empty file")
    try:
        mesh = trimesh.load(path, file_type=suffix[1:], force="mesh", process=False)
    except Exception as error:  # trimesh raises many types for corrupt files
        reason = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise MeshError(f"{path}: unreadable {suffix[1:].upper()} file ({reason})") from None
    faces = getattr(mesh, "faces", None)
    if faces is None or len(faces) == 0:
        raise MeshError(f"{path}: no triangles in the file")
    V = np.asarray(mesh.vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    if F.ndim != 2 or F.shape[1] != 3 or F.min() < 0 or F.max() >= len(V):
        raise MeshError(f"{path}: faces refer to vertices that do not exist")
    if not np.isfinite(V).all():
        bad = np.flatnonzero(~np.isfinite(V).all(axis=1))
        raise MeshError(f"{path}: {len(bad)} vertices have NaN or infinite coordinates (first: vertex {bad[0]})")
    return merge_vertices(V, F)


def merge_vertices(V: np.ndarray, F: np.ndarray, tolerance_mm: float = 1e-8) -> tuple[np.ndarray, np.ndarray]:
    """Merge vertices closer than about ``tolerance_mm`` (relative to the bbox) and drop unused ones.

    Input and output: ``V`` (n, 3) float64, ``F`` (m, 3) int64. Faces keep their order.

    >>> V, F = merge_vertices(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 1, 0.0]]), np.array([[0, 1, 2], [1, 3, 0]]))
    >>> len(V), F[1].tolist()
    (3, [1, 2, 0])
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    used = np.unique(F)
    # Quantise on a grid of the tolerance relative to the mesh size, like trimesh's merge.
    scale = max(float(np.ptp(V[used], axis=0).max()), 1e-300)
    keys = np.round(V / (scale * tolerance_mm)).astype(np.int64)
    first, inverse, _ = _unique_rows(keys)
    # Number the merged vertices in file order, so messages and callers see familiar indices.
    rank = np.empty(len(first), dtype=np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(len(first))
    first = np.sort(first)
    F = rank[inverse][F]
    kept = np.unique(F)
    remap = np.full(len(first), -1, dtype=np.int64)
    remap[kept] = np.arange(len(kept))
    return V[first[kept]], remap[F]


def _unique_rows(A: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unique rows of an integer array: (index of each row's first copy, inverse, counts).

    A lexsort, several times faster than ``np.unique(axis=0)`` on large meshes."""
    order = np.lexsort(A.T[::-1])
    sorted_rows = A[order]
    new = np.ones(len(A), dtype=bool)
    new[1:] = (sorted_rows[1:] != sorted_rows[:-1]).any(axis=1)
    group = np.cumsum(new) - 1
    inverse = np.empty(len(A), dtype=np.int64)
    inverse[order] = group
    starts = np.flatnonzero(new)
    counts = np.diff(np.append(starts, len(A)))
    return order[starts], inverse, counts


def _edges(F: np.ndarray) -> np.ndarray:
    """Directed half-edges (3m, 2): row 3f+k is the edge from corner k to corner k+1 of face f."""
    return np.stack([F, np.roll(F, -1, axis=1)], axis=2).reshape(-1, 2)


def _edge_faces(F: np.ndarray):
    """Unique undirected edges (e, 2), the inverse map of each half-edge, and face counts per edge."""
    half = _edges(F)
    lo, hi = half.min(axis=1), half.max(axis=1)
    keys, inverse, counts = np.unique(lo * (int(F.max()) + 1) + hi, return_inverse=True, return_counts=True)
    edges = np.stack(np.divmod(keys, int(F.max()) + 1), axis=1)
    return half, edges, inverse.reshape(-1), counts


def boundary_edges(F: np.ndarray) -> np.ndarray:
    """Boundary half-edges (b, 2) of a manifold mesh, oriented as in their face.

    >>> boundary_edges(np.array([[0, 1, 2]])).tolist()
    [[0, 1], [1, 2], [2, 0]]
    """
    half, _, inverse, counts = _edge_faces(F)
    return half[counts[inverse] == 1]


def boundary_loops(F: np.ndarray) -> list[np.ndarray]:
    """The boundary loops of a manifold mesh, each an array of vertex indices in face order.

    >>> [loop.tolist() for loop in boundary_loops(np.array([[0, 1, 2], [0, 2, 3]]))]
    [[0, 1, 2, 3]]
    """
    be = boundary_edges(F)
    if len(be) == 0:
        return []
    nxt = dict(zip(be[:, 0].tolist(), be[:, 1].tolist()))
    loops, seen = [], set()
    for start in be[:, 0].tolist():
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen:
            seen.add(v)
            loop.append(v)
            v = nxt[v]
        loops.append(np.array(loop, dtype=np.int64))
    return loops


def _component_count(n: int, F: np.ndarray) -> tuple[int, np.ndarray]:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    half = _edges(F)
    graph = coo_matrix((np.ones(len(half)), (half[:, 0], half[:, 1])), shape=(n, n))
    return connected_components(graph, directed=False)


def _nonmanifold_vertices(n: int, F: np.ndarray) -> np.ndarray:
    """Vertices whose faces form more than one fan (a bow-tie): corners joined across shared edges."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    half, _, inverse, counts = _edge_faces(F)
    m = len(F)
    # Corner (f, k) has id 3f+k; half-edge 3f+k starts at corner k and ends at corner k+1.
    start = np.arange(3 * m)
    end = (start // 3) * 3 + (start % 3 + 1) % 3
    interior = np.flatnonzero(counts[inverse] == 2)
    order = interior[np.argsort(inverse[interior], kind="stable")]
    a, b = order[0::2], order[1::2]  # the two half-edges of each interior edge (opposite directions)
    rows = np.concatenate([start[a], end[a]])
    cols = np.concatenate([end[b], start[b]])
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(3 * m, 3 * m))
    _, label = connected_components(graph, directed=False)
    fans = np.divmod(np.unique(F.reshape(-1) * (3 * m) + label), 3 * m)[0]
    return np.flatnonzero(np.bincount(fans, minlength=n) > 1)


def check_mesh(V: np.ndarray, F: np.ndarray, name: str = "mesh") -> None:
    """Raise MeshError unless ``(V, F)`` is a usable FreeShell target.

    A usable target has finite coordinates, no degenerate faces, only manifold and consistently
    oriented edges, no bow-tie vertices, one connected component and at least one boundary loop
    (an open shell). ``name`` (usually the file) starts the one-line message.

    >>> check_mesh(np.eye(3), np.array([[0, 1, 2]]), "tri.obj")
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if len(F) == 0:
        raise MeshError(f"{name}: no triangles")
    if not np.isfinite(V).all():
        bad = np.flatnonzero(~np.isfinite(V).all(axis=1))
        raise MeshError(f"{name}: {len(bad)} vertices have NaN or infinite coordinates (first: vertex {bad[0]})")
    diag = float(np.linalg.norm(np.ptp(V[F.reshape(-1)], axis=0)))
    double_area = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    repeated = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 2] == F[:, 0])
    degenerate = np.flatnonzero(repeated | (double_area <= 1e-12 * diag * diag))
    if len(degenerate):
        raise MeshError(f"{name}: {len(degenerate)} degenerate faces with zero area (first: face {degenerate[0]})")
    half, edges, inverse, counts = _edge_faces(F)
    over = np.flatnonzero(counts > 2)
    if len(over):
        i, j = edges[over[0]]
        raise MeshError(f"{name}: {len(over)} non-manifold edges shared by more than two faces (first: vertices {i}-{j})")
    # Two faces of a manifold edge must traverse it in opposite directions.
    first, _, directed_counts = _unique_rows(half)
    flipped = half[first[directed_counts > 1]]
    if len(flipped):
        i, j = flipped[0]
        raise MeshError(f"{name}: faces are not consistently oriented ({len(flipped)} edges, first: vertices {i}-{j})")
    bowties = _nonmanifold_vertices(len(V), F)
    if len(bowties):
        raise MeshError(f"{name}: {len(bowties)} non-manifold vertices where separate fans of faces meet (first: vertex {bowties[0]})")
    used = np.zeros(len(V), dtype=bool)
    used[F.reshape(-1)] = True
    count, label = _component_count(len(V), F)
    count -= int((~used).sum())  # unused vertices are components of their own
    if count > 1:
        sizes = np.bincount(label[F[:, 0]])
        raise MeshError(f"{name}: {count} separate pieces (largest has {sizes.max()} of {len(F)} faces); "
                        "FreeShell needs one connected shell")
    if not (counts == 1).any():
        raise MeshError(f"{name}: closed surface without a boundary; FreeShell needs an open shell with at least one boundary loop")


# --------------------------------------------------------------------------------------------
# Measures


def edge_lengths(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Lengths (mm) of the unique undirected edges of ``(V, F)``.

    >>> edge_lengths(np.eye(3), np.array([[0, 1, 2]])).round(3).tolist()
    [1.414, 1.414, 1.414]
    """
    _, edges, _, _ = _edge_faces(np.asarray(F, dtype=np.int64))
    return np.linalg.norm(V[edges[:, 1]] - V[edges[:, 0]], axis=1)


def surface_area(V: np.ndarray, F: np.ndarray) -> float:
    """Total area (mm^2) of the triangles.

    >>> surface_area(np.eye(3), np.array([[0, 1, 2]]))
    0.8660254037844386
    """
    return float(0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1).sum())


def mesh_stats(V: np.ndarray, F: np.ndarray) -> MeshStats:
    """Face and vertex counts, boundary loops, edge-length statistics (mm), area (mm^2) and bbox (mm).

    >>> mesh_stats(np.eye(3), np.array([[0, 1, 2]])).boundary_loops
    1
    """
    lengths = edge_lengths(V, F)
    mean = float(lengths.mean())
    return MeshStats(
        faces=len(F),
        vertices=len(V),
        boundary_loops=len(boundary_loops(F)),
        mean_edge_mm=mean,
        edge_spread=float(lengths.std() / mean),
        min_edge_mm=float(lengths.min()),
        max_edge_mm=float(lengths.max()),
        area_mm2=surface_area(V, F),
        bbox_mm=tuple(float(x) for x in np.ptp(V, axis=0)),
    )


def scale_mesh(V: np.ndarray, size_mm: float | None = None, scale: float | None = None) -> np.ndarray:
    """Scale about the origin: longest bounding-box side to ``size_mm``, or by the factor ``scale``.

    >>> scale_mesh(np.array([[0, 0, 0], [2, 1, 0.0]]), size_mm=10).tolist()
    [[0.0, 0.0, 0.0], [10.0, 5.0, 0.0]]
    """
    if size_mm is not None and scale is not None:
        raise MeshError("give either --size or --scale, not both")
    if size_mm is not None:
        scale = size_mm / float(np.ptp(V, axis=0).max())
    return V * scale if scale is not None else V.copy()


def distance_to_polylines(points: np.ndarray, segments: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distance (mm) from each point (p, 3) to the nearest of the segments (s, 2, 3), that nearest
    point (p, 3) and the index of its segment (p,).

    >>> distance_to_polylines(np.array([[0.5, 1, 0]]), np.array([[[0, 0, 0], [1, 0, 0.0]]]))[0].tolist()
    [1.0]
    """
    A, D = segments[:, 0], segments[:, 1] - segments[:, 0]
    dd = np.maximum((D * D).sum(axis=1), 1e-300)
    best = np.full(len(points), np.inf)
    nearest = np.zeros_like(points)
    index = np.zeros(len(points), dtype=np.int64)
    chunk = max(1, 2_000_000 // max(len(segments), 1))  # bound the (points x segments) temporaries
    for lo in range(0, len(points), chunk):
        P = points[lo:lo + chunk, None, :]
        t = np.clip(((P - A) * D).sum(axis=2) / dd, 0.0, 1.0)
        Q = A + t[..., None] * D
        dist = np.linalg.norm(P - Q, axis=2)
        k = dist.argmin(axis=1)
        rows = np.arange(len(k))
        best[lo:lo + chunk] = dist[rows, k]
        nearest[lo:lo + chunk] = Q[rows, k]
        index[lo:lo + chunk] = k
    return best, nearest, index


def boundary_segments(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """The boundary polyline of ``(V, F)`` as segments (b, 2, 3) in mm.

    >>> boundary_segments(np.eye(3), np.array([[0, 1, 2]])).shape
    (3, 2, 3)
    """
    return V[boundary_edges(F)]


# --------------------------------------------------------------------------------------------
# Remeshing


def edge_for_faces(area_mm2: float, faces: int) -> float:
    """Edge length (mm) of ``faces`` equilateral triangles covering ``area_mm2``: A = N sqrt(3)/4 e^2.

    >>> round(edge_for_faces(10000.0, 160), 2)
    12.01
    """
    return math.sqrt(4.0 * area_mm2 / (math.sqrt(3.0) * faces))


def _vertex_faces(n: int, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """CSR vertex -> incident faces: faces of v are ``order[start[v]:start[v + 1]] // 3``."""
    flat = F.reshape(-1)
    order = np.argsort(flat, kind="stable")
    start = np.searchsorted(flat[order], np.arange(n + 1))
    return order // 3, start


def _split_long_boundary_edges(V: np.ndarray, F: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Split boundary edges longer than 4/3 h into equal pieces, fanning their face to the opposite corner."""
    half, _, inverse, counts = _edge_faces(F)
    boundary = np.flatnonzero(counts[inverse] == 1)
    a, b = half[boundary, 0], half[boundary, 1]
    length = np.linalg.norm(V[b] - V[a], axis=1)
    long_edges = boundary[length > _LONG * h]
    # One split per face per pass keeps the fans simple; a face with two long boundary edges gets
    # its second one split in the next pass.
    _, first = np.unique(long_edges // 3, return_index=True)
    long_edges = long_edges[first]
    if len(long_edges) == 0:
        return V, F
    new_V, new_F, drop = [V], [], long_edges // 3
    n = len(V)
    for he in long_edges.tolist():  # few edges: only coarse input boundaries have any
        f, k = divmod(he, 3)
        i, j, c = F[f, k], F[f, (k + 1) % 3], F[f, (k + 2) % 3]
        pieces = int(math.ceil(np.linalg.norm(V[j] - V[i]) / h))
        t = np.arange(1, pieces)[:, None] / pieces
        new_V.append(V[i] + t * (V[j] - V[i]))
        chain = np.concatenate([[i], np.arange(n, n + pieces - 1), [j]])
        new_F.append(np.stack([chain[:-1], chain[1:], np.full(pieces, c)], axis=1))
        n += pieces - 1
    keep = np.ones(len(F), dtype=bool)
    keep[drop] = False
    return np.concatenate(new_V), np.concatenate([F[keep]] + new_F).astype(np.int64)


def _coarsen_boundary(V: np.ndarray, F: np.ndarray, h: float) -> np.ndarray:
    """Collapse boundary vertices onto a boundary neighbour until boundary edges are about h long.

    A vertex u is removed when one of its boundary edges is shorter than 4/5 h, the merged edge
    stays below 4/3 h and within 0.1 h of u (the sagitta), u is not a sharp corner, the collapse keeps the mesh manifold (the link
    condition) and no face around u flips. Collapses are done in rounds of independent vertices.
    Returns the new faces (vertices are only ever removed, so V is unchanged and stays exact).
    """
    F = F.copy()
    for _ in range(64):
        be = boundary_edges(F)
        n = len(V)
        nxt = np.full(n, -1)
        prv = np.full(n, -1)
        nxt[be[:, 0]] = be[:, 1]
        prv[be[:, 1]] = be[:, 0]
        u = be[:, 0]
        p, q = prv[u], nxt[u]
        l_prev = np.linalg.norm(V[u] - V[p], axis=1)
        l_next = np.linalg.norm(V[q] - V[u], axis=1)
        merged = np.linalg.norm(V[q] - V[p], axis=1)
        d1, d2 = V[u] - V[p], V[q] - V[u]
        cos_turn = (d1 * d2).sum(axis=1) / np.maximum(l_prev * l_next, 1e-300)
        # Sagitta: the distance from u to the new chord p-q; bounding it keeps more vertices
        # where the boundary bends tightly (eye holes), so its faces do not turn into slivers.
        sagitta = np.linalg.norm(np.cross(V[u] - V[p], V[q] - V[p]), axis=1) / np.maximum(merged, 1e-300)
        candidate = (np.minimum(l_prev, l_next) < _SHORT * h) & (merged < _LONG * h) \
            & (cos_turn > math.cos(math.radians(_CORNER_DEG))) & (sagitta < _SAGITTA * h)
        order = np.flatnonzero(candidate)
        if len(order) == 0:
            break
        order = order[np.argsort(np.minimum(l_prev, l_next)[order], kind="stable")]
        vf, start = _vertex_faces(n, F)
        alive = np.ones(len(F), dtype=bool)
        locked = np.zeros(n, dtype=bool)
        # Locked rings allow one removal per round in loops of up to 5 vertices, so a loop of
        # 4 or more never drops below 3.
        loop_size = _loop_sizes(n, be)
        done = 0
        for k in order.tolist():  # greedy independent set: a few hundred boundary vertices at most
            uk = int(u[k])
            faces_u = vf[start[uk]:start[uk + 1]]
            ring = np.unique(F[faces_u])
            if locked[ring].any() or loop_size[uk] <= 3:
                continue
            target = int(p[k]) if l_prev[k] <= l_next[k] else int(q[k])
            faces_t = vf[start[target]:start[target + 1]]
            shared = np.intersect1d(faces_u, faces_t)
            if len(shared) != 1:
                continue
            common = np.intersect1d(ring, np.unique(F[faces_t]))
            opposite = np.setdiff1d(F[shared[0]], [uk, target])
            if not np.array_equal(np.setdiff1d(common, [uk, target]), opposite):
                continue  # link condition fails: the collapse would pinch the mesh
            moved = faces_u[faces_u != shared[0]]
            old = F[moved]
            new = np.where(old == uk, target, old)
            n_old = np.cross(V[old[:, 1]] - V[old[:, 0]], V[old[:, 2]] - V[old[:, 0]])
            n_new = np.cross(V[new[:, 1]] - V[new[:, 0]], V[new[:, 2]] - V[new[:, 0]])
            a_old = np.linalg.norm(n_old, axis=1)
            a_new = np.linalg.norm(n_new, axis=1)
            if (a_new < 1e-3 * h * h).any() or ((n_old * n_new).sum(axis=1) < 0.3 * a_old * a_new).any():
                continue  # a face would flip or collapse
            F[moved] = new
            alive[shared[0]] = False
            locked[ring] = True
            locked[np.unique(F[faces_t])] = True
            done += 1
        F = F[alive]
        if done == 0:
            break
    return F


def _loop_sizes(n: int, be: np.ndarray) -> np.ndarray:
    """For each boundary vertex, the number of vertices of its boundary loop (0 elsewhere)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    graph = coo_matrix((np.ones(len(be)), (be[:, 0], be[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    on = np.zeros(n, dtype=bool)
    on[be[:, 0]] = True
    sizes = np.bincount(label[on], minlength=label.max() + 1)
    out = np.zeros(n, dtype=np.int64)
    out[on] = sizes[label[on]]
    return out


def _botsch(V: np.ndarray, F: np.ndarray, h: float, iterations: int = 10) -> tuple[np.ndarray, np.ndarray]:
    import gpytoolbox

    U, G = gpytoolbox.remesh_botsch(np.ascontiguousarray(V, dtype=np.float64),
                                    np.ascontiguousarray(F, dtype=np.int32), iterations, float(h), True)
    # remesh_botsch can return split (duplicate) vertices: merge them before any adjacency.
    return merge_vertices(np.asarray(U, dtype=np.float64), np.asarray(G, dtype=np.int64))


def _decimate(V: np.ndarray, F: np.ndarray, faces: int, loops: int) -> tuple[np.ndarray, np.ndarray]:
    """Quadric decimation to about ``faces`` faces, or the input when decimation breaks the topology."""
    import trimesh

    mesh = trimesh.Trimesh(V, F, process=False)
    try:
        small = mesh.simplify_quadric_decimation(face_count=int(faces))
        Vd, Fd = merge_vertices(np.asarray(small.vertices, dtype=np.float64), np.asarray(small.faces, dtype=np.int64))
        check_mesh(Vd, Fd)
    except (MeshError, ValueError):
        return V, F  # some decimators return empty or broken meshes on scans: remesh the original
    if len(boundary_loops(Fd)) != loops:
        return V, F
    return Vd, Fd


def _delaunay_flips(U: np.ndarray, G: np.ndarray, rounds: int = 8) -> np.ndarray:
    """Flip interior edges whose two opposite angles sum to more than pi (Delaunay flips).

    remesh_botsch flips edges for valence only; around tightly bent boundaries that leaves faces
    with an angle near 180 degrees at a boundary vertex. A flip is taken only when both new faces
    keep the orientation and the new edge does not exist yet. Returns the new faces."""
    G = G.copy()
    for _ in range(rounds):
        half, edges, inverse, counts = _edge_faces(G)
        interior = np.flatnonzero(counts[inverse] == 2)
        order = interior[np.argsort(inverse[interior], kind="stable")]
        first, second = order[0::2], order[1::2]  # the two half-edges of each interior edge
        f, g = first // 3, second // 3
        b = G[f, (first % 3 + 2) % 3]  # the corner opposite the edge in f
        d = G[g, (second % 3 + 2) % 3]
        a, c = half[first, 0], half[first, 1]

        def angle(at, p, q):
            u, v = U[p] - U[at], U[q] - U[at]
            return np.arctan2(np.linalg.norm(np.cross(u, v), axis=1), (u * v).sum(axis=1))

        excess = angle(b, a, c) + angle(d, a, c) - math.pi
        candidates = np.flatnonzero(excess > 1e-3)
        if len(candidates) == 0:
            break
        existing = set((edges[:, 0] * len(U) + edges[:, 1]).tolist())
        touched = np.zeros(len(G), dtype=bool)
        flipped = 0
        for k in candidates[np.argsort(-excess[candidates])].tolist():  # a few dozen at most
            if touched[f[k]] or touched[g[k]]:
                continue
            key = min(b[k], d[k]) * len(U) + max(b[k], d[k])
            if key in existing:
                continue
            old = _face_normals(U, G[[f[k], g[k]]]).sum(axis=0)
            new = np.array([[a[k], d[k], b[k]], [d[k], c[k], b[k]]])
            if ((_face_normals(U, new) @ old) <= 0).any():
                continue  # the quad is not convex: the flip would fold it
            G[f[k]], G[g[k]] = new
            touched[[f[k], g[k]]] = True
            existing.add(key)
            flipped += 1
        if flipped == 0:
            break
    return G


def _smooth_onto_input(U: np.ndarray, G: np.ndarray, V: np.ndarray, F: np.ndarray, iterations: int = 3) -> np.ndarray:
    """Relax the interior vertices of ``(U, G)`` toward their neighbours' centroid, on the input surface.

    remesh_botsch projects onto the mesh it was given; after decimation and two passes that is
    not the input any more, so each step puts the vertices back on the input surface ``(V, F)``
    (closest points, libigl). The relaxation pulls interior vertices off the chords of tightly
    curved boundaries, where they would make slivers. A step that flips a face is not taken."""
    import igl
    from scipy.sparse import coo_matrix

    interior = np.ones(len(U), dtype=bool)
    interior[np.unique(boundary_edges(G))] = False
    half = _edges(G)
    adjacency = coo_matrix((np.ones(len(half)), (half[:, 0], half[:, 1])), shape=(len(U), len(U))).tocsr()
    adjacency = ((adjacency + adjacency.T) > 0).astype(np.float64)
    degree = np.asarray(adjacency.sum(axis=1)).ravel()
    reference = _face_normals(U, G)
    for step in range(iterations + 1):
        # Step 0 only projects; later steps first move halfway to the neighbours' centroid.
        moved = U.copy()
        if step:
            centroid = adjacency @ U / degree[:, None]
            moved[interior] = 0.5 * (U[interior] + centroid[interior])
        _, _, closest = igl.point_mesh_squared_distance(moved[interior], V, F)
        moved[interior] = closest
        after = _face_normals(moved, G)
        if ((reference * after).sum(axis=1) <= 0).any():
            break  # a thin fold of the input: keep the last good positions
        U = moved
    return U


def _face_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    return np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])


def _relax_boundary(V: np.ndarray, F: np.ndarray, polylines: list[np.ndarray]) -> np.ndarray:
    """Slide boundary vertices along the input boundary polylines to equal arc-length spacing.

    ``polylines`` are the input's closed boundary loops (k, 3). Sharp corners stay; the vertices
    between two corners (or around a loop without corners) are spaced evenly in arc length, so
    they stay exactly on the input polyline. Moves that would flip a face are undone."""
    V = V.copy()
    for loop in boundary_loops(F):
        points = V[loop]
        turn = _turning_cos(points)
        # Locate each vertex on the input loop it lies on: (arc length s, loop length L).
        best = None
        for poly in polylines:
            segments = np.stack([poly, np.roll(poly, -1, axis=0)], axis=1)
            dist, _, seg = distance_to_polylines(points, segments)
            if best is None or dist.max() < best[0]:
                best = (dist.max(), poly, segments, seg)
        _, poly, segments, seg = best
        lengths = np.linalg.norm(segments[:, 1] - segments[:, 0], axis=1)
        cum = np.concatenate([[0.0], np.cumsum(lengths)])
        total = cum[-1]
        s = cum[seg] + np.linalg.norm(points - segments[seg, 0], axis=1)
        fixed = np.flatnonzero(turn < math.cos(math.radians(_CORNER_DEG)))
        start = int(fixed[0]) if len(fixed) else 0
        order = np.roll(np.arange(len(loop)), -start)
        rel = np.mod(s[order] - s[start], total)
        rel[0] = 0.0
        if np.any(np.diff(rel) <= 0):
            continue  # the loop does not run along its polyline in order: leave it as it is
        anchors = np.union1d(np.mod(fixed - start, len(loop)), [0]).astype(np.int64)  # positions in order
        anchors_s = np.append(rel[anchors], total)
        bounds = np.append(anchors, len(order))
        target = rel.copy()
        for a in range(len(anchors)):  # spread the vertices between two anchors evenly
            idx = np.arange(bounds[a], bounds[a + 1])
            target[idx] = anchors_s[a] + (idx - bounds[a]) * (anchors_s[a + 1] - anchors_s[a]) / (bounds[a + 1] - bounds[a])
        before = _face_normals(V, F)
        for step in (1.0, 0.5, 0.25):
            # Moving every vertex the same fraction of the way keeps their order along the loop.
            new_s = np.mod(rel + step * (target - rel) + s[start], total)
            segment = np.clip(np.searchsorted(cum, new_s, side="right") - 1, 0, len(lengths) - 1)
            t = (new_s - cum[segment]) / np.maximum(lengths[segment], 1e-300)
            candidate = V.copy()
            candidate[loop[order]] = segments[segment, 0] + t[:, None] * (segments[segment, 1] - segments[segment, 0])
            after = _face_normals(candidate, F)
            if ((before * after).sum(axis=1) > 0.2 * np.linalg.norm(before, axis=1) * np.linalg.norm(after, axis=1)).all():
                V = candidate
                break
    return V


def _turning_cos(points: np.ndarray) -> np.ndarray:
    """Cosine of the turning angle at each vertex of a closed polygon (k, 3)."""
    d1 = points - np.roll(points, 1, axis=0)
    d2 = np.roll(points, -1, axis=0) - points
    return (d1 * d2).sum(axis=1) / np.maximum(np.linalg.norm(d1, axis=1) * np.linalg.norm(d2, axis=1), 1e-300)


def _remesh_once(V, F, h, polylines, report) -> tuple[np.ndarray, np.ndarray]:
    """Interior to h, boundary resampled to h on the input polyline, interior again to h."""
    V1, F1 = _botsch(V, F, h)
    report(0.4, "boundary")
    for _ in range(4):
        V2, F2 = _split_long_boundary_edges(V1, F1, h)
        if len(F2) == len(F1):
            break
        V1, F1 = V2, F2
    F1 = _coarsen_boundary(V1, F1, h)
    V1, F1 = merge_vertices(V1, F1)
    # Decimated or split boundary vertices may lie off the input boundary: snap them back on it.
    on = np.unique(boundary_edges(F1))
    V1 = V1.copy()
    segments = np.concatenate([np.stack([p, np.roll(p, -1, axis=0)], axis=1) for p in polylines])
    V1[on] = distance_to_polylines(V1[on], segments)[1]
    V1 = _relax_boundary(V1, F1, polylines)
    report(0.6, "interior")
    return _botsch(V1, F1, h)


def remesh(
    V: np.ndarray,
    F: np.ndarray,
    edge_mm: float | None = None,
    faces: int | None = None,
    name: str = "mesh",
    progress: ProgressCallback | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Uniformly remesh a valid open mesh (mm) to edges of ``edge_mm`` or to about ``faces`` faces.

    Inputs: ``V`` (n, 3) mm, ``F`` (m, 3); give ``edge_mm`` (default 12 mm) or ``faces``. The
    result is one manifold component without duplicate vertices whose boundary vertices lie on
    the input boundary polyline and whose edges are about the target length (spread ~0.15-0.3).
    A face-count target is met within ~10% (one correction pass). Raises MeshError naming
    ``name`` when the target is unreasonable for the mesh's area or remeshing breaks the mesh.

    >>> V, F = remesh(*examples.make_example("mask"), faces=241)
    >>> abs(len(F) - 241) < 25
    True
    """
    report = progress or no_progress
    if edge_mm is not None and faces is not None:
        raise MeshError("give either --edge or --faces, not both")
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    area = surface_area(V, F)
    h = edge_for_faces(area, faces) if faces is not None else float(edge_mm or DEFAULT_EDGE_MM)
    estimate = area / (math.sqrt(3.0) / 4.0 * h * h)
    if estimate > _MAX_FACES:
        raise MeshError(f"{name}: edge {h:.3g} mm is too small for {area / 100:.0f} cm^2 "
                        f"(about {estimate:.0f} faces, at most {_MAX_FACES}); use a larger --edge")
    if estimate < _MIN_FACES:
        raise MeshError(f"{name}: edge {h:.3g} mm is too long for {area / 100:.0f} cm^2 "
                        f"(about {estimate:.0f} faces, at least {_MIN_FACES}); use a smaller --edge or --size up")
    loops = len(boundary_loops(F))
    polylines = [V[loop] for loop in boundary_loops(F)]
    V_in, F_in = V, F
    budget = max(_DECIMATE_MIN_FACES, int(_DECIMATE_RATIO * estimate))
    if len(F) > 2 * budget:
        report(0.05, f"decimating {len(F)} faces")
        V, F = _decimate(V, F, budget, loops)
    report(0.2, "remeshing")
    U, G = _remesh_once(V, F, h, polylines, report)
    if faces is not None:
        # Open meshes and boundary rows make the equilateral estimate off by a few %: correct the
        # edge by sqrt(N / target) up to twice, keeping the closest count.
        last = len(G)  # face count of the last attempt, made with edge h
        for _ in range(2):
            if abs(len(G) - faces) <= 0.03 * faces:
                break
            report(0.7, "correcting the face count")
            h *= math.sqrt(last / faces)
            U2, G2 = _remesh_once(V, F, h, polylines, report)
            last = len(G2)
            if abs(len(G2) - faces) < abs(len(G) - faces):
                U, G = U2, G2
    G = _delaunay_flips(U, G)
    U = _smooth_onto_input(U, G, V_in, F_in)
    try:
        check_mesh(U, G, f"{name} after remeshing to {h:.3g} mm edges")
    except MeshError as error:
        raise MeshError(f"{error}; try a different --edge or --faces") from None
    if len(boundary_loops(G)) != loops:
        raise MeshError(f"{name}: remeshing to {h:.3g} mm edges changed the boundary loops from {loops} "
                        f"to {len(boundary_loops(G))} (a hole is narrower than the edge); use a smaller --edge")
    report(1.0, f"{len(G)} faces")
    return U, G


# --------------------------------------------------------------------------------------------
# The stage


def prepare_mesh(path: str | os.PathLike, options: MeshOptions | None = None,
                 progress: ProgressCallback | None = None) -> PreparedMesh:
    """Load, validate, scale and (unless ``options.remesh`` is False) remesh a mesh file.

    Returns a :class:`PreparedMesh` in mm with its :class:`MeshStats`. Raises MeshError with a
    one-line message naming ``path`` for every unusable input.

    >>> prepared = prepare_mesh("face.obj", MeshOptions(size_mm=200, faces=250))
    >>> prepared.stats.boundary_loops
    1
    """
    options = options or MeshOptions()
    report = progress or no_progress
    name = str(path)
    V, F = load_mesh(path)
    check_mesh(V, F, name)
    V = scale_mesh(V, options.size_mm, options.scale)
    # The first report comes after every validation (remesh checks its target first), so a bad
    # input fails before any progress is drawn.
    if options.remesh:
        V, F = remesh(V, F, options.edge_mm, options.faces, name=name,
                      progress=lambda fraction, message: report(0.1 + 0.9 * fraction, message))
    report(1.0, f"{len(F)} faces")
    return PreparedMesh(vertices=V, faces=F, source=name, stats=mesh_stats(V, F))


def save_mesh(path: str | os.PathLike, V: np.ndarray, F: np.ndarray) -> None:
    """Write ``(V, F)`` (mm) to ``path`` as OBJ, STL, PLY, OFF or 3MF (by extension), atomically.

    >>> save_mesh("target.obj", *examples.make_example("hemisphere"))
    """
    import trimesh

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise MeshError(f"{path}: cannot write mesh format '{path.suffix}' (use {', '.join(FORMATS)})")
    mesh = trimesh.Trimesh(np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64), process=False)
    kwargs = {"include_normals": False, "digits": 9} if suffix == ".obj" else {}
    with atomic_path(path) as tmp:
        mesh.export(tmp, file_type=suffix[1:], **kwargs)
