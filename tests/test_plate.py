"""Plate stage: geometric and physical truths of tiles, connectors, slots and interlocks.

Test layouts are exact: a ruled cylinder strip unrolled analytically (the faceted cylinder is
developable, so its tiles are exact rigid copies), and a sphere cap whose tiles are congruent
copies placed by an azimuthal projection. Tiles are then moved apart by scaling their centroids
about the origin, every tile keeping its size, and every seventh linkage is cut.
"""

from __future__ import annotations

import manifold3d
import numpy as np
import pytest

from freeshell_fab.errors import PlateError
from freeshell_fab.layout import Layout, Linkage, TargetMesh
from freeshell_fab.plate import build_plate, fold_tiles, save_plate
from freeshell_fab.plate.connectors import connector_band, extrude_between, polygons_section, rectangles
from freeshell_fab.plate.tiles import tile_geometry
from freeshell_fab.profiles import resolve_profile

S = 0.36  # slot clearance of the x1-pla profile, mm


# --- exact test layouts ------------------------------------------------------------------------


def _spread(tiles: np.ndarray, factor: float) -> np.ndarray:
    centroids = tiles.mean(axis=1)
    return tiles + (centroids * (factor - 1.0))[:, None, :]


def _linkages(V: np.ndarray, F: np.ndarray, cut_every: int = 7) -> list[Linkage]:
    import trimesh

    mesh = trimesh.Trimesh(V, F, process=False)
    return [
        Linkage(faces=(int(f), int(g)), vertices=(int(i), int(j)), retained=(k % cut_every != 3))
        for k, ((f, g), (i, j)) in enumerate(zip(mesh.face_adjacency, mesh.face_adjacency_edges))
    ]


def _layout(V, F, tiles, cut_every=7) -> Layout:
    return Layout(
        target=TargetMesh(vertices=V.tolist(), faces=F.tolist()),
        tiles=tiles.tolist(),
        linkages=_linkages(V, F, cut_every),
    )


