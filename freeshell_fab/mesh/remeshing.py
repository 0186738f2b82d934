"""Uniform remeshing of an open target shell to a printable edge length (units: mm).

Uses gpytoolbox's Botsch-Kobbelt ``remesh_botsch``, which keeps boundary vertices fixed.
So: large scans are first decimated (trimesh's quadric decimation) so remeshing takes a fraction
of a second; a first pass remeshes the interior; the boundary is then resampled to the target
length (short boundary edges collapsed unless at corners or tight bends, long ones split, every
boundary vertex snapped onto the input boundary polyline and slid to even arc-length spacing);
a second pass remeshes the interior against that boundary; Delaunay flips and a relaxation onto
the input surface (libigl closest points) remove the slivers the fixed boundary leaves.

Example
-------
>>> V, F = remesh(*make_example("mask"), faces=241)
>>> abs(len(F) - 241) < 25
True
"""

from __future__ import annotations

import math

import numpy as np

from freeshell_fab.errors import MeshError
from freeshell_fab.mesh.intake import (
    DEFAULT_EDGE_MM,
    MAX_FACES,
    MIN_FACES,
    boundary_edges,
    boundary_loops,
    check_mesh,
    distance_to_polylines,
    half_edges,
    merge_vertices,
    surface_area,
    undirected_edges,
)
from freeshell_fab.progress import ProgressCallback, no_progress

# Remeshing sees at most this many input faces per output face: enough detail for the projection,
# few enough that remesh_botsch stays fast on 50k-face scans.
_DECIMATE_RATIO = 20
_DECIMATE_MIN_FACES = 2000
# Botsch-Kobbelt thresholds: an edge is too long above 4/3 h and too short below 4/5 h.
_LONG, _SHORT = 4.0 / 3.0, 4.0 / 5.0
# Boundary corners sharper than this (turning angle, degrees) are kept when coarsening.
_CORNER_DEG = 35.0
# Boundary vertices are only removed where the new chord stays this close (x h) to the boundary.
_SAGITTA = 0.1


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
    half, _, inverse, counts = undirected_edges(F)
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
        half, edges, inverse, counts = undirected_edges(G)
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
    half = half_edges(G)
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

    >>> V, F = remesh(*make_example("mask"), faces=241)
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
    if estimate > MAX_FACES:
        raise MeshError(f"{name}: edge {h:.3g} mm is too small for {area / 100:.0f} cm^2 "
                        f"(about {estimate:.0f} faces, at most {MAX_FACES}); use a larger --edge")
    if estimate < MIN_FACES:
        raise MeshError(f"{name}: edge {h:.3g} mm is too long for {area / 100:.0f} cm^2 "
                        f"(about {estimate:.0f} faces, at least {MIN_FACES}); use a smaller --edge or --size up")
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
