"""Slicing: layer plan, region-exact toolpaths, connector loops along their pull axis, volume.

The synthetic plate here (a strip of bevelled triangular tiles with connector slots, strips in the
band and their axes, centred on the bed) is also used by tests/test_gcode.py.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from freeshell_fab.errors import SliceError
from freeshell_fab.slicer.flow import bead_area_mm2, e_per_mm, line_spacing_mm, width_filling_strip
from freeshell_fab.slicer.layers import plan_layers

EDGE_MM = 12.0
GAP_MM = 1.2


def make_profile(preset: str = "x1-pla", **printer_changes):
    """The shipped preset, with ``printer_changes`` applied to its printer."""
    from freeshell_fab.profiles import resolve_profile

    profile = resolve_profile(preset)
    if printer_changes:
        printer = profile.printer.model_copy(update=printer_changes)
        profile = profile.model_copy(update={"printer": printer})
    return profile


def synthetic_plate(profile, tiles: int = 6):
    """A strip of ``tiles`` bevelled triangular tiles (edge 12 mm, gap 1.2 mm, z 0..thickness),
    joined by connector strips in the band, with slots around the connectors except near the
    centroids (the anchors), centred on the bed. Returns a Plate-like namespace."""
    import manifold3d as m3d

    process = profile.process
    t = process.tile_thickness_mm
    band = ((t - process.connector_thickness_mm) / 2, (t + process.connector_thickness_mm) / 2)
    h = EDGE_MM * math.sqrt(3) / 2
    solids, centroids = [], []
    for k in range(tiles):
        x = k * EDGE_MM / 2
        tri = np.array([[x, 0], [x + EDGE_MM, 0], [x + EDGE_MM / 2, h]]) if k % 2 == 0 else \
            np.array([[x, h], [x + EDGE_MM / 2, 0], [x + EDGE_MM, h]])
        tri = tri[::-1] if k % 2 else tri
        c = tri.mean(axis=0)
        # inset by half the gap at the bottom, a little more at the top: bevelled side faces
        bottom = c + (tri - c) * (1 - GAP_MM / 2 / (EDGE_MM / (2 * math.sqrt(3))))
        top = c + (tri - c) * (1 - (GAP_MM / 2 + 0.4) / (EDGE_MM / (2 * math.sqrt(3))))
        points = np.vstack([np.c_[bottom, np.zeros(3)], np.c_[top, np.full(3, t)]])
        solids.append(m3d.Manifold.hull_points(points))
        centroids.append(c)
    axes = np.array([[centroids[k], centroids[k + 1]] for k in range(tiles - 1)])
    width, clearance = process.connector_width_mm, process.slot_clearance_mm

    def strip(a, b, half_width, z0, z1, trim=0.0):
        d = (b - a) / np.linalg.norm(b - a)
        n = np.array([-d[1], d[0]]) * half_width
        a, b = a + d * trim, b - d * trim
        section = m3d.CrossSection([np.array([a - n, b - n, b + n, a + n])])
        return section.extrude(z1 - z0).translate((0, 0, z0))

    tiles_solid = m3d.Manifold.batch_boolean(solids, m3d.OpType.Add)
    slots = [strip(a, b, width / 2 + clearance, band[0], band[1], process.anchor_length_mm) for a, b in axes]
    tiles_solid = tiles_solid - m3d.Manifold.batch_boolean(slots, m3d.OpType.Add)
    connectors = m3d.Manifold.batch_boolean([strip(a, b, width / 2, band[0], band[1]) for a, b in axes], m3d.OpType.Add)
    lo, hi = np.array(tiles_solid.bounding_box()[:2]), np.array(tiles_solid.bounding_box()[3:5])
    shift = np.array([profile.printer.bed_x_mm, profile.printer.bed_y_mm]) / 2 - (lo + hi) / 2
    return SimpleNamespace(
        tiles=tiles_solid.translate((*shift, 0)),
        connectors=connectors.translate((*shift, 0)),
        connector_axes=axes + shift,
        connector_band_mm=band,
        thickness_mm=t,
    )


def inside(points: np.ndarray, loops: list[np.ndarray]) -> np.ndarray:
    """Even-odd point-in-polygon of ``points`` (n, 2) against closed ``loops``, vectorised."""
    result = np.zeros(len(points), dtype=bool)
    x, y = points[:, 0:1], points[:, 1:2]
    for loop in loops:
        a, b = loop, np.roll(loop, -1, axis=0)
        crosses = (a[:, 1] > y) != (b[:, 1] > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_at = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
        result ^= (np.count_nonzero(crosses & (x < x_at), axis=1) % 2).astype(bool)
    return result


def inside_raster(points: np.ndarray, loops: list[np.ndarray], step: float = 0.01) -> np.ndarray:
    """Even-odd point-in-region for many points: the region's spans on rows ``step`` mm apart
    (crossings of each row with the contour edges), each point tested against its nearest row."""
    a = np.concatenate(loops)
    b = np.concatenate([np.roll(loop, -1, axis=0) for loop in loops])
    y0 = min(a[:, 1].min(), points[:, 1].min()) - step
    k_lo = np.ceil((np.minimum(a[:, 1], b[:, 1]) - y0) / step).astype(int)
    k_hi = np.ceil((np.maximum(a[:, 1], b[:, 1]) - y0) / step).astype(int)
    n = np.maximum(k_hi - k_lo, 0)
    edge = np.repeat(np.arange(len(a)), n)
    row = k_lo[edge] + np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
    y = y0 + row * step
    x = a[edge, 0] + (y - a[edge, 1]) * (b[edge, 0] - a[edge, 0]) / (b[edge, 1] - a[edge, 1])
    order = np.lexsort((x, row))
    row, x = row[order], x[order]
    key = row * 1e4 + x  # bed coordinates are below 1e4 mm
    k = np.round((points[:, 1] - y0) / step).astype(int)
    # a point is inside when an odd number of crossings of its row lie left of it
    left = np.searchsorted(key, k * 1e4 + points[:, 0]) - np.searchsorted(key, k * 1e4 - 1e3)
    return left % 2 == 1


def path_samples(points: np.ndarray, closed: bool, step: float = 0.1) -> np.ndarray:
    """Points every ``step`` mm along a path (vertices included)."""
    pts = np.vstack([points, points[:1]]) if closed else points
    out = [pts]
    for a, b in zip(pts[:-1], pts[1:]):
        n = int(np.hypot(*(b - a)) / step)
        if n > 1:
            out.append(a + (b - a) * np.linspace(0, 1, n)[:, None])
    return np.vstack(out)


@pytest.fixture(scope="module")
def profile():
    return make_profile("x1-pla")


@pytest.fixture(scope="module")
def plate(profile):
    return synthetic_plate(profile)


@pytest.fixture(scope="module")
def toolpaths(plate, profile):
    from freeshell_fab.slicer import slice_plate

    return slice_plate(plate, profile)


# ---------------------------------------------------------------------------- flow and layer plan


def test_flow_model_matches_the_rounded_rectangle_figures():
    assert bead_area_mm2(0.45, 0.06) == pytest.approx(0.0262, abs=5e-5)
    assert bead_area_mm2(0.45, 0.30) == pytest.approx(0.1157, abs=5e-5)
    assert e_per_mm(0.45, 0.06, 1.75) == pytest.approx(0.0109, abs=5e-5)
    assert e_per_mm(0.45, 0.30, 1.75) == pytest.approx(0.0481, abs=5e-5)
    # area = spacing x height: beads spaced s fill a region's volume exactly
    assert bead_area_mm2(0.45, 0.24) == pytest.approx(line_spacing_mm(0.45, 0.24) * 0.24)


@pytest.mark.parametrize("strip", [1.6, 2.2, 3.0])
def test_adapted_width_fills_the_strip_exactly(strip):
    w, k = width_filling_strip(strip, 0.45, 0.06, 0.3)
    s = line_spacing_mm(w, 0.06)
    assert (w - s) + 2 * k * s == pytest.approx(strip)
    assert abs(w - 0.45) <= 0.45 * 0.25


def test_layer_plan_merges_fine_and_coarse_layers():
    plan = plan_layers(2.4, (0.96, 1.44), tile_mm=0.24, fine_mm=0.06, first_mm=0.24)
    tiles = [layer for layer in plan if layer.kind == "tile"]
    fine = [layer for layer in plan if layer.kind == "connector"]
    assert [round(layer.height_mm, 6) for layer in tiles] == [0.24] * 10
    assert [round(layer.height_mm, 6) for layer in fine] == [0.06] * 8
    assert all(0.96 < layer.mid_mm < 1.44 for layer in fine)
    kinds = [layer.kind for layer in plan[3:14]]
    assert kinds == ["tile"] + ["connector"] * 4 + ["tile"] + ["connector"] * 4 + ["tile"]
    tops = [layer.z_mm for layer in plan]
    assert tops == sorted(tops)
    # both stacks end on the band's boundaries
    assert fine[-1].z_mm == pytest.approx(1.44) and any(abs(layer.z_mm - 1.44) < 1e-9 for layer in tiles)


def test_layer_plan_with_coarse_030_and_thicker_first_layer():
    plan = plan_layers(2.4, (0.9, 1.5), tile_mm=0.3, fine_mm=0.06, first_mm=0.3)
    assert [round(layer.height_mm, 6) for layer in plan if layer.kind == "tile"] == [0.3] * 8
    assert sum(layer.kind == "connector" for layer in plan) == 10


def test_layer_plan_rejects_a_band_outside_the_plate():
    with pytest.raises(SliceError, match="connector band"):
        plan_layers(2.4, (2.0, 2.6), 0.24, 0.06, 0.24)
    with pytest.raises(SliceError, match="first_layer_height_mm"):
        plan_layers(2.4, (0.2, 0.68), 0.24, 0.06, 0.3)


# ---------------------------------------------------------------------------- toolpaths


def test_every_extrusion_lies_in_its_sliced_region(toolpaths):
    from freeshell_fab.slicer.paths import to_loops

    half = toolpaths.line_width_mm / 2
    for layer in toolpaths.layers:
        # centre lines may reach the region's boundary; nothing beyond half a bead
        grown = to_loops(layer.region.offset(half * 0.999, __import__("manifold3d").JoinType.Round))
        tight = to_loops(layer.region.offset(1e-3, __import__("manifold3d").JoinType.Round))
        for path in layer.paths():
            samples = path_samples(path.points, path.closed)
            assert inside(samples, grown).all(), f"layer {layer.index} {path.kind} leaves its region"
            assert inside(samples, tight).all(), f"layer {layer.index} {path.kind} centre line outside"


def test_tiles_and_connectors_print_in_their_own_layers(toolpaths, profile):
    band = toolpaths.connector_band_mm
    for layer in toolpaths.layers:
        kinds = {p.kind for p in layer.paths()}
        if layer.kind == "connector":
            assert kinds == {"connector"}
            assert layer.height_mm == pytest.approx(profile.process.connector_layer_height_mm)
            assert band[0] < layer.z_mm <= band[1] + 1e-9
        else:
            assert kinds <= {"perimeter", "infill"} and "perimeter" in kinds
            assert layer.height_mm == pytest.approx(profile.process.tile_layer_height_mm)
    speeds = {p.speed_mm_s for layer in toolpaths.layers if layer.kind == "connector" for p in layer.paths()}
    assert speeds == {profile.process.connector_speed_mm_s}
    first = {p.speed_mm_s for p in toolpaths.layers[0].paths()}
    assert first == {profile.process.first_layer_speed_mm_s}


def test_connector_passes_run_along_their_connector_axis(toolpaths, profile):
    axes = toolpaths.connector_axes
    directions = (axes[:, 1] - axes[:, 0]) / np.linalg.norm(axes[:, 1] - axes[:, 0], axis=1)[:, None]
    long_passes = 0
    for layer in toolpaths.layers:
        for path in layer.paths():
            if path.kind != "connector":
                continue
            pts = np.vstack([path.points, path.points[:1]])
            for a, b in zip(pts[:-1], pts[1:]):
                length = np.hypot(*(b - a))
                if length <= profile.process.connector_width_mm * 1.5:
                    continue  # loop ends across the strip
                mid = (a + b) / 2
                # the axis this pass belongs to: nearest axis segment
                t = np.clip(np.einsum("kj,kj->k", mid - axes[:, 0], directions), 0,
                            np.linalg.norm(axes[:, 1] - axes[:, 0], axis=1))
                nearest = np.argmin(np.linalg.norm(axes[:, 0] + directions * t[:, None] - mid, axis=1))
                cos = abs(np.dot((b - a) / length, directions[nearest]))
                assert math.degrees(math.acos(min(cos, 1.0))) < 3.0
                long_passes += 1
    assert long_passes >= 2 * len(axes) * 8  # every strip, every fine layer, two sides of a loop


def test_extruded_volume_matches_the_plate_solid(toolpaths):
    from freeshell_fab.slicer.flow import bead_area_mm2

    volume = 0.0
    for layer in toolpaths.layers:
        for path in layer.paths():
            pts = np.vstack([path.points, path.points[:1]]) if path.closed else path.points
            volume += np.hypot(*np.diff(pts, axis=0).T).sum() * bead_area_mm2(path.width_mm, layer.height_mm)
    assert volume == pytest.approx(toolpaths.solid_volume_mm3, rel=0.05)


def test_connector_volume_matches_the_connector_solid(plate, toolpaths):
    from freeshell_fab.slicer.flow import bead_area_mm2

    volume = sum(
        np.hypot(*np.diff(np.vstack([p.points, p.points[:1]]), axis=0).T).sum()
        * bead_area_mm2(p.width_mm, layer.height_mm)
        for layer in toolpaths.layers if layer.kind == "connector" for p in layer.paths()
    )
    assert volume == pytest.approx(plate.connectors.volume(), rel=0.05)


def test_island_tour_no_longer_than_nearest_first_and_loops_start_near_the_previous_end(toolpaths):
    position = np.zeros(2)
    for layer in toolpaths.layers:
        centres = np.array([island.centre for island in layer.islands])
        # the tour over the island centres against the nearest-first tour from the same start
        nearest, left, at = [], np.ones(len(centres), dtype=bool), position
        for _ in range(len(centres)):
            pick = int(np.argmin(np.where(left, np.hypot(*(centres - at).T), np.inf)))
            left[pick], at = False, centres[pick]
            nearest.append(centres[pick])
        def tour(pts, start=position):
            return np.hypot(*np.diff(np.concatenate([start[None], pts]), axis=0).T).sum()

        assert tour(centres) <= tour(np.array(nearest)) + 1e-9
        for island in layer.islands:
            for path in island.paths:
                if path.closed:
                    distances = np.hypot(*(path.points - position).T)
                    assert distances[0] == pytest.approx(distances.min())
                position = path.points[0] if path.closed else path.points[-1]


def test_infill_alternates_plus_minus_45_degrees(toolpaths):
    angles = []
    for layer in toolpaths.layers:
        if layer.kind != "tile":
            continue
        lines = [p.points for p in layer.paths() if p.kind == "infill"]
        d = np.array([line[1] - line[0] for line in lines])
        a = np.degrees(np.arctan2(d[:, 1], d[:, 0])) % 180
        assert np.ptp(a) < 1e-6
        angles.append(round(float(a[0])))
    assert angles == [45 if i % 2 == 0 else 135 for i in range(len(angles))]


def test_an_empty_plate_is_refused(profile):
    import manifold3d as m3d

    from freeshell_fab.slicer import slice_plate

    empty = SimpleNamespace(tiles=m3d.Manifold(), connectors=m3d.Manifold(), connector_axes=np.zeros((0, 2, 2)),
                            connector_band_mm=(0.96, 1.44), thickness_mm=2.4)
    with pytest.raises(SliceError, match="no tiles"):
        slice_plate(empty, profile)


def test_raster_containment_agrees_with_the_exact_test():
    import manifold3d as m3d

    from freeshell_fab.slicer.paths import to_loops

    region = m3d.CrossSection.square((10.0, 6.0)) - m3d.CrossSection.square((2.0, 2.0)).translate((4.0, 2.0))
    loops = to_loops(region.translate((100.0, 100.0)))
    points = np.random.default_rng(1).uniform([98, 98], [112, 108], size=(4000, 2))
    # away from the boundary by more than the row step, both tests agree
    exact = inside(points, loops)
    near = np.zeros(len(points), dtype=bool)
    for loop in loops:
        for a, b in zip(loop, np.roll(loop, -1, axis=0)):
            t = np.clip(((points - a) @ (b - a)) / ((b - a) @ (b - a)), 0, 1)
            near |= np.hypot(*(points - (a + t[:, None] * (b - a))).T) < 0.02
    assert (inside_raster(points, loops)[~near] == exact[~near]).all()
    assert exact.sum() > 1000 and (~exact).sum() > 1000