def cylinder_layout(radius=40.0, angle_deg=120.0, length=60.0, nu=8, nv=5, spread=1.3, cut_every=7) -> Layout:
    """A faceted cylinder strip (quads along the rulings) and its exact unrolling, tiles spread apart."""
    theta = np.linspace(0.0, np.radians(angle_deg), nu + 1)
    z = np.linspace(0.0, length, nv + 1)
    T, Z = np.meshgrid(theta, z, indexing="ij")
    V = np.stack([radius * np.cos(T), radius * np.sin(T), Z], axis=-1).reshape(-1, 3)
    chord = 2.0 * radius * np.sin((theta[1] - theta[0]) / 2.0)
    U = np.stack([np.arange(nu + 1)[:, None].repeat(nv + 1, 1) * chord, Z], axis=-1).reshape(-1, 2)
    idx = np.arange((nu + 1) * (nv + 1)).reshape(nu + 1, nv + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return _layout(V, F, _spread(U[F], spread), cut_every)


def sphere_cap_layout(radius=60.0, cap_deg=45.0, subdivisions=3, spread=1.15) -> Layout:
    """An icosphere cap; each tile a congruent copy of its triangle at its azimuthal-projection place."""
    import trimesh

    from freeshell_fab.plate.tiles import _procrustes_2d

    sphere = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    sphere.update_faces(sphere.triangles_center[:, 2] > radius * np.cos(np.radians(cap_deg)))
    sphere.remove_unreferenced_vertices()
    V, F = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    P = V[F]
    polar = np.arccos(np.clip(P[..., 2] / radius, -1.0, 1.0))
    azimuth = np.arctan2(P[..., 1], P[..., 0])
    projected = np.stack([radius * polar * np.cos(azimuth), radius * polar * np.sin(azimuth)], axis=-1)
    n = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    x = (P[:, 1] - P[:, 0]) / np.linalg.norm(P[:, 1] - P[:, 0], axis=1, keepdims=True)
    y = np.cross(n, x)
    rel = P - P[:, :1]
    local = np.stack([np.einsum("mkj,mj->mk", rel, x), np.einsum("mkj,mj->mk", rel, y)], axis=-1)
    R, t, _ = _procrustes_2d(local, projected)
    tiles = local @ np.swapaxes(R, 1, 2) + t[:, None]
    return _layout(V, F, _spread(tiles, spread))


def with_tiles(layout: Layout, tiles: np.ndarray) -> Layout:
    """The layout with other 2D tiles (validated)."""
    return Layout.model_validate({**layout.model_dump(), "tiles": tiles.tolist()})


@pytest.fixture(scope="module")
def profile():
    return resolve_profile("x1-pla")


@pytest.fixture(scope="module")
def cylinder(profile):
    layout = cylinder_layout()
    return layout, build_plate(layout, profile)


@pytest.fixture(scope="module")
def cap(profile):
    layout = sphere_cap_layout()
    return layout, build_plate(layout, profile)


@pytest.fixture(scope="module", params=["cylinder", "cap"])
def built(request, cylinder, cap):
    return {"cylinder": cylinder, "cap": cap}[request.param]


# --- tiles -------------------------------------------------------------------------------------


def test_cylinder_bevels_are_half_the_dihedral_angle_on_rulings_only(cylinder):
    layout, plate = cylinder
    slopes = plate.geometry.bevel_slopes
    step = np.radians(120.0 / 8)  # dihedral angle between neighbouring facet columns
    nonzero = np.abs(slopes) > 1e-9
    # outward normals, convex shell: every bevel widens the outer (+n) side
    assert np.allclose(slopes[nonzero], np.tan(step / 2.0), atol=1e-12)
    # each column of faces has two ruling edges, the first and last columns one each (boundary)
    assert nonzero.sum() == 2 * (8 - 1) * 5
    assert plate.metrics.max_bevel_deg == pytest.approx(np.degrees(step / 2.0), abs=1e-3)


def test_flat_tiles_lie_on_the_bed_with_their_mid_triangle_at_half_thickness(built, profile):
    layout, plate = built
    geom = plate.geometry
    t = profile.process.tile_thickness_mm
    assert np.allclose(geom.flat_vertices[:, :3, 2], 0.0) and np.allclose(geom.flat_vertices[:, 3:, 2], t)
    # the section at t/2 is the layout tile moved rigidly (the same side lengths, area and sign)
    mid = geom.section_triangles(t / 2.0)
    sides = lambda T: np.linalg.norm(T - np.roll(T, -1, axis=1), axis=2)  # noqa: E731
    assert np.allclose(sides(mid), sides(layout.tile_array()), atol=1e-9)
    P = layout.vertex_array()[layout.face_array()]
    assert np.allclose(sides(mid), sides(P), atol=1e-9)
    assert plate.metrics.tile_volume_mm3 < t * 0.5 * np.abs(np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])).sum(axis=1).sum() * 1.02


def test_folded_tiles_sit_on_their_target_triangles_and_meet_flush(built):
    layout, plate = built
    geom = plate.geometry
    P = layout.vertex_array()[layout.face_array()]
    folded_mid = geom.to_folded(np.arange(len(P)), np.concatenate([geom.mid_triangles, np.full((len(P), 3, 1), geom.thickness_mm / 2)], axis=2))
    assert np.abs(folded_mid - P).max() < 1e-9
    assert plate.metrics.folded_face_error_mm < 0.01
    assert plate.metrics.folded_penetration_mm < 1e-6


def test_folded_neighbours_share_their_side_face_and_do_not_interpenetrate(built):
    layout, plate = built
    geom = plate.geometry
    link_faces, _, _ = layout.linkage_arrays()
    hulls = [manifold3d.Manifold.hull_points(c) for c in geom.folded_vertices]
    for f, g in link_faces[::5]:
        assert (hulls[f] ^ hulls[g]).volume() < 1e-6
    total = sum(h.volume() for h in hulls)
    # vertices where many tiles meet give tiny slivers only (bisecting planes are not concurrent)
    assert plate.metrics.folded_overlap_mm3 < 1e-4 * total


