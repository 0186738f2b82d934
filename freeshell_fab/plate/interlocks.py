"""Snap interlocks on cut linkages: a barbed tab on one tile edge, a matching notch in the other.

A cut linkage has no connector, so nothing pulls its two tiles together; after heating the user
presses them together by hand. The first tile of the linkage (male) gets a tab at the middle of the
shared edge: a neck and an arrow-shaped head whose barbs are wider than the neck, lying in the
tile's mid-layers (the connector band plus one coarse layer above and below). The other tile
(female) gets a notch of the same shape grown by ``clearance_mm``, open at the edge. The warm tile
flexes as the head passes the neck of the notch and the barbs then hold the tiles together.

Folded, the tab stays in the male tile's plane while the female tile turns by the dihedral angle
phi, so the notch is taller than the tab by ``length * sin(phi)`` on each side; all heights are
rounded outward to coarse layer boundaries and keep at least one solid layer on top and bottom.

Flat, a tab crosses the gap towards the female tile; it must stay ``slot_clearance_mm`` away from
every other tile (the paper's no-adhesion clearance). A tab that would come closer is shortened
step by step down to ``MIN_INTERLOCK_LENGTH_MM`` and dropped when even that collides; the result
says which.

Example
-------
>>> from freeshell_fab.plate.connectors import connector_band
>>> from freeshell_fab.plate.tiles import tile_geometry
>>> layout, process = load_layout("layout.json"), resolve_profile("x1-pla").process
>>> link_faces, link_verts, retained = layout.linkage_arrays()
>>> geom = tile_geometry(layout.vertex_array(), layout.face_array(), layout.tile_array(), link_faces, link_verts, 2.4)
>>> locks = interlock_geometry(geom, link_faces[~retained], connector_band(process), process)
>>> np.bincount(locks.status, minlength=3).tolist()    # full, shortened, skipped, of the 15 cut linkages
[8, 7, 0]
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from freeshell_fab.plate.connectors import LayerBand, extrude_between, layer_grid, polygons_section
from freeshell_fab.plate.tiles import TileGeometry

#: Lateral play between the tab and its notch (mm): a snug snap fit in PLA.
INTERLOCK_CLEARANCE_MM = 0.2
#: Longest tab (mm), further limited to half the distance from either centroid to the edge.
INTERLOCK_LENGTH_MM = 2.0
#: Shortest tab worth printing (mm).
MIN_INTERLOCK_LENGTH_MM = 0.6
#: How far the tab's root reaches into its own tile beyond the side face (mm), so they fuse.
ROOT_OVERLAP_MM = 0.3

FULL, SHORTENED, SKIPPED = 0, 1, 2
#: How far a notch's mouth may reach out of its tile's side faces (mm).
_MOUTH_MM = 0.05
_TRIES = 6  # tab lengths tried, from the full length down to the shortest


@dataclass(frozen=True)
class Interlocks:
    """Tabs and notches of the cut linkages, in bed coordinates (mm).

    ``faces`` (J,2): male and female tile of each cut linkage; ``status`` (J,): FULL, SHORTENED or
    SKIPPED; ``lengths_mm`` (J,): tab length beyond the mid-plane edge (0 when skipped);
    ``tabs``: one counter-clockwise polygon per placed interlock; ``notches``: the notch polygons
    (normally one per placed interlock, clipped to the female tile); ``tab_mm``: the tabs' z range;
    ``notch_mm``: each notch polygon's z range; ``tab_of`` / ``notch_of``: the cut linkage (row
    of ``faces``) each tab / notch polygon belongs to.
    """

    faces: np.ndarray
    status: np.ndarray
    lengths_mm: np.ndarray
    tabs: list[np.ndarray]
    notches: list[np.ndarray]
    tab_mm: tuple[float, float]
    notch_mm: list[tuple[float, float]]
    tab_of: np.ndarray
    notch_of: np.ndarray

    def tab_solid(self):
        """All tabs as one ``manifold3d.Manifold`` (empty when there are none)."""
        import manifold3d

        if not self.tabs:
            return manifold3d.Manifold()
        return extrude_between(polygons_section(np.array(self.tabs)), *self.tab_mm)

    def notch_solid(self):
        """All notches as one ``manifold3d.Manifold``, grouped by z range (empty when none)."""
        import manifold3d

        groups: dict[tuple[float, float], list[np.ndarray]] = {}
        for polygon, z_range in zip(self.notches, self.notch_mm):
            groups.setdefault(z_range, []).append(polygon)
        solids = [extrude_between(polygons_section(np.array(p)), *z) for z, p in groups.items()]
        return manifold3d.Manifold.batch_boolean(solids, manifold3d.OpType.Add) if solids else manifold3d.Manifold()


def tab_outline(length_mm: float, width_mm: float, root_mm: float) -> np.ndarray:
    """The tab in edge coordinates (8,2): x along the outward normal from the mid-plane edge (mm),
    y along the edge; the neck starts at ``x = root_mm`` (negative: inside the tile).

    Example: ``tab_outline(2.0, 3.0, -0.5)``."""
    neck = width_mm / 2.0
    barb = 0.15 * width_mm
    step = 0.45 * length_mm
    tip = 0.6 * neck
    return np.array(
        [
            [root_mm, -neck], [step, -neck], [step, -neck - barb], [length_mm, -tip],
            [length_mm, tip], [step, neck + barb], [step, neck], [root_mm, neck],
        ]
    )


def interlock_geometry(
    geom: TileGeometry,
    faces: np.ndarray,
    band: LayerBand,
    process,
    clearance_mm: float = INTERLOCK_CLEARANCE_MM,
) -> Interlocks:
    """Tabs and notches for the cut linkages ``faces`` (J,2) of tiles ``geom`` (bed coordinates).

    ``band``: the connector band (the tabs sit in it plus one coarse layer each side);
    ``process``: the ProcessProfile (layer heights, slot clearance). Output: :class:`Interlocks`.
    Example: see the module docstring."""
    import manifold3d

    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 2)
    layer, first = process.tile_layer_height_mm, process.first_layer_height_mm
    t = geom.thickness_mm
    tab_mm = (round(band.connector_mm[0] - layer, 6), round(band.connector_mm[1] + layer, 6))
    male, female = faces[:, 0], faces[:, 1]
    edge_m = np.argmax(geom.neighbours[male] == female[:, None], axis=1)
    edge_f = np.argmax(geom.neighbours[female] == male[:, None], axis=1)
    centroids = geom.mid_triangles.mean(axis=1)

    lower, upper = geom.section_triangles(tab_mm[0]), geom.section_triangles(tab_mm[1])
    footprints = np.concatenate([lower, upper], axis=1)  # (m,6,2): each tile's extent over the tab heights
    whole = geom.flat_vertices[..., :2]  # (m,6,2): each tile's extent over its whole height
    box_lo, box_hi = footprints.min(axis=1), footprints.max(axis=1)

    status = np.full(len(faces), SKIPPED, dtype=np.int8)
    lengths = np.zeros(len(faces))
    tabs, notches, notch_mm, tab_of, notch_of = [], [], [], [], []
    # one boolean test per cut linkage against its few neighbours: cut linkages are a small minority
    for j, (f, g) in enumerate(faces):
        p_f, d_f, n_f, e_len, dist_f = _edge_frame(geom.mid_triangles[f], edge_m[j], centroids[f])
        p_g, d_g, n_g, _, dist_g = _edge_frame(geom.mid_triangles[g], edge_f[j], centroids[g])
        k_f, k_g = geom.bevel_slopes[f, edge_m[j]], geom.bevel_slopes[g, edge_f[j]]
        width = min(3.0, 0.3 * e_len)
        full = min(INTERLOCK_LENGTH_MM, 0.5 * min(dist_f, dist_g))
        if full < MIN_INTERLOCK_LENGTH_MM:
            continue
        root = float(np.min((np.array(tab_mm) - t / 2.0) * k_f)) - ROOT_OVERLAP_MM
        reach = full + width + process.slot_clearance_mm  # the tab and its clearance lie within this of p_f
        near = np.all(box_hi >= p_f - reach, axis=1) & np.all(box_lo <= p_f + reach, axis=1)
        near[f] = False
        obstacles = manifold3d.CrossSection.batch_boolean(
            [manifold3d.CrossSection.hull_points(footprints[o]) for o in np.flatnonzero(near)], manifold3d.OpType.Add
        )
        for step, length in enumerate(np.linspace(full, MIN_INTERLOCK_LENGTH_MM, _TRIES)):
            outline = tab_outline(length, width, root)
            tab = _ccw(p_f + outline[:, :1] * n_f + outline[:, 1:] * d_f)
            grown = polygons_section(tab[None]).offset(process.slot_clearance_mm, manifold3d.JoinType.Round)
            if (grown ^ obstacles).area() > 1e-9:
                continue
            phi = 2.0 * np.arctan(abs(k_g))
            rise = length * np.sin(phi) + clearance_mm
            h_notch = np.array([tab_mm[0] - rise, tab_mm[1] + rise]) - t / 2.0
            mouth = float(np.max(h_notch * k_g)) + 0.5  # beyond the female side face at every height
            # mirror the tab into the female tile: inward there is -n_g
            inner = tab_outline(length, width, -mouth)
            notch = p_g - inner[:, :1] * n_g + inner[:, 1:] * d_g
            notch_section = polygons_section(_ccw(notch)[None]).offset(clearance_mm, manifold3d.JoinType.Miter)
            # keep the notch's mouth from reaching across the gap into the tab or another tile
            own = manifold3d.CrossSection.hull_points(whole[g]).offset(_MOUTH_MM, manifold3d.JoinType.Miter)
            lo = max(layer_grid(tab_mm[0] - rise, first, layer, up=False), first)
            hi = min(layer_grid(tab_mm[1] + rise, first, layer, up=True), layer_grid(t - layer, first, layer, up=False))
            tabs.append(tab)
            tab_of.append(j)
            for polygon in (notch_section ^ own).to_polygons():
                notches.append(np.asarray(polygon))
                notch_mm.append((round(lo, 6), round(hi, 6)))
                notch_of.append(j)
            status[j] = FULL if step == 0 else SHORTENED
            lengths[j] = length
            break
    return Interlocks(
        faces=faces, status=status, lengths_mm=lengths, tabs=tabs, notches=notches, tab_mm=tab_mm, notch_mm=notch_mm,
        tab_of=np.array(tab_of, dtype=np.int64), notch_of=np.array(notch_of, dtype=np.int64),
    )


def _edge_frame(triangle: np.ndarray, edge: int, centroid: np.ndarray):
    """Midpoint, unit direction, unit outward normal, length of a tile edge, and its distance to the centroid."""
    a, b = triangle[edge], triangle[(edge + 1) % 3]
    mid = (a + b) / 2.0
    length = float(np.linalg.norm(b - a))
    direction = (b - a) / length
    normal = np.array([direction[1], -direction[0]])
    if np.dot(normal, mid - centroid) < 0:
        normal = -normal
    return mid, direction, normal, length, float(np.dot(mid - centroid, normal))


def _ccw(polygon: np.ndarray) -> np.ndarray:
    x, y = polygon[:, 0], polygon[:, 1]
    area = np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    return polygon if area > 0 else polygon[::-1]
