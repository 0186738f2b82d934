"""Rigid tiles: each target triangle thickened into a bevelled slab, folded (3D) and flat (bed).

A tile is the slab ``|(x - p) . n_f| <= t/2`` around its target triangle, cut by one plane per
edge: on an interior edge the plane through the edge line and ``n_f + n_g`` (it bisects the
dihedral angle, so folded neighbours meet flush), on a boundary edge the plane through the edge and
``n_f``. In the tile's own plane, at height ``h`` above the mid-surface, edge ``e`` is the mid-edge
line moved outward by ``h * k_e`` with the signed bevel slope

    k_e = (n_g . m_e) / (1 + n_f . n_g) = +-tan(phi_e / 2),

``m_e`` the in-plane outward normal of the edge, ``phi_e`` the dihedral angle. ``k_e > 0`` means the
tile is wider on its ``+n_f`` side there (a mountain fold seen from ``+n_f``); boundary edges have
``k_e = 0``. So every horizontal cross-section of a flat tile is an exact triangle (three half-planes),
and the tile is the convex hull of its six corners at ``h = -t/2`` and ``h = +t/2``.

The flat tile is the same solid moved by the rigid motion that takes the 3D triangle onto its 2D
layout tile, with the mid-triangle at ``z = t/2`` and ``n_f`` onto ``+z`` (when the layout is
mirrored as a whole, ``-n_f`` goes up instead: the bevel planes are the same, only the side that
faces the bed changes). A layout whose tiles are mirrored relative to each other cannot be folded and
is refused.

Example
-------
>>> layout = load_layout("layout.json")
>>> link_faces, link_verts, _ = layout.linkage_arrays()
>>> V, F = layout.vertex_array(), layout.face_array()
>>> geom = tile_geometry(V, F, layout.tile_array(), link_faces, link_verts, thickness_mm=2.4)
>>> geom.flat_vertices.shape, geom.bevel_slopes.shape      # mm, tan(phi/2) signed
((241, 6, 3), (241, 3))
>>> geom.section_triangles(1.2).shape                      # the exact layer outline at z = 1.2 mm
(241, 3, 2)
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from freeshell_fab.errors import PlateError

#: Largest distance (mm) between a layout tile and its target triangle moved rigidly onto it.
CONGRUENCE_TOLERANCE_MM = 0.05

# Corner k of a tile lies on edges k-1 and k (edge k joins corners k and k+1).
_PREV = np.array([2, 0, 1])


@dataclass(frozen=True)
class TileGeometry:
    """Analytic tile data (mm; slopes are tan of half the dihedral angle, signed).

    ``mid_triangles`` (m,3,2): flat mid-triangles (the layout tiles made exactly congruent), in
    the frame the geometry was built in; ``bevel_slopes`` (m,3): ``k_e`` of edge e = (corner e,
    corner e+1); ``flat_vertices`` / ``folded_vertices`` (m,6,3): corners 0-2 on the ``h = -t/2``
    face, 3-5 on ``h = +t/2``; ``rotations`` (m,2,2) and ``translations`` (m,2) map the tile's local
    2D frame onto the flat frame; ``frames`` (m,4,3): origin, x, y, up-normal of the local frame in
    3D; ``orientation``: +1 when the layout tiles are counter-clockwise seen from above, -1 when
    clockwise; ``neighbours`` (m,3): face across each edge, -1 on the boundary;
    ``congruence_error_mm``: the largest layout-to-target misfit.
    """

    thickness_mm: float
    mid_triangles: np.ndarray
    bevel_slopes: np.ndarray
    flat_vertices: np.ndarray
    folded_vertices: np.ndarray
    rotations: np.ndarray
    translations: np.ndarray
    frames: np.ndarray
    orientation: int
    neighbours: np.ndarray
    congruence_error_mm: float

    def moved(self, rotation: np.ndarray, offset: np.ndarray) -> "TileGeometry":
        """The same tiles after the in-plane rigid motion ``x -> rotation @ x + offset`` (mm)."""
        mid = self.mid_triangles @ rotation.T + offset
        flat = self.flat_vertices.copy()
        flat[..., :2] = flat[..., :2] @ rotation.T + offset
        return TileGeometry(
            thickness_mm=self.thickness_mm,
            mid_triangles=mid,
            bevel_slopes=self.bevel_slopes,
            flat_vertices=flat,
            folded_vertices=self.folded_vertices,
            rotations=rotation @ self.rotations,
            translations=self.translations @ rotation.T + offset,
            frames=self.frames,
            orientation=self.orientation,
            neighbours=self.neighbours,
            congruence_error_mm=self.congruence_error_mm,
        )

    def moved_each(self, rotations: np.ndarray, offsets: np.ndarray) -> "TileGeometry":
        """The tiles after a rigid motion each, ``x -> rotations[f] @ x + offsets[f]`` (m,2,2), (m,2) mm:
        the parts of a split layout placed on their plates."""
        mid = np.einsum("fij,fkj->fki", rotations, self.mid_triangles) + offsets[:, None]
        flat = self.flat_vertices.copy()
        flat[..., :2] = np.einsum("fij,fkj->fki", rotations, flat[..., :2]) + offsets[:, None]
        return dataclasses.replace(self, mid_triangles=mid, flat_vertices=flat, rotations=rotations @ self.rotations,
                                   translations=np.einsum("fij,fj->fi", rotations, self.translations) + offsets)

    def subset(self, tiles: np.ndarray) -> "TileGeometry":
        """The tiles ``tiles`` (k,) alone, renumbered 0..k-1; neighbours outside them become -1 (boundary)."""
        tiles = np.asarray(tiles, dtype=np.int64)
        local = np.full(len(self.mid_triangles) + 1, -1, dtype=np.int64)  # index -1 (boundary) maps to -1
        local[tiles] = np.arange(len(tiles))
        return dataclasses.replace(
            self, mid_triangles=self.mid_triangles[tiles], bevel_slopes=self.bevel_slopes[tiles],
            flat_vertices=self.flat_vertices[tiles], folded_vertices=self.folded_vertices[tiles],
            rotations=self.rotations[tiles], translations=self.translations[tiles], frames=self.frames[tiles],
            neighbours=local[self.neighbours[tiles]])

    def to_folded(self, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Move flat points (K,n,3) bed mm, each set carried by tile ``faces`` (K,), to 3D (K,n,3) mm.

        The inverse of each tile's placement: what the folded shell does to material of that tile.
        Example: ``geom.to_folded([0], geom.flat_vertices[:1])`` equals ``geom.folded_vertices[:1]``."""
        faces = np.asarray(faces, dtype=np.int64)
        rel = points[..., :2] - self.translations[faces][:, None, :]
        local = np.einsum("kji,knj->kni", self.rotations[faces], rel)  # R^T (x - t)
        origin, x_axis, y_axis, up = np.moveaxis(self.frames[faces], 1, 0)
        h = points[..., 2:] - self.thickness_mm / 2.0
        return (
            origin[:, None]
            + local[..., :1] * x_axis[:, None]
            + local[..., 1:] * y_axis[:, None]
            + h * up[:, None]
        )

    def section_triangles(self, z_mm: float) -> np.ndarray:
        """Exact flat tile cross-sections at height ``z_mm`` above the bed, (m,3,2) mm.

        The corners of each tile's triangle at that height (counter-clockwise or clockwise as the
        layout). Example: ``geom.section_triangles(1.2)`` is the mid-triangles for t = 2.4."""
        h = z_mm - self.thickness_mm / 2.0
        local = _offset_corners(self._local_mid(), self.bevel_slopes, h)
        return local @ np.swapaxes(self.rotations, 1, 2) + self.translations[:, None, :]

    def _local_mid(self) -> np.ndarray:
        centred = self.mid_triangles - self.translations[:, None, :]
        return centred @ self.rotations  # inverse rotation: R^T x, row-vector form