def test_flat_tiles_are_separate_valid_solids(built):
    layout, plate = built
    assert plate.metrics.valid
    assert plate.tiles.status() == manifold3d.Error.NoError
    assert plate.connectors.status() == manifold3d.Error.NoError
    assert plate.metrics.flat_overlap_mm3 < 1e-6
    # nothing fused in the flat plate: one solid per tile (tabs belong to their tile)
    assert len(plate.tiles.decompose()) == len(layout.tiles)


def test_overlapping_layout_is_measured(profile):
    layout = cylinder_layout(spread=1.0)  # tiles touching along their mid-edges: the bevels overlap
    with pytest.raises(PlateError, match=r"tiles \d+ and \d+ overlap by 0\.32 mm in the flat plate \(\d+ linkages overlap"):
        build_plate(layout, profile)
    plate = build_plate(layout, profile, strict=False)
    assert plate.metrics.flat_overlap_mm3 > 0.01
    assert len(plate.tiles.decompose()) < len(layout.tiles)  # such tiles print fused
    # the wide sides of neighbours overlap by t tan(phi / 2) on every ruling
    t, half_angle = profile.process.tile_thickness_mm, np.radians(120.0 / 8) / 2
    assert plate.metrics.min_flat_gap_mm == pytest.approx(-t * np.tan(half_angle), abs=1e-5)
    assert plate.metrics.narrow_gaps == layout.linkage_arrays()[2].sum()  # all touch at mid-plane


def test_flat_gap_narrows_by_the_bevel(cylinder, profile):
    from freeshell_fab.plate.build import flat_gaps

    layout, plate = cylinder
    t, k = profile.process.tile_thickness_mm, np.tan(np.radians(120.0 / 8) / 2)
    tiles, F = layout.tile_array(), layout.face_array()
    link_faces, link_verts, _ = layout.linkage_arrays()
    # the layout position of each linkage's edge in both tiles
    corner = lambda faces, v: np.argmax(F[faces] == v[:, None], axis=1)  # noqa: E731
    xf = tiles[link_faces[:, 0], corner(link_faces[:, 0], link_verts[:, 0]), 0]
    xf2 = tiles[link_faces[:, 0], corner(link_faces[:, 0], link_verts[:, 1]), 0]
    xg = tiles[link_faces[:, 1], corner(link_faces[:, 1], link_verts[:, 0]), 0]
    ruling = np.isclose(xf, xf2)  # vertical edges in the unrolled strip: the folded ones
    assert ruling.sum() == (8 - 1) * 5
    gaps = flat_gaps(plate.geometry, link_faces)
    # at the top (wide side) the gap is the mid-plane gap less t tan(phi / 2)
    assert np.allclose(gaps[ruling], np.abs(xg - xf)[ruling] - t * k, atol=1e-9)
    retained = layout.linkage_arrays()[2]
    assert plate.metrics.min_flat_gap_mm == pytest.approx(gaps[retained].min(), abs=1e-6)
    assert plate.metrics.min_flat_gap_mm > 0 and plate.metrics.narrow_gaps == 0


# --- connectors and slots ------------------------------------------------------------------------


def test_band_and_slot_heights_stack_whole_layers(profile):
    band = connector_band(profile.process)
    assert band.connector_mm == pytest.approx((0.96, 1.44))
    assert band.slot_mm == pytest.approx((0.48, 1.92))
    fine, coarse = profile.process.connector_layer_height_mm, profile.process.tile_layer_height_mm
    for z in (*band.connector_mm, *band.slot_mm):
        assert abs(z / coarse - round(z / coarse)) < 1e-9 and abs(z / fine - round(z / fine)) < 1e-9
    assert band.connector_mm[0] - band.slot_mm[0] >= S and band.slot_mm[1] - band.connector_mm[1] >= S


