"""Mesh intake: load, validate, measure, scale and save a target shell (units: mm).

Every problem with the input is a one-line :class:`~freeshell_fab.errors.MeshError` naming the
file and what is wrong: missing, empty, unsupported or unreadable files, NaN coordinates,
degenerate faces, non-manifold edges or vertices, inconsistent orientation, several pieces, a
closed surface. :class:`MeshOptions` holds the mesh stage's settings.

Example
-------
>>> V, F = load_mesh("mask.obj")
>>> check_mesh(V, F, "mask.obj")
>>> mesh_stats(scale_mesh(V, size_mm=150), F).boundary_loops
3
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

DEFAULT_EDGE_MM = 12.0
FORMATS = (".obj", ".stl", ".ply", ".off", ".3mf")
#: the remeshing target's bounds (faces): more is too slow to flatten, fewer is no shell
MAX_FACES = 200_000
MIN_FACES = 8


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
        if self.faces is not None and self.faces < MIN_FACES:
            raise MeshError(f"--faces (faces) must be at least {MIN_FACES}, got {self.faces}")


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

    >>> V, F = load_mesh("mask.obj")
    >>> V.shape, F.shape
    ((1353, 3), (2521, 3))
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


def half_edges(F: np.ndarray) -> np.ndarray:
    """Directed half-edges (3m, 2): row 3f+k is the edge from corner k to corner k+1 of face f."""
    return np.stack([F, np.roll(F, -1, axis=1)], axis=2).reshape(-1, 2)


def undirected_edges(F: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The half-edges (3m, 2) of :func:`half_edges`, the unique undirected edges (e, 2) (lower
    vertex first), each half-edge's edge (3m,) and the faces per edge (e,): 1 on a boundary.

    >>> half, edges, inverse, counts = undirected_edges(np.array([[0, 1, 2], [0, 2, 3]]))
    >>> edges.tolist(), counts.tolist()
    ([[0, 1], [0, 2], [0, 3], [1, 2], [2, 3]], [1, 2, 1, 1, 1])
    """
    half = half_edges(F)
    lo, hi = half.min(axis=1), half.max(axis=1)
    keys, inverse, counts = np.unique(lo * (int(F.max()) + 1) + hi, return_inverse=True, return_counts=True)
    edges = np.stack(np.divmod(keys, int(F.max()) + 1), axis=1)
    return half, edges, inverse.reshape(-1), counts


def boundary_edges(F: np.ndarray) -> np.ndarray:
    """Boundary half-edges (b, 2) of a manifold mesh, oriented as in their face.

    >>> boundary_edges(np.array([[0, 1, 2]])).tolist()
    [[0, 1], [1, 2], [2, 0]]
    """
    half, _, inverse, counts = undirected_edges(F)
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

    half = half_edges(F)
    graph = coo_matrix((np.ones(len(half)), (half[:, 0], half[:, 1])), shape=(n, n))
    return connected_components(graph, directed=False)


def _nonmanifold_vertices(n: int, F: np.ndarray) -> np.ndarray:
    """Vertices whose faces form more than one fan (a bow-tie): corners joined across shared edges."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    half, _, inverse, counts = undirected_edges(F)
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
    half, edges, inverse, counts = undirected_edges(F)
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
    _, edges, _, _ = undirected_edges(np.asarray(F, dtype=np.int64))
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



def save_mesh(path: str | os.PathLike, V: np.ndarray, F: np.ndarray) -> None:
    """Write ``(V, F)`` (mm) to ``path`` as OBJ, STL, PLY, OFF or 3MF (by extension), atomically.

    >>> save_mesh("target.obj", *make_example("hemisphere"))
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
