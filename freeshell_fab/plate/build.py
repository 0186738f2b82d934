"""Build the flat plate from a layout: place it on the bed, make the solids, check them, save them.

``build_plate`` turns a :class:`~freeshell_fab.layout.Layout` into a :class:`Plate`: the bevelled
tiles (:mod:`.tiles`) placed on the printer bed (rotated in the plane when that is what makes it
fit), one connector per retained linkage in its slots (:mod:`.connectors`), and a snap interlock
per cut linkage (:mod:`.interlocks`). Every check of the plate is measured on the solids and
reported in :class:`PlateMetrics`. ``fold_tiles`` gives the folded preview, ``save_plate`` the
3MF (objects ``tiles`` and ``connectors``) or STL file.

Example
-------
>>> plate = build_plate(load_layout("layout.json"), resolve_profile("x1-pla"))
>>> save_plate(plate, "plate.3mf")
>>> _ = fold_tiles(plate).export("folded.stl")
>>> Path("plate.3mf").stat().st_size > 0 and Path("folded.stl").stat().st_size > 0
True
"""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path

import numpy as np

from freeshell_fab.errors import PlateError
from freeshell_fab.fileio import atomic_path
from freeshell_fab.plate.connectors import (
    ConnectorGeometry,
    connector_band,
    connector_geometry,
    extrude_between,
    polygons_section,
    rectangles,
)
from freeshell_fab.plate.interlocks import FULL, SHORTENED, SKIPPED, Interlocks, interlock_geometry
from freeshell_fab.plate.model import Plate, PlateMetrics
from freeshell_fab.plate.tiles import TileGeometry, prism_faces, prism_volumes, tile_geometry
from freeshell_fab.progress import ProgressCallback, no_progress

#: Connector clearance is checked at this fraction of ``slot_clearance_mm`` (float tolerance).
_CLEARANCE_CHECK = 0.99
_ANGLE_STEP_DEG = 1.0
#: Neighbouring tiles closer than this (mm, about half a line width) may fuse while printing.
NARROW_GAP_MM = 0.2
#: Flat tiles overlapping less than this deep across a connector (mm) or in all (mm^3) only touch at
#: an edge while printing, like a narrow gap: reported, not refused.
OVERLAP_TOLERANCE_MM = NARROW_GAP_MM
OVERLAP_TOLERANCE_MM3 = 1.0


def build_plate(layout, profile, progress: ProgressCallback | None = None, strict: bool = True) -> Plate:
    """The printable flat plate of ``layout`` for ``profile``, in bed coordinates (mm).

    Inputs: a Layout (target mesh, 2D tiles, linkages; mm) and a Profile (tile thickness,
    connector width/thickness, slot clearance, anchor length, layer heights, bed size and margin).
    Output: :class:`Plate`. Raises PlateError when the layout cannot be built as tiles (mirrored or
    non-rigid tiles, tiles too small) or, when ``strict``, when tiles overlap in the flat plate
    (deeper than ``OVERLAP_TOLERANCE_MM`` across a connector or more than
    ``OVERLAP_TOLERANCE_MM3`` in all: they would print fused) or the plate does not fit the bed
    (the messages say by how much).
    ``strict=False`` builds and reports such a plate anyway, for inspection.

    Example: ``build_plate(layout, resolve_profile("x1-pla")).metrics.fits_bed`` is True.
    """
    report = progress or no_progress
    started = time.perf_counter()
    process, printer = profile.process, profile.printer
    link_faces, retained, geom = _layout_tiles(layout, process, report)
    rotation_deg, geom = _place_on_bed(geom, printer, strict)
    band = connector_band(process)
    centroids = geom.mid_triangles.mean(axis=1)

    report(0.2, "connectors")
    conns = connector_geometry(
        centroids, link_faces[retained], process.connector_width_mm, process.anchor_length_mm, process.slot_clearance_mm
    )
    report(0.3, "interlocks")
    locks = interlock_geometry(geom, link_faces[~retained], band, process)

    report(0.45, "solids")
    plate = _assemble(geom, conns, locks, band, link_faces, retained, profile, strict, report,
                      int(layout.metrics.get("joinable_groups", 1)))
    plate.metrics.rotation_deg = rotation_deg
    plate.metrics.seconds = round(time.perf_counter() - started, 3)
    report(1.0, f"{plate.metrics.tiles} tiles, {plate.metrics.connectors} connectors")
    return plate