def test_one_connector_per_retained_linkage_along_centroids(built, profile):
    layout, plate = built
    _, _, retained = layout.linkage_arrays()
    assert plate.metrics.connectors == retained.sum() == len(plate.connector_axes)
    centroids = plate.geometry.mid_triangles.mean(axis=1)
    faces = plate.connector_geometry.faces
    assert np.allclose(plate.connector_axes[:, 0], centroids[faces[:, 0]])
    assert np.allclose(plate.connector_axes[:, 1], centroids[faces[:, 1]])
    zmin, zmax = plate.connectors.bounding_box()[2], plate.connectors.bounding_box()[5]
    assert (zmin, zmax) == pytest.approx(plate.connector_band_mm)
    # the connector solid is the union of the strips: its volume is the outline area times the band
    c = profile.process.connector_thickness_mm
    assert plate.metrics.connector_volume_mm3 == pytest.approx(plate.connector_section().area() * c, rel=1e-6)
    strip_sum = (plate.connector_geometry.lengths_mm * profile.process.connector_width_mm * c).sum()
    assert plate.metrics.connector_volume_mm3 < strip_sum


def test_connectors_touch_tiles_only_at_their_anchors(built, profile):
    layout, plate = built
    conns = plate.connector_geometry
    z0, z1 = plate.connector_band_mm
    assert (plate.connectors ^ plate.tiles).volume() < 1e-6  # they never overlap
    assert plate.metrics.clearance_violation_mm3 < 1e-4
    # free parts grown by (almost) s on every side: no tile inside
    s = 0.98 * S
    direction = (conns.axes[:, 1] - conns.axes[:, 0]) / conns.lengths_mm[:, None]
    start = conns.axes[:, 0] + conns.anchors_mm[:, None] * direction
    end = conns.axes[:, 1] - conns.anchors_mm[:, None] * direction
    grown = extrude_between(polygons_section(rectangles(start, end, conns.width_mm / 2 + s)), z0 - s, z1 + s)
    assert (grown ^ plate.tiles).volume() < 1e-4
    # grown by more than the slot is wide, they do reach tile material
    wide = extrude_between(polygons_section(rectangles(start, end, conns.width_mm / 2 + S + 0.1)), z0, z1)
    assert (wide ^ plate.tiles).volume() > 0.01
    # anchors: the strip's first anchor_length next to each centroid is surrounded by tile
    anchor = polygons_section(rectangles(conns.axes[:, 0], start, conns.width_mm / 2 + 0.05))
    pocket_walls = extrude_between(anchor, z0 - 0.05, z1 + 0.05) - plate.connectors
    assert (pocket_walls ^ plate.tiles).volume() > 0.5 * (pocket_walls.volume())


def test_analytic_sections_equal_the_solid(built):
    _, plate = built
    for z in (0.12, 0.6, 1.0, 1.2, 1.7, 2.3):
        exact = plate.tile_section(z)
        sliced = plate.tiles.slice(z)
        assert exact.area() == pytest.approx(sliced.area(), rel=1e-6)
        assert (exact ^ sliced).area() == pytest.approx(exact.area(), rel=1e-6)


# --- interlocks ---------------------------------------------------------------------------------


def test_interlocks_on_cut_linkages_clear_other_tiles(built):
    layout, plate = built
    _, _, retained = layout.linkage_arrays()
    locks = plate.interlocks
    m = plate.metrics
    assert len(locks.faces) == (~retained).sum() == m.interlocks + m.interlocks_skipped
    assert m.interlocks > 0
    assert len(locks.tabs) == m.interlocks
    geom = plate.geometry
    lo, hi = locks.tab_mm
    for tab_2d, j in zip(locks.tabs, locks.tab_of):
        f = locks.faces[j, 0]
        tab = polygons_section(tab_2d[None]).offset(S * 0.98, manifold3d.JoinType.Round)
        others = np.delete(np.arange(len(geom.mid_triangles)), f)
        for z in (lo + 1e-3, hi - 1e-3):
            tris = geom.section_triangles(z)[others]
            d1, d2 = tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
            clockwise = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0] < 0
            tris = np.where(clockwise[:, None, None], tris[:, ::-1], tris)
            assert (tab ^ polygons_section(tris)).area() < 1e-6


