"""Initial 2D map of the target mesh: harmonic disc map scaled to the surface area, then ARAP.

The FreeShell paper starts its discrete flattening from a conformal-like map; ARAP (Sorkine and
Alexa 2007) from a harmonic start keeps the triangles close to their 3D shape, which is what the
rigid tiles need. The harmonic map is scaled to the surface's area first: libigl's ARAP started
from the unit circle flips triangles on meshes measured in mm.

Example
-------
>>> V, F = make_example("hemisphere")
>>> UV = initial_map(V, F)        # mm, counter-clockwise faces
>>> V.shape, UV.shape
((990, 3), (990, 2))
"""

from __future__ import annotations

import numpy as np

from freeshell_fab.errors import LayoutError


def boundary_loops(F: np.ndarray) -> list[np.ndarray]:
    """The boundary loops of a manifold mesh (:func:`freeshell_fab.mesh.boundary_loops`), longest
    first (by vertex count), each starting at its smallest vertex index as libigl's do: the
    longest is the outer one the harmonic map spreads around a circle from its first vertex."""
    from freeshell_fab.mesh import boundary_loops as loops_in_face_order

    loops = [np.roll(loop, -int(np.argmin(loop))) for loop in loops_in_face_order(np.asarray(F, dtype=np.int64))]
    return sorted(loops, key=len, reverse=True)


def _area_3d(V: np.ndarray, F: np.ndarray) -> float:
    e1, e2 = V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]
    return float(0.5 * np.linalg.norm(np.cross(e1, e2), axis=1).sum())


def _signed_area_2d(UV: np.ndarray, F: np.ndarray) -> np.ndarray:
    e1, e2 = UV[F[:, 1]] - UV[F[:, 0]], UV[F[:, 2]] - UV[F[:, 0]]
    return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def harmonic_map(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Harmonic map of a disc-like mesh onto a disc of the surface's area.

    Input: V (n, 3) mm, F (m, 3). The longest boundary loop goes to the circle (arc-length
    spaced); other loops (holes) stay free (natural boundary). Output: UV (n, 2) mm, with the
    faces counter-clockwise. Raises LayoutError for a closed mesh.

    >>> V, F = make_example("hemisphere")
    >>> harmonic_map(V, F).shape
    (990, 2)
    """
    import igl

    loops = boundary_loops(F)
    if not loops:
        raise LayoutError("the mesh is closed (no boundary loop); cut it open before flattening")
    outer = loops[0]
    circle = igl.map_vertices_to_circle(np.asfortranarray(V, dtype=float), outer.astype(np.int32))
    UV = igl.harmonic(V, F, outer, np.ascontiguousarray(circle), 1)
    UV *= np.sqrt(_area_3d(V, F) / max(np.abs(_signed_area_2d(UV, F)).sum(), 1e-300))
    if _signed_area_2d(UV, F).sum() < 0:  # keep faces counter-clockwise: the tiles' orientation
        UV[:, 0] *= -1
    return UV


def initial_map(V: np.ndarray, F: np.ndarray, arap_iterations: int = 50) -> np.ndarray:
    """Initial flattening: :func:`harmonic_map`, then 2D ARAP with one vertex pinned.

    Input: V (n, 3) mm, F (m, 3) int64. Output: UV (n, 2) mm, faces counter-clockwise, triangle
    shapes close to the 3D ones (ARAP, ``with_dynamics=False``, one vertex pinned where the
    harmonic map put it). ARAP may fold a few triangles of a strongly curved mesh; the tiles are
    placed as proper rigid copies afterwards, so that does no harm, while the harmonic map's
    area distortion would make true-size tiles overlap by far more.

    >>> V, F = make_example("hemisphere")
    >>> initial_map(V, F).shape
    (990, 2)
    """
    V = np.ascontiguousarray(V, dtype=float)
    F = np.ascontiguousarray(F, dtype=np.int64)
    return arap_from(V, F, harmonic_map(V, F), arap_iterations)


def arap_from(V: np.ndarray, F: np.ndarray, start: np.ndarray, arap_iterations: int = 50) -> np.ndarray:
    """2D ARAP (libigl, ``with_dynamics=False``) from ``start`` (n, 2) mm, with vertex F[0, 0]
    pinned where ``start`` puts it (libigl's precomputation fails with none pinned). Output: UV
    (n, 2) mm with the faces counter-clockwise.

    >>> V, F = make_example("hemisphere")
    >>> arap_from(V, F, harmonic_map(V, F)).shape
    (990, 2)
    """
    import igl

    data = igl.ARAPData()
    data.with_dynamics = False
    data.max_iter = arap_iterations
    pinned = np.array([F[0, 0]], dtype=np.int32)
    igl.arap_precomputation(V, F, 2, pinned, data)
    arap = igl.arap_solve(np.ascontiguousarray(start[pinned]), data, np.ascontiguousarray(start))
    if _signed_area_2d(arap, F).sum() < 0:
        arap[:, 0] *= -1
    return np.asarray(arap, dtype=float)


def lscm_map(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Least-squares conformal map (libigl) with a free boundary, scaled to the surface's area.

    Two boundary vertices far apart are pinned at their 3D distance. Input: V (n, 3) mm, F (m, 3)
    int64 with a boundary. Output: UV (n, 2) mm. Unlike :func:`harmonic_map` it needs no circle,
    so it suits a mesh whose boundary runs along cut seams.

    >>> V, F = make_example("hemisphere")
    >>> lscm_map(V, F).shape
    (990, 2)
    """
    import igl

    loop = boundary_loops(F)[0]
    far = loop[np.argmax(np.linalg.norm(V[loop] - V[loop[0]], axis=1))]
    pinned = np.array([loop[0], far], dtype=np.int64)
    UV = igl.lscm(V, F, pinned, np.array([[0.0, 0.0], [np.linalg.norm(V[far] - V[loop[0]]), 0.0]]))[0]
    return UV * np.sqrt(_area_3d(V, F) / max(np.abs(_signed_area_2d(UV, F)).sum(), 1e-300))


def area_ratios(V: np.ndarray, F: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Signed 2D area over 3D area per face (m,): 1 = area kept, < 0 = folded over.

    Input: V (n, 3) mm, F (m, 3), corners (m, 3, 2) mm (the 2D positions of each face's corners).
    """
    e1, e2 = corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]
    area_2d = 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    area_3d = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    return area_2d / area_3d