def edge_neighbours(faces: np.ndarray, link_faces: np.ndarray, link_verts: np.ndarray) -> np.ndarray:
    """Face across each tile edge, (m,3) int64 (-1 where no linkage: a boundary edge).

    ``faces`` (m,3) int; ``link_faces`` (L,2) the two faces of each linkage; ``link_verts`` (L,2)
    its edge. Edge e of face f joins corners e and e+1.
    Example: ``edge_neighbours(F, lf, lv)[f, e]``."""
    m = len(faces)
    neighbours = np.full((m, 3), -1, dtype=np.int64)
    if len(link_faces) == 0:
        return neighbours
    n_vertices = int(max(faces.max(), link_verts.max())) + 1
    edge_a, edge_b = faces, np.roll(faces, -1, axis=1)
    face_keys = np.minimum(edge_a, edge_b) * n_vertices + np.maximum(edge_a, edge_b)  # (m,3)
    link_keys = link_verts.min(axis=1) * n_vertices + link_verts.max(axis=1)
    for side in (0, 1):
        f, other = link_faces[:, side], link_faces[:, 1 - side]
        edge = np.argmax(face_keys[f] == link_keys[:, None], axis=1)  # which edge of f it is
        neighbours[f, edge] = other
    return neighbours


def tile_geometry(
    vertices: np.ndarray,
    faces: np.ndarray,
    tiles_2d: np.ndarray,
    link_faces: np.ndarray,
    link_verts: np.ndarray,
    thickness_mm: float,
) -> TileGeometry:
    """Bevelled tiles of a layout, analytic, vectorised over faces.

    Inputs: target ``vertices`` (n,3) mm, ``faces`` (m,3), layout ``tiles_2d`` (m,3,2) mm, linkages
    (``link_faces`` (L,2), ``link_verts`` (L,2)), tile ``thickness_mm``. Output: :class:`TileGeometry`
    in the layout's 2D frame. Raises PlateError for a tile that is not congruent to its triangle,
    mirrored tiles, folds of 180 degrees, or a tile too small for its bevels.

    Example: ``tile_geometry(V, F, layout.tile_array(), lf, lv, 2.4).bevel_slopes.max()``.
    """
    V = np.asarray(vertices, dtype=float)
    F = np.asarray(faces, dtype=np.int64)
    Q = np.asarray(tiles_2d, dtype=float)
    P = V[F]  # (m,3,3)
    normals = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])
    lengths = np.linalg.norm(normals, axis=1)
    if np.any(lengths <= 1e-12):
        raise PlateError(f"face {int(np.argmin(lengths))} of the target mesh is degenerate (zero area)")
    normals /= lengths[:, None]

    orientation = _layout_orientation(Q)
    up = orientation * normals  # the normal that ends up pointing to +z on the bed
    x_axis = P[:, 1] - P[:, 0]
    x_axis /= np.linalg.norm(x_axis, axis=1, keepdims=True)
    y_axis = np.cross(up, x_axis)
    rel = P - P[:, :1]
    local = np.stack([np.einsum("mkj,mj->mk", rel, x_axis), np.einsum("mkj,mj->mk", rel, y_axis)], axis=-1)

    rotations, translations, error = _procrustes_2d(local, Q)
    worst = int(np.argmax(error))
    if error[worst] > CONGRUENCE_TOLERANCE_MM:
        raise PlateError(
            f"layout tile {worst} differs from its target triangle by {error[worst]:.3f} mm "
            f"(tolerance {CONGRUENCE_TOLERANCE_MM} mm): the layout's tiles must be rigid copies"
        )

    neighbours = edge_neighbours(F, np.asarray(link_faces, dtype=np.int64), np.asarray(link_verts, dtype=np.int64))
    outward = _outward_normals(local)  # (m,3,2) local in-plane outward normals
    outward_3d = outward[..., :1] * x_axis[:, None, :] + outward[..., 1:] * y_axis[:, None, :]
    has_neighbour = neighbours >= 0
    n_other = up[np.where(has_neighbour, neighbours, 0)]  # (m,3,3)
    denom = 1.0 + np.einsum("mj,mkj->mk", up, n_other)
    if np.any(has_neighbour & (denom < 1e-6)):
        f, e = np.argwhere(has_neighbour & (denom < 1e-6))[0]
        raise PlateError(f"faces {f} and {neighbours[f, e]} fold back onto each other (dihedral angle ~180 degrees)")
    slopes = np.where(has_neighbour, np.einsum("mkj,mkj->mk", n_other, outward_3d) / np.where(has_neighbour, denom, 1.0), 0.0)

    half = thickness_mm / 2.0
    bottom = _offset_corners(local, slopes, -half)
    top = _offset_corners(local, slopes, half)
    _check_section(local, bottom, top)
    corners = np.concatenate([bottom, top], axis=1)  # (m,6,2) local
    heights = np.repeat([-half, half], 3)  # (6,)

    folded = (
        P[:, None, 0, :]
        + corners[..., :1] * x_axis[:, None, :]
        + corners[..., 1:] * y_axis[:, None, :]
        + heights[None, :, None] * up[:, None, :]
    )
    flat_xy = corners @ np.swapaxes(rotations, 1, 2) + translations[:, None, :]
    flat = np.concatenate([flat_xy, np.broadcast_to(heights[None, :, None] + half, (len(F), 6, 1))], axis=-1)
    mid = local @ np.swapaxes(rotations, 1, 2) + translations[:, None, :]
    frames = np.stack([P[:, 0], x_axis, y_axis, up], axis=1)
    return TileGeometry(
        thickness_mm=float(thickness_mm),
        mid_triangles=mid,
        bevel_slopes=slopes,
        flat_vertices=flat,
        folded_vertices=folded,
        rotations=rotations,
        translations=translations,
        frames=frames,
        orientation=orientation,
        neighbours=neighbours,
        congruence_error_mm=float(error.max()) if len(error) else 0.0,
    )