def test_folded_tab_enters_the_notch_without_hitting_its_tile(built):
    _, plate = built
    locks, geom = plate.interlocks, plate.geometry
    lo, hi = locks.tab_mm
    assert len(locks.tabs) and sorted(set(locks.notch_of)) == sorted(locks.tab_of)
    for tab_2d, j in zip(locks.tabs, locks.tab_of):
        f, g = locks.faces[j]
        tab = np.concatenate([np.c_[tab_2d, np.full(len(tab_2d), z)] for z in (lo, hi)])
        tab_solid = manifold3d.Manifold.hull_points(geom.to_folded([f], tab[None])[0])
        notches = []
        for notch, (nlo, nhi) in zip(
            [locks.notches[i] for i in np.flatnonzero(locks.notch_of == j)],
            [locks.notch_mm[i] for i in np.flatnonzero(locks.notch_of == j)],
        ):
            pts = np.concatenate([np.c_[notch, np.full(len(notch), z)] for z in (nlo, nhi)])
            notches.append(manifold3d.Manifold.hull_points(geom.to_folded([g], pts[None])[0]))
        notch = manifold3d.Manifold.batch_boolean(notches, manifold3d.OpType.Add)
        inside_g = tab_solid ^ manifold3d.Manifold.hull_points(geom.folded_vertices[g])
        # folded, the tab reaches into tile g, and all of it that does lies in g's notch
        assert inside_g.volume() > 0.05
        assert (inside_g - notch).volume() < 1e-3 * inside_g.volume()


def test_tight_gaps_shorten_or_skip_interlocks(profile):
    plate = build_plate(cylinder_layout(spread=1.06), profile)
    assert plate.metrics.min_flat_gap_mm > 0
    m = plate.metrics
    assert m.interlocks_skipped + m.interlocks_shortened > 0
    assert len(plate.tiles.decompose()) == m.tiles


# --- placement, errors, files --------------------------------------------------------------------


def test_plate_is_centred_on_the_bed(built, profile):
    _, plate = built
    lo, hi = np.array(plate.metrics.bbox_mm[:2]), np.array(plate.metrics.bbox_mm[2:])
    bed = np.array([profile.printer.bed_x_mm, profile.printer.bed_y_mm])
    assert np.allclose((lo + hi) / 2, bed / 2, atol=0.5)
    assert plate.metrics.fits_bed


def test_long_plate_is_rotated_to_fit(profile):
    layout = cylinder_layout(radius=80, angle_deg=190, nu=24, nv=1, length=8, spread=1.05)
    plate = build_plate(layout, profile)
    assert plate.metrics.rotation_deg != 0.0 and plate.metrics.fits_bed
    usable = profile.printer.bed_x_mm - 2 * profile.printer.bed_margin_mm
    assert max(plate.metrics.size_mm) <= usable


def test_too_large_plate_says_by_how_much(profile):
    layout = cylinder_layout(radius=200, angle_deg=180, nu=16, nv=6, length=300, spread=1.1)
    with pytest.raises(PlateError, match=r"mm too large for printer 'x1'.*printable area 250\.0 x 250\.0 mm"):
        build_plate(layout, profile)
    plate = build_plate(layout, profile, strict=False)
    assert not plate.metrics.fits_bed


def test_mirrored_layout_prints_the_other_side_up(cylinder, profile):
    layout, plate = cylinder
    mirrored = with_tiles(layout, layout.tile_array() * [-1.0, 1.0])
    other = build_plate(mirrored, profile)
    assert other.geometry.orientation == -plate.geometry.orientation
    assert other.metrics.tile_volume_mm3 == pytest.approx(plate.metrics.tile_volume_mm3, rel=1e-6)
    assert other.metrics.folded_face_error_mm < 0.01 and other.metrics.flat_overlap_mm3 < 1e-6