def _layout_tiles(layout, process, report: ProgressCallback):
    """The layout's linkages (faces, retained mask) and its bevelled tiles where the layout puts them."""
    link_faces, link_verts, retained = layout.linkage_arrays()
    report(0.05, "tiles")
    geom = tile_geometry(
        layout.vertex_array(), layout.face_array(), layout.tile_array(), link_faces, link_verts, process.tile_thickness_mm
    )
    return link_faces, retained, geom


def build_plates(layout, profile, progress: ProgressCallback | None = None, strict: bool = True) -> list[Plate]:
    """The printable plates of ``layout``: one :class:`Plate` (``build_plate``) for a layout in one
    piece, else one per bed load of its parts (``layout.split``), in bed coordinates each.

    The parts are turned and packed onto plates by :func:`~freeshell_fab.plate.packing.pack_parts`
    (several small parts may share one); every join between parts gets its snap interlock (the
    tab on one plate, the notch on the other), measured with the parts where they are printed.
    Each plate's metrics and checks are its own; the folded checks are of the whole shell. A
    plate's ``index`` (1..) and ``parts`` (1-based) say what it holds.

    Example: ``[p.parts for p in build_plates(split, resolve_profile("ender3-pla"))]`` is [(1,), (2,)]."""
    if layout.split is None:
        return [build_plate(layout, profile, progress, strict)]
    from freeshell_fab.plate.packing import pack_parts
    from freeshell_fab.plate.split import PartArea

    report = progress or no_progress
    started = time.perf_counter()
    process, printer = profile.process, profile.printer
    link_faces, retained, geom = _layout_tiles(layout, process, report)
    folded = folded_checks(geom, link_faces)  # the whole shell, wherever the parts are printed
    part = layout.part_array()
    split = layout.split
    area = PartArea(*split.area_mm, diameter=printer.usable_bed_mm[0] if printer.bed_shape == "circular" else None)
    points = geom.flat_vertices[..., :2]
    placements = pack_parts([points[tiles].reshape(-1, 2) for tiles in split.parts], printer, area)
    # every plate in one frame, side by side, so the interlocks see only their own plate's tiles
    pitch = np.array([printer.bed_x_mm + 100.0, 0.0])
    rotations = np.stack([placements[k].rotation() for k in part])
    offsets = np.array([np.add(placements[k].offset_mm, placements[k].plate * pitch) for k in part])
    placed = geom.moved_each(rotations, offsets)
    band = connector_band(process)
    report(0.2, "connectors")
    conns = connector_geometry(placed.mid_triangles.mean(axis=1), link_faces[retained], process.connector_width_mm,
                               process.anchor_length_mm, process.slot_clearance_mm)
    report(0.3, "interlocks")
    locks = interlock_geometry(placed, link_faces[~retained], band, process)
    plate_of_tile = np.array([placements[k].plate for k in part])
    plates = []
    count = 1 + max(p.plate for p in placements)
    for index in range(count):
        report(0.35 + 0.6 * index / count, f"plate {index + 1} of {count}")
        tiles = np.flatnonzero(plate_of_tile == index)
        local = np.full(len(part), -1, dtype=np.int64)
        local[tiles] = np.arange(len(tiles))
        back = -index * pitch
        sub_geom = placed.subset(tiles).moved(np.eye(2), back)
        inside = np.all(local[link_faces] >= 0, axis=1)
        plate = _assemble(sub_geom, _connectors_on(conns, local, back), _interlocks_on(locks, local, back), band,
                          local[link_faces[inside]], retained[inside], profile, strict, no_progress,
                          int(layout.metrics.get("joinable_groups", 1)), folded)
        plate.index = index + 1
        plate.parts = tuple(sorted(p.part + 1 for p in placements if p.plate == index))
        plate.metrics.seconds = round(time.perf_counter() - started, 3)
        plates.append(plate)
    report(1.0, f"{len(plates)} plates, {len(split.parts)} parts")
    return plates


