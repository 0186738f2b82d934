"""Slicing real plates of the paper's four models (remesh -> flatten -> build_plate -> slice ->
G-code) through the real stages."""

from __future__ import annotations

import math

import numpy as np
import pytest

from freeshell_fab import examples
from freeshell_fab.slicer import parse_gcode, slice_plate, write_gcode
from freeshell_fab.slicer.flow import filament_area_mm2
from freeshell_fab.slicer.paths import to_loops
from test_slice import inside_raster, make_profile

PAPER_MODELS = ["hemisphere", "hyperboloid", "car", "mask"]


def hemisphere_mesh(radius_mm: float = 40.0):
    """The upper half of a subdivided icosahedron (152 faces, edges about 12 mm), mm."""
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=2, radius=radius_mm)
    keep = sphere.vertices[sphere.faces][:, :, 2].min(axis=1) > -1e-6
    half = trimesh.Trimesh(sphere.vertices, sphere.faces[keep])
    half.remove_unreferenced_vertices()
    return np.asarray(half.vertices, dtype=float), np.asarray(half.faces, dtype=np.int64)


def sliced(V, F, profile):
    from freeshell_fab.flatten import flatten
    from freeshell_fab.plate import build_plate

    layout = flatten(V, F, shrink_rate=profile.shrink_rate(), cutting_rate=profile.process.cutting_rate)
    # strict=False: a few flat tiles of the curved models overlap by < 0.1 mm (the flattening's),
    # which the slicer prints as one region; the checks here are about the slicer
    plate = build_plate(layout, profile, strict=False)
    toolpaths = slice_plate(plate, profile)
    program = write_gcode(toolpaths, profile)
    return plate, toolpaths, program, parse_gcode(program.text)


def check_plate(profile, plate, toolpaths, program, moves):
    """Every physical check of the issue on one sliced real plate."""
    import manifold3d as m3d

    width = toolpaths.line_width_mm
    # 1. every extrusion inside its sliced region, within half a line width
    for layer in toolpaths.layers:
        grown = to_loops(layer.region.offset(width / 2, m3d.JoinType.Round))
        paths = layer.paths()
        starts = np.concatenate([p.points for p in paths])
        ends = np.concatenate([np.roll(p.points, -1, axis=0) if p.closed else p.points[::-1] for p in paths])
        samples = np.concatenate([starts + (ends - starts) * t for t in (0.0, 0.25, 0.5, 0.75)])
        outside = ~inside_raster(samples, grown)
        assert not outside.any(), f"layer {layer.index}: {outside.sum()} samples outside, first {samples[outside][0]}"
    # 2. layer heights: fine in connector layers, coarse in tile layers
    for layer in toolpaths.layers:
        expected = profile.process.connector_layer_height_mm if layer.kind == "connector" else profile.process.tile_layer_height_mm
        assert layer.height_mm == pytest.approx(expected)
    assert sum(layer.kind == "connector" for layer in toolpaths.layers) == round(
        (plate.connector_band_mm[1] - plate.connector_band_mm[0]) / profile.process.connector_layer_height_mm)
    # 3. connector moves at F6000, parallel to their connector within 3 degrees (loop ends aside)
    names = np.array(moves.type_names())
    extrude = moves.extrusions() & (moves.layer >= 0)
    connector = extrude & (names == "Connector")
    assert set(moves.f[connector]) == {6000.0}
    axes = plate.connector_axes
    unit = (axes[:, 1] - axes[:, 0]) / np.linalg.norm(axes[:, 1] - axes[:, 0], axis=1)[:, None]
    d = moves.end[connector, :2] - moves.start[connector, :2]
    length = np.hypot(d[:, 0], d[:, 1])
    long = length > 1.5 * profile.process.connector_width_mm
    mid = (moves.end[connector, :2] + moves.start[connector, :2])[long] / 2
    # nearest connector axis of each long pass
    rel = mid[:, None, :] - axes[None, :, 0]
    t = np.clip(np.einsum("nkj,kj->nk", rel, unit), 0, np.linalg.norm(axes[:, 1] - axes[:, 0], axis=1))
    nearest = np.argmin(np.linalg.norm(rel - unit[None] * t[..., None], axis=2), axis=1)
    cos = np.abs(np.einsum("nj,nj->n", d[long] / length[long, None], unit[nearest]))
    angles = np.degrees(np.arccos(np.clip(cos, 0, 1)))
    assert long.sum() > len(axes) and np.all(angles < 3.0), f"worst {angles.max():.1f} deg"
    # 4. extruded volume within 5 % of the plate's solid volume
    volume = moves.e[extrude].sum() * filament_area_mm2(profile.printer.filament_diameter_mm)
    assert volume == pytest.approx(toolpaths.solid_volume_mm3, rel=0.05)
    # 5. no move leaves the bed
    p = profile.printer
    xy = moves.end[moves.layer >= 0, :2]
    assert xy.min() >= p.bed_margin_mm and xy[:, 0].max() <= p.bed_x_mm - p.bed_margin_mm
    assert xy[:, 1].max() <= p.bed_y_mm - p.bed_margin_mm
    # 6. the band repeats: every connector layer the same region, every strip in it
    connectors = [layer for layer in toolpaths.layers if layer.kind == "connector"]
    assert all(math.isclose(layer.region.area(), connectors[0].region.area(), rel_tol=1e-6) for layer in connectors)
    assert len(connectors[0].islands) >= len(plate.connector_axes)
    # 7. absolute E never decreases except on retracts (E-only moves of the retract length)
    if not p.relative_e:
        mask = (moves.layer >= 0) & ~np.isnan(moves.e_abs)
        drops = np.flatnonzero(np.diff(moves.e_abs[mask]) < -1e-9) + 1
        moved = np.hypot(*(moves.end[mask, :2] - moves.start[mask, :2]).T)
        assert len(drops) and (moved[drops] == 0).all()
        assert np.allclose(-np.diff(moves.e_abs[mask])[drops - 1], p.retract_length_mm, atol=2e-5)


@pytest.mark.parametrize("name", PAPER_MODELS)
def test_paper_model_plates_meet_every_check(name):
    # the hemisphere on a Marlin printer in absolute E, the others on the Bambu X1 in relative E
    profile = make_profile("mk4-pla", relative_e=False) if name == "hemisphere" else make_profile("x1-pla")
    V, F = examples.make_example(name)
    if len(F) != examples.PAPER_FACES[name]:
        from freeshell_fab.mesh import remesh

        V, F = remesh(V, F, faces=examples.PAPER_FACES[name])
    check_plate(profile, *sliced(V, F, profile))