def test_one_mirrored_tile_is_refused(cylinder, profile):
    layout, _ = cylinder
    tiles = layout.tile_array()
    tiles[5] = tiles[5] * [-1.0, 1.0] + [2 * tiles[5, :, 0].mean(), 0]  # reflected in place
    with pytest.raises(PlateError, match=r"1 mirrored tile\(s\) \(first: tile 5\)"):
        build_plate(with_tiles(layout, tiles), profile)


def test_non_rigid_tile_is_refused(cylinder, profile):
    layout, _ = cylinder
    tiles = layout.tile_array()
    tiles[7, 0] += [0.5, 0.0]
    with pytest.raises(PlateError, match=r"layout tile 7 differs from its target triangle by"):
        build_plate(with_tiles(layout, tiles), profile)


def test_tile_too_small_for_its_bevels(profile):
    # 0.5 mm wide tiles folded by 60 degrees: a 1.2 mm bevel at tan(30 deg) eats the whole width
    layout = cylinder_layout(radius=0.5, angle_deg=180, nu=3, nv=2, length=3)
    with pytest.raises(PlateError, match=r"tile \d+ is too small for its bevels"):
        tile_geometry(layout.vertex_array(), layout.face_array(), layout.tile_array(),
                      *layout.linkage_arrays()[:2], thickness_mm=2.4)


def test_3mf_round_trip_keeps_two_named_objects(cylinder, tmp_path):
    import zipfile

    import trimesh

    _, plate = cylinder
    path = tmp_path / "plate.3mf"
    save_plate(plate, path)
    scene = trimesh.load(path)
    assert set(scene.geometry) == {"tiles", "connectors"}
    with zipfile.ZipFile(path) as archive:
        model = archive.read("3D/3dmodel.model").decode()
    assert 'name="tiles"' in model and 'name="connectors"' in model and 'unit="millimeter"' in model
    assert scene.geometry["tiles"].volume == pytest.approx(plate.metrics.tile_volume_mm3, rel=1e-6)
    assert scene.geometry["connectors"].volume == pytest.approx(plate.metrics.connector_volume_mm3, rel=1e-6)
    stl = tmp_path / "plate.stl"
    save_plate(plate, stl)
    mesh = trimesh.load(stl)
    assert mesh.volume == pytest.approx(plate.metrics.tile_volume_mm3 + plate.metrics.connector_volume_mm3, rel=1e-5)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plate.3mf", "plate.stl"]  # no temporary files left


def test_save_plate_refuses_unknown_format(cylinder, tmp_path):
    _, plate = cylinder
    with pytest.raises(PlateError, match=r"plate\.obj: unknown plate format '\.obj'"):
        save_plate(plate, tmp_path / "plate.obj")
    assert not any(tmp_path.iterdir())


def test_fold_tiles_from_a_layout_matches_the_plate(cylinder, profile):
    layout, plate = cylinder
    from_layout, from_plate = fold_tiles(layout, profile), fold_tiles(plate)
    assert from_layout.is_watertight
    assert np.allclose(from_layout.vertices, from_plate.vertices, atol=1e-9)
    assert from_layout.volume == pytest.approx(sum(manifold3d.Manifold.hull_points(c).volume() for c in plate.geometry.folded_vertices), rel=1e-9)
    with pytest.raises(PlateError, match="needs the profile"):
        fold_tiles(layout)