def _connectors_on(conns: ConnectorGeometry, local: np.ndarray, shift: np.ndarray) -> ConnectorGeometry:
    """The connectors whose tiles are both on one plate (``local`` (m,) tile -> plate index, -1 off
    it), renumbered and moved by ``shift`` (mm)."""
    rows = np.all(local[conns.faces] >= 0, axis=1)
    return dataclasses.replace(
        conns, faces=local[conns.faces[rows]], axes=conns.axes[rows] + shift, strips=conns.strips[rows] + shift,
        free=conns.free[rows] + shift, slots=conns.slots[rows] + shift, anchors_mm=conns.anchors_mm[rows])


def _interlocks_on(locks: Interlocks, local: np.ndarray, shift: np.ndarray) -> Interlocks:
    """The interlocks with a tile on one plate: the tabs of its male tiles and the notches of its
    female tiles, moved by ``shift`` (mm); ``faces`` renumbered, -1 for a tile on another plate."""
    faces = local[locks.faces]
    rows = np.flatnonzero(np.any(faces >= 0, axis=1))
    row_of = np.full(len(faces), -1, dtype=np.int64)
    row_of[rows] = np.arange(len(rows))
    tabs = [k for k, j in enumerate(locks.tab_of) if faces[j, 0] >= 0]
    notches = [k for k, j in enumerate(locks.notch_of) if faces[j, 1] >= 0]
    return dataclasses.replace(
        locks, faces=faces[rows], status=locks.status[rows], lengths_mm=locks.lengths_mm[rows],
        tabs=[locks.tabs[k] + shift for k in tabs], notches=[locks.notches[k] + shift for k in notches],
        notch_mm=[locks.notch_mm[k] for k in notches],
        tab_of=row_of[locks.tab_of[tabs]] if tabs else np.zeros(0, dtype=np.int64),
        notch_of=row_of[locks.notch_of[notches]] if notches else np.zeros(0, dtype=np.int64))