def prism_faces(count: int, orientation: int) -> np.ndarray:
    """Triangles (8*count, 3) of ``count`` six-corner tiles stored one after the other.

    Outward-facing for corners ordered counter-clockwise seen from above (``orientation`` +1) or
    clockwise (-1). Example: ``prism_faces(len(geom.flat_vertices), geom.orientation)``."""
    a = np.arange(3)
    b = (a + 1) % 3
    template = np.concatenate(
        [
            [[3, 4, 5], [0, 2, 1]],
            np.stack([a, b, b + 3], axis=1),
            np.stack([a, b + 3, a + 3], axis=1),
        ]
    )
    if orientation < 0:
        template = template[:, ::-1]
    return (template[None, :, :] + 6 * np.arange(count)[:, None, None]).reshape(-1, 3)


def prism_volumes(corners: np.ndarray, orientation: int) -> np.ndarray:
    """Volume of each six-corner tile (m,6,3) in mm^3, by the divergence theorem."""
    tris = prism_faces(1, orientation)
    p = corners[:, tris]  # (m,8,3,3)
    return np.einsum("mtj,mtj->m", p[:, :, 0], np.cross(p[:, :, 1], p[:, :, 2])) / 6.0


def _layout_orientation(Q: np.ndarray) -> int:
    area = _signed_area(Q)
    positive, negative = area > 0, area < 0
    if positive.all():
        return 1
    if negative.all():
        return -1
    minority = negative if positive.sum() >= negative.sum() else positive
    first = int(np.argmax(minority))
    raise PlateError(
        f"layout has {int(minority.sum())} mirrored tile(s) (first: tile {first}): every tile must keep "
        f"the orientation of its neighbours to fold back"
    )