def test_real_flattened_hemisphere(profile):
    """A hemisphere flattened by the flattening stage builds into a clean plate."""
    import trimesh

    from freeshell_fab.flatten import flatten

    sphere = trimesh.creation.icosphere(subdivisions=2, radius=60.0)
    sphere.update_faces(sphere.triangles_center[:, 2] > 0)
    sphere.remove_unreferenced_vertices()
    layout = flatten(np.asarray(sphere.vertices), np.asarray(sphere.faces), shrink_rate=profile.shrink_rate())
    plate = build_plate(layout, profile)
    m = plate.metrics
    assert m.valid and m.fits_bed and m.flat_overlap_mm3 < 1e-6 and m.clearance_violation_mm3 < 1e-4
    assert m.folded_face_error_mm < 0.01 and m.folded_penetration_mm < 1e-6
    assert m.connectors == layout.metrics["retained"] and m.tiles == len(layout.tiles)
    assert len(plate.tiles.decompose()) == m.tiles


def test_short_connectors_keep_half_their_length_free(profile):
    layout = cylinder_layout(nu=25, nv=5)  # 3.35 mm wide tiles: neighbours' centroids 1-5 mm apart
    plate = build_plate(layout, profile)
    conns = plate.connector_geometry
    lengths = conns.lengths_mm
    assert (lengths < 4 * profile.process.anchor_length_mm).any()
    assert np.allclose(conns.anchors_mm, np.minimum(profile.process.anchor_length_mm, lengths / 4))
    assert plate.metrics.clearance_violation_mm3 < 1e-4 and len(plate.tiles.decompose()) == plate.metrics.tiles


def test_overlap_away_from_connectors_is_refused(cylinder, profile):
    layout, _ = cylinder
    tiles = layout.tile_array()
    tiles[0] += tiles[30].mean(axis=0) - tiles[0].mean(axis=0)  # onto a tile that is not its neighbour
    data = with_tiles(layout, tiles).model_dump()
    for link in data["linkages"]:
        link["retained"] = link["retained"] and 0 not in link["faces"]
    moved = Layout.model_validate(data)
    with pytest.raises(PlateError, match=r"tiles overlap in the flat plate \(\d+\.\d mm\^3, none of them across a connector\)"):
        build_plate(moved, profile)


def test_plate_without_connectors_has_only_tiles(cylinder, profile, tmp_path):
    import trimesh

    layout, _ = cylinder
    data = layout.model_dump()
    for link in data["linkages"]:
        link["retained"] = False
    plate = build_plate(Layout.model_validate(data), profile)
    assert plate.metrics.connectors == 0 and plate.connectors.is_empty() and plate.metrics.valid
    assert plate.metrics.interlocks + plate.metrics.interlocks_skipped == len(layout.linkages)
    save_plate(plate, tmp_path / "plate.3mf")
    assert set(trimesh.load(tmp_path / "plate.3mf").geometry) == {"tiles"}


@pytest.mark.parametrize("name", ["hemisphere", "mask"])
def test_paper_examples_flattened_build_clean_plates(name, profile):
    """The paper's hemisphere and mask, remeshed to the paper's face counts and flattened."""
    from freeshell_fab.examples import PAPER_FACES, make_example
    from freeshell_fab.flatten import flatten
    from freeshell_fab.mesh import remesh

    V, F = remesh(*make_example(name), faces=PAPER_FACES[name])
    layout = flatten(V, F, shrink_rate=profile.shrink_rate(), cutting_rate=profile.process.cutting_rate)
    plate = build_plate(layout, profile)
    m = plate.metrics
    assert m.valid and m.fits_bed and m.tiles == len(F)
    assert m.flat_overlap_mm3 < 0.01 and m.clearance_violation_mm3 < 1e-4
    assert m.folded_face_error_mm < 0.01 and m.folded_penetration_mm < 1e-6
    assert m.connectors == layout.metrics["retained"] and m.interlocks + m.interlocks_skipped == layout.metrics["cut"]
    assert m.interlocks > 0
    # analytic layers equal the solid at a coarse layer, in the band and in the slot
    for z in (0.12, 0.72, 1.2):
        assert plate.tile_section(z).area() == pytest.approx(plate.tiles.slice(z).area(), rel=1e-6)