def _assemble(geom: TileGeometry, conns: ConnectorGeometry, locks: Interlocks, band, link_faces: np.ndarray,
              retained: np.ndarray, profile, strict: bool, report: ProgressCallback, groups: int,
              folded: tuple[float, float, float] | None = None) -> Plate:
    """The solids and checks of one plate whose tiles, connectors and interlocks are placed (bed
    coordinates, mm); ``link_faces`` (L,2) the linkages among its tiles, ``folded`` the folded
    checks when they are of a larger shell than this plate's tiles."""
    import manifold3d

    printer = profile.printer
    # each tile its own solid, so the union resolves (and measures) any overlap in the layout
    prisms = [manifold3d.Manifold.hull_points(corners) for corners in geom.flat_vertices]
    bare = manifold3d.Manifold.batch_boolean(prisms, manifold3d.OpType.Add)
    prism_total = float(prism_volumes(geom.flat_vertices, geom.orientation).sum())
    flat_overlap = max(prism_total - bare.volume(), 0.0)
    gaps = flat_gaps(geom, link_faces[retained])  # connected neighbours face each other across a gap
    if strict and (flat_overlap > OVERLAP_TOLERANCE_MM3 or gaps.min(initial=0.0) < -OVERLAP_TOLERANCE_MM):
        raise PlateError(_overlap_message(gaps, link_faces[retained], flat_overlap, geom.thickness_mm, groups))
    has_connectors = len(conns.faces) > 0
    strips = extrude_between(polygons_section(conns.strips), *band.connector_mm) if has_connectors else manifold3d.Manifold()
    slots = extrude_between(polygons_section(conns.slots), *band.slot_mm) if has_connectors else manifold3d.Manifold()
    cuts = manifold3d.Manifold.batch_boolean([slots, strips, locks.notch_solid()], manifold3d.OpType.Add)
    tiles = (bare + locks.tab_solid()) - cuts

    report(0.7, "checks")
    clearance = _clearance_violation(tiles, conns, band) if has_connectors else 0.0
    face_error, penetration, folded_overlap = folded if folded is not None else folded_checks(geom, link_faces)
    valid = all(
        solid.status() == manifold3d.Error.NoError for solid in (tiles, strips)
    ) and not tiles.is_empty()
    lo, hi = _bounds_xy([tiles, strips])
    usable = np.array(printer.usable_bed_mm)
    fits = _fits(lo, hi, printer)
    if strict and not fits:
        raise PlateError(_misfit_message(hi - lo, printer, usable))
    placed = np.isin(locks.status, (FULL, SHORTENED)) & (locks.faces[:, 0] >= 0)  # counted on the male tile's plate
    metrics = PlateMetrics(
        tiles=len(geom.flat_vertices),
        connectors=len(conns.faces),
        interlocks=int(placed.sum()),
        interlocks_shortened=int(((locks.status == SHORTENED) & (locks.faces[:, 0] >= 0)).sum()),
        interlocks_skipped=int(((locks.status == SKIPPED) & (locks.faces[:, 0] >= 0)).sum()),
        tile_volume_mm3=round(tiles.volume(), 3),
        connector_volume_mm3=round(strips.volume(), 3),
        bbox_mm=[round(float(v), 3) for v in (*lo, *hi)],
        size_mm=[round(float(v), 3) for v in hi - lo],
        bed_mm=[printer.bed_x_mm, printer.bed_y_mm],
        fits_bed=fits,
        rotation_deg=0.0,
        thickness_mm=geom.thickness_mm,
        connector_band_mm=list(band.connector_mm),
        slot_mm=list(band.slot_mm),
        max_bevel_deg=round(float(np.degrees(np.arctan(np.abs(geom.bevel_slopes).max(initial=0.0)))), 3),
        congruence_error_mm=geom.congruence_error_mm,
        flat_overlap_mm3=round(flat_overlap, 6),
        clearance_violation_mm3=round(clearance, 6),
        min_flat_gap_mm=round(float(gaps.min(initial=np.inf)), 6) if len(gaps) else 0.0,
        narrow_gaps=int((gaps < NARROW_GAP_MM).sum()),
        folded_face_error_mm=face_error,
        folded_penetration_mm=penetration,
        folded_overlap_mm3=round(folded_overlap, 6),
        valid=valid,
        seconds=0.0,
    )
    return Plate(
        tiles=tiles,
        connectors=strips,
        connector_axes=conns.axes,
        connector_band_mm=band.connector_mm,
        thickness_mm=geom.thickness_mm,
        metrics=metrics,
        geometry=geom,
        connector_geometry=conns,
        interlocks=locks,
        band=band,
    )


def fold_tiles(plate_or_layout, profile=None):
    """The folded preview: every bare tile (no slots or interlocks) at its 3D target position.

    Input: a :class:`Plate`, or a Layout with the ``profile`` whose tile thickness to use.
    Output: a ``trimesh.Trimesh`` in the target's coordinates (mm), one closed prism per tile.
    Example: ``fold_tiles(plate).export("folded.stl")``."""
    import trimesh

    if isinstance(plate_or_layout, Plate):
        geom = plate_or_layout.geometry
    else:
        if profile is None:
            raise PlateError("fold_tiles: a layout needs the profile whose tile thickness to use")
        geom = _layout_tiles(plate_or_layout, profile.process, no_progress)[2]
    faces = prism_faces(len(geom.folded_vertices), geom.orientation)
    return trimesh.Trimesh(geom.folded_vertices.reshape(-1, 3), faces, process=False)