def _signed_area(T: np.ndarray) -> np.ndarray:
    d1, d2 = T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]
    return 0.5 * (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])


def _procrustes_2d(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Proper rigid motions (R (m,2,2), t (m,2)) fitting triangles A onto B, and the misfit (m,) mm."""
    ca, cb = A.mean(axis=1), B.mean(axis=1)
    a, b = A - ca[:, None], B - cb[:, None]
    dot = np.einsum("mkj,mkj->m", a, b)
    cross = np.sum(a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0], axis=1)
    theta = np.arctan2(cross, dot)
    c, s = np.cos(theta), np.sin(theta)
    R = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], axis=1)
    t = cb - np.einsum("mij,mj->mi", R, ca)
    fitted = A @ np.swapaxes(R, 1, 2) + t[:, None]
    return R, t, np.linalg.norm(fitted - B, axis=2).max(axis=1)


def _outward_normals(T: np.ndarray) -> np.ndarray:
    """Unit in-plane normals (m,3,2) of edges e = (e, e+1), pointing away from the opposite corner."""
    d = np.roll(T, -1, axis=1) - T
    normal = np.stack([d[..., 1], -d[..., 0]], axis=-1)
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    opposite = np.roll(T, -2, axis=1)
    inward = np.einsum("mkj,mkj->mk", normal, opposite - T) > 0
    return np.where(inward[..., None], -normal, normal)


def _offset_corners(T: np.ndarray, slopes: np.ndarray, h: float) -> np.ndarray:
    """Corners (m,3,2) of triangles T whose edge lines moved outward by ``h * slopes`` (mm)."""
    normal = _outward_normals(T)
    offset = np.einsum("mkj,mkj->mk", normal, T) + h * slopes  # edge e: normal_e . x = offset_e
    lhs = np.stack([normal[:, _PREV], normal], axis=2)  # corner k: edges k-1 and k
    rhs = np.stack([offset[:, _PREV], offset], axis=2)
    return np.linalg.solve(lhs, rhs[..., None])[..., 0]


def _check_section(mid: np.ndarray, bottom: np.ndarray, top: np.ndarray) -> None:
    """Refuse tiles whose top or bottom face narrows to under 5% of the triangle's heights (or turns inside out)."""
    normal = _outward_normals(mid)  # the section's edges keep these normals, only their offsets move
    opposite = np.roll(np.arange(3), -2)

    def heights(T: np.ndarray) -> np.ndarray:  # signed distance of each edge's opposite corner, inward
        return np.einsum("mkj,mkj->mk", normal, T - T[:, opposite])

    base = heights(mid)
    for name, section in (("bottom", bottom), ("top", top)):
        ratio = (heights(section) / base).min(axis=1)
        if np.any(ratio < 0.05):
            f = int(np.argmin(ratio))
            raise PlateError(
                f"tile {f} is too small for its bevels: its {name} face narrows to {max(ratio[f], 0) * 100:.0f}% "
                f"of the triangle; use a thinner tile (process.tile_thickness_mm) or a coarser mesh"
            )