def folded_checks(geom: TileGeometry, link_faces: np.ndarray) -> tuple[float, float, float]:
    """Folded fit of the tiles, in mm and mm^3.

    Returns (side-face mismatch, neighbour penetration, overlap volume): the largest distance from
    a corner of tile f's side face on a linkage to the matching (top or bottom) edge line of tile
    g's side face (0 when the faces are flush); the deepest any corner of g lies inside f's side
    plane (0: the shared plane separates them, so neighbours cannot interpenetrate); and the
    volume shared by all folded tiles (neighbours and tiles meeting only at a vertex).
    Example: ``folded_checks(plate.geometry, layout.linkage_arrays()[0])`` is about (1e-12, 0, 0.1)."""
    import manifold3d

    error = penetration = 0.0
    if len(link_faces):
        f, g = link_faces[:, 0], link_faces[:, 1]
        edge_f = np.argmax(geom.neighbours[f] == g[:, None], axis=1)
        edge_g = np.argmax(geom.neighbours[g] == f[:, None], axis=1)
        corners_f, corners_g = geom.folded_vertices[f], geom.folded_vertices[g]
        rows = np.arange(len(f))[:, None]
        for level in (0, 3):  # bottom corners, then top corners
            pf = corners_f[rows, level + np.stack([edge_f, (edge_f + 1) % 3], axis=1)]
            qa, qb = corners_g[rows[:, 0], level + edge_g], corners_g[rows[:, 0], level + (edge_g + 1) % 3]
            direction = (qb - qa) / np.linalg.norm(qb - qa, axis=1, keepdims=True)
            rel = pf - qa[:, None]
            along = np.einsum("lkj,lj->lk", rel, direction)
            error = max(error, float(np.linalg.norm(rel - along[..., None] * direction[:, None], axis=2).max()))
        a, b = corners_f[rows[:, 0], edge_f], corners_f[rows[:, 0], (edge_f + 1) % 3]
        normal = np.cross(b - a, corners_f[rows[:, 0], edge_f + 3] - a)
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        normal *= np.sign(np.einsum("lj,lj->l", a - corners_f.mean(axis=1), normal))[:, None]  # outward of f
        depth = -np.einsum("lkj,lj->lk", corners_g - a[:, None], normal)
        penetration = max(float(depth.max()), 0.0)
    prisms = [manifold3d.Manifold.hull_points(corners) for corners in geom.folded_vertices]
    union = manifold3d.Manifold.batch_boolean(prisms, manifold3d.OpType.Add)
    total = float(prism_volumes(geom.folded_vertices, geom.orientation).sum())
    return error, penetration, max(total - union.volume(), 0.0)


def flat_gaps(geom: TileGeometry, link_faces: np.ndarray) -> np.ndarray:
    """The narrowest gap (mm) between the two flat tiles of each linkage (L,2), (L,).

    Measured at the bottom and the top face, where the bevels make it smallest: from each of tile
    g's two corners on the shared edge to the line of tile f's side face (negative: the tiles
    overlap). For a mid-plane gap a and bevel slope k it is a - t |k| on the side the fold closes
    towards. Meaningful for tiles that face each other across their edge (retained linkages).
    Example: ``flat_gaps(plate.geometry, layout.linkage_arrays()[0]).min()``."""
    if len(link_faces) == 0:
        return np.zeros(0)
    f, g = link_faces[:, 0], link_faces[:, 1]
    edge_f = np.argmax(geom.neighbours[f] == g[:, None], axis=1)
    edge_g = np.argmax(geom.neighbours[g] == f[:, None], axis=1)
    gaps = []
    for level in (0, 3):  # bottom face, top face
        a = geom.flat_vertices[f, level + edge_f, :2]
        b = geom.flat_vertices[f, level + (edge_f + 1) % 3, :2]
        opposite = geom.flat_vertices[f, level + (edge_f + 2) % 3, :2]
        normal = np.stack([b[:, 1] - a[:, 1], a[:, 0] - b[:, 0]], axis=1)
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        normal *= np.sign(np.einsum("lj,lj->l", a - opposite, normal))[:, None]  # outward of f
        for corner in (edge_g, (edge_g + 1) % 3):
            q = geom.flat_vertices[g, level + corner, :2]
            gaps.append(np.einsum("lj,lj->l", q - a, normal))
    return np.min(gaps, axis=0)


def save_plate(plate: Plate, path: str | os.PathLike) -> None:
    """Write the plate as ``.3mf`` (two objects named ``tiles`` and ``connectors``, so slicers can
    give them different layer heights; no ``connectors`` when there are none) or ``.stl`` (both
    in one mesh), atomically.

    Raises PlateError for another extension. Example: ``save_plate(plate, "plate.3mf")``."""
    import trimesh

    target = Path(path)
    suffix = target.suffix.lower()
    if suffix not in (".3mf", ".stl"):
        raise PlateError(f"{target}: unknown plate format '{target.suffix}'; use .3mf or .stl")
    # a plate without connectors (every linkage cut) has no 'connectors' object: slicers refuse empty ones
    meshes = {name: _to_trimesh(solid) for name, solid in (("tiles", plate.tiles), ("connectors", plate.connectors)) if not solid.is_empty()}
    with atomic_path(target) as tmp:
        if suffix == ".3mf":
            scene = trimesh.Scene()
            for name, mesh in meshes.items():
                scene.add_geometry(mesh, geom_name=name, node_name=name)
            data = scene.export(file_type="3mf")
        else:
            data = trimesh.util.concatenate(list(meshes.values())).export(file_type="stl")
        tmp.write_bytes(data)


#: Distance (mm) between neighbouring plates in a multi-plate 3MF, beyond the bed width.
PLATE_PITCH_GAP_MM = 20.0


def save_plates(plates: list[Plate], path: str | os.PathLike) -> None:
    """Write the plates of a layout: one plate as :func:`save_plate` does; several into one
    ``.3mf`` with one build item per plate, object ``plate<k>`` made of the components
    ``plate<k>-tiles`` and ``plate<k>-connectors`` (bed coordinates), the items side by side
    along x (bed width + ``PLATE_PITCH_GAP_MM`` apart), atomically.

    Raises PlateError for another extension. Example: ``save_plates(build_plates(split, profile), "plate.3mf")``."""
    import trimesh

    if len(plates) == 1:
        save_plate(plates[0], path)
        return
    target = Path(path)
    if target.suffix.lower() != ".3mf":
        raise PlateError(f"{target}: a layout split over {len(plates)} plates is written as .3mf (one build item per plate)")
    scene = trimesh.Scene()
    for plate in plates:
        name = f"plate{plate.index}"
        pitch = (plate.index - 1) * (plate.metrics.bed_mm[0] + PLATE_PITCH_GAP_MM)
        scene.graph.update(frame_to=name, frame_from=scene.graph.base_frame,
                           matrix=trimesh.transformations.translation_matrix([pitch, 0.0, 0.0]))
        for kind, solid in (("tiles", plate.tiles), ("connectors", plate.connectors)):
            if not solid.is_empty():
                scene.add_geometry(_to_trimesh(solid), geom_name=f"{name}-{kind}", node_name=f"{name}-{kind}", parent_node_name=name)
    with atomic_path(target) as tmp:
        tmp.write_bytes(scene.export(file_type="3mf"))


def _to_trimesh(solid):
    import trimesh

    mesh = solid.to_mesh64()
    return trimesh.Trimesh(np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts), process=False)


def _clearance_violation(tiles, conns, band) -> float:
    """Tile volume (mm^3) within the clearance of a connector's free part (0 when they are free)."""
    s = conns.clearance_mm * _CLEARANCE_CHECK
    axes = conns.axes
    direction = (axes[:, 1] - axes[:, 0]) / conns.lengths_mm[:, None]
    start = axes[:, 0] + conns.anchors_mm[:, None] * direction
    end = axes[:, 1] - conns.anchors_mm[:, None] * direction
    grown = rectangles(start, end, conns.width_mm / 2.0 + s)
    z0, z1 = band.connector_mm
    envelope = extrude_between(polygons_section(grown), z0 - s, z1 + s)
    return float((envelope ^ tiles).volume())


def _bounds_xy(solids) -> tuple[np.ndarray, np.ndarray]:
    boxes = np.array([s.bounding_box() for s in solids if not s.is_empty()])
    return boxes[:, :2].min(axis=0), boxes[:, 3:5].max(axis=0)


def _fits(lo: np.ndarray, hi: np.ndarray, printer, tolerance: float = 1e-6) -> bool:
    margin = printer.bed_margin_mm
    if printer.bed_shape == "circular":
        centre = np.array([printer.bed_x_mm, printer.bed_y_mm]) / 2.0
        corners = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
        return bool(np.linalg.norm(corners - centre, axis=1).max() <= printer.bed_x_mm / 2.0 - margin + tolerance)
    bed = np.array([printer.bed_x_mm, printer.bed_y_mm])
    return bool(np.all(lo >= margin - tolerance) and np.all(hi <= bed - margin + tolerance))


def _place_on_bed(geom: TileGeometry, printer, strict: bool) -> tuple[float, TileGeometry]:
    """Rotate (if that is what makes it fit) and centre the tiles on the bed."""
    from freeshell_fab.plate.split import half_turn, rotated_extents

    points = geom.flat_vertices[..., :2].reshape(-1, 2)
    usable = np.array(printer.usable_bed_mm)
    angles = half_turn(_ANGLE_STEP_DEG)
    c, s = np.cos(angles), np.sin(angles)
    extents = rotated_extents(points[None], -angles)[0]  # the points turned by each angle
    size = extents[:, [1, 3]] - extents[:, [0, 2]]
    if printer.bed_shape == "circular":
        overflow = np.linalg.norm(size, axis=1) - min(usable)
    else:
        overflow = (size - usable).max(axis=1)
    best = 0 if overflow[0] <= 0 else int(np.argmin(overflow))
    if strict and overflow[best] > 0:
        raise PlateError(_misfit_message(size[best], printer, usable))
    rotation = np.array([[c[best], -s[best]], [s[best], c[best]]])
    rotated = points @ rotation.T
    centre = (rotated.min(axis=0) + rotated.max(axis=0)) / 2.0
    offset = np.array([printer.bed_x_mm, printer.bed_y_mm]) / 2.0 - centre
    return float(np.degrees(angles[best])), geom.moved(rotation, offset)


def _overlap_message(gaps: np.ndarray, link_faces: np.ndarray, volume: float, thickness: float, groups: int = 1) -> str:
    from freeshell_fab.flatten.targets import unjoinable_advice

    bad = gaps < -OVERLAP_TOLERANCE_MM
    if bad.any():
        worst = int(np.argmin(gaps))
        f, g = link_faces[worst]
        fix = ("flatten with larger gaps or use thinner tiles (process.tile_thickness_mm)" if groups == 1 else
               unjoinable_advice(groups, thickness))
        return (
            f"tiles {f} and {g} overlap by {-gaps[worst]:.2f} mm in the flat plate ({int(bad.sum())} linkages "
            f"overlap, {volume:.1f} mm^3 in all): bevelled {thickness:g} mm tiles need a gap of at least t tan(phi/2) there; {fix}"
        )
    return (
        f"tiles overlap in the flat plate ({volume:.1f} mm^3, none of them across a connector): the "
        f"layout has intersecting tiles; flatten again or check the layout's overlapping_pairs"
    )


def _misfit_message(size: np.ndarray, printer, usable: np.ndarray) -> str:
    from freeshell_fab.plate.split import printers_that_fit

    if printer.bed_shape == "circular":
        over = float(np.linalg.norm(size) - min(usable))
        area = f"a {min(usable):.1f} mm circle"
    else:
        over = float((size - usable).max())
        area = f"{usable[0]:.1f} x {usable[1]:.1f} mm"
    return (
        f"plate is {size[0]:.1f} x {size[1]:.1f} mm, {over:.1f} mm too large for printer '{printer.name}' "
        f"(printable area {area}: bed {printer.bed_x_mm:g} x {printer.bed_y_mm:g} mm less "
        f"{printer.bed_margin_mm:g} mm margins, any rotation); scale the mesh down (--size) or use a bigger printer"
        f"{printers_that_fit(size)}"
    )
