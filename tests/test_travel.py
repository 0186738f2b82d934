"""Travel: the island tour, the combing geometry, collinear merging and what they save on a
generated plate (the example mask, flattened and built as ``freeshell-fab print`` does)."""

from __future__ import annotations

import numpy as np
import pytest

from freeshell_fab.slicer import slice_plate, write_gcode
from freeshell_fab.slicer.paths import MERGE_TOLERANCE_MM, chain_lines_many, merge_collinear
from freeshell_fab.slicer.travel import order_points, segments_clear, segments_inside
from test_slice import make_profile


@pytest.fixture(scope="module")
def mask_jobs():
    """The example mask (241 faces) on the MK4: (profile, toolpaths, program) without the travel
    optimisations and with them (the defaults), from the same plate."""
    from freeshell_fab import examples
    from freeshell_fab.flatten import flatten
    from freeshell_fab.mesh import remesh
    from freeshell_fab.plate import build_plates
    from freeshell_fab.plate.split import fit_layout

    profile = make_profile("mk4-pla")
    V, F = remesh(*examples.make_example("mask"), faces=241)
    layout = flatten(V, F, shrink_rate=profile.shrink_rate(), cutting_rate=profile.process.cutting_rate)
    plate = build_plates(fit_layout(layout, profile), profile, strict=False)[0]
    jobs = {}
    for optimise in (False, True):
        toolpaths = slice_plate(plate, profile, optimise=optimise)
        jobs[optimise] = (toolpaths, write_gcode(toolpaths, profile, optimise=optimise))
    return profile, jobs


def nearest_first(points: np.ndarray, start: np.ndarray) -> np.ndarray:
    """The nearest-neighbour tour over ``points`` from ``start`` (indices)."""
    left, at, order = np.ones(len(points), dtype=bool), start, []
    for _ in range(len(points)):
        pick = int(np.argmin(np.where(left, np.hypot(*(points - at).T), np.inf)))
        left[pick], at = False, points[pick]
        order.append(pick)
    return np.array(order)


def tour_length(points: np.ndarray, order: np.ndarray, start: np.ndarray) -> float:
    return float(np.hypot(*np.diff(np.concatenate([start[None], points[order]]), axis=0).T).sum())


@pytest.mark.parametrize("seed", range(5))
def test_tour_visits_every_point_once_and_is_no_longer_than_nearest_first(seed):
    rng = np.random.default_rng(seed)
    points = rng.random((300, 2)) * 200.0
    start = np.zeros(2)
    order = order_points(points, start)
    assert sorted(order.tolist()) == list(range(len(points)))
    assert tour_length(points, order, start) <= tour_length(points, nearest_first(points, start), start) + 1e-9


def test_tour_on_the_plate_islands_is_shorter_than_nearest_first(mask_jobs):
    _, jobs = mask_jobs
    start, ours, naive = np.zeros(2), 0.0, 0.0
    for layer in jobs[True][0].layers:
        centres = np.array([island.centre for island in layer.islands])
        ours += tour_length(centres, np.arange(len(centres)), start)
        naive += tour_length(centres, nearest_first(centres, start), start)
        start = centres[-1]
    assert ours < naive


def test_segments_inside_agrees_with_manifold_on_a_notched_region():
    import manifold3d as m3d

    # a 10 x 10 square with a 2 x 6 notch cut in from the top and a 2 x 2 hole
    region = (m3d.CrossSection.square((10.0, 10.0)) - m3d.CrossSection.square((2.0, 6.0)).translate((4.0, 4.0))
              - m3d.CrossSection.square((2.0, 2.0)).translate((7.0, 1.0)))
    outline = [np.asarray(loop, dtype=float) for loop in region.to_polygons()]
    rng = np.random.default_rng(3)
    a, b = rng.random((400, 2)) * 10.0, rng.random((400, 2)) * 10.0
    got = segments_inside(a, b, np.zeros(len(a), dtype=np.int64), [outline])
    starts_in = np.array([(m3d.CrossSection.circle(1e-4).translate(tuple(p)) - region).area() < 1e-12 for p in a])
    clear = segments_clear(a, b, outline)
    truth = []
    for p, q in zip(a, b):
        d = q - p
        n = np.array([-d[1], d[0]]) / max(np.hypot(*d), 1e-12) * 1e-6
        strip = m3d.CrossSection([np.array([p - n, q - n, q + n, p + n])])
        truth.append((strip - region).area() < 1e-12)
    truth = np.array(truth)
    assert got.sum() > 20 and (~got).sum() > 20
    assert (got == truth).all()
    # segments_clear with a known-inside start is the same test
    assert (clear[starts_in] == truth[starts_in]).all()


def _distance_to_polyline(points: np.ndarray, loop: np.ndarray) -> np.ndarray:
    """Distance (mm) of each point (n, 2) to the closed polyline ``loop`` (m, 2)."""
    a, b = loop, np.roll(loop, -1, axis=0)
    ab = b - a
    t = np.clip(((points[:, None] - a[None]) * ab[None]).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-300), 0.0, 1.0)
    return np.hypot(*(a[None] + t[..., None] * ab[None] - points[:, None]).transpose(2, 0, 1)).min(axis=1)


def test_collinear_merging_moves_no_loop_by_more_than_the_tolerance(mask_jobs):
    _, jobs = mask_jobs
    loops = [p.points for layer in jobs[False][0].layers[:6] for p in layer.paths() if p.closed]
    merged = merge_collinear(loops)
    assert sum(len(m) for m in merged) < 0.8 * sum(len(loop) for loop in loops)  # it does merge
    for loop, fewer in zip(loops, merged):
        assert len(fewer) >= 3
        # both ways: every original vertex near the merged loop, every merged vertex an original
        assert _distance_to_polyline(loop, fewer).max() <= MERGE_TOLERANCE_MM + 1e-9
        t = np.linspace(0.0, 1.0, 5)[:, None, None]
        along = (fewer[None] + t * (np.roll(fewer, -1, axis=0)[None] - fewer[None])).reshape(-1, 2)
        assert _distance_to_polyline(along, loop).max() <= MERGE_TOLERANCE_MM + 1e-9


def _ends(lines):
    """The lines as unordered pairs of end points: the same lines whichever way each is drawn."""
    return sorted(tuple(sorted(map(tuple, line.round(9)))) for line in lines)


def test_chained_lines_are_the_same_lines():
    rng = np.random.default_rng(1)
    lines = [rng.random((n, 2, 2)) * 10.0 for n in (0, 1, 7, 30)]
    for before, after in zip(lines, chain_lines_many(lines)):
        assert _ends(before) == _ends(after)
        # each line after the first starts at the end nearest where the one before stopped
        for k in range(1, len(after)):
            gaps = [np.hypot(*(after[k][0] - after[k - 1][1])), np.hypot(*(after[k][1] - after[k - 1][1]))]
            assert gaps[0] <= gaps[1] + 1e-12


def test_a_third_of_the_retractions_the_same_volume_and_less_travel(mask_jobs):
    profile, jobs = mask_jobs
    (_, before), (after_paths, after) = jobs[False], jobs[True]
    assert after.stats.retracts <= before.stats.retracts / 3
    # the same beads: volume and bed unchanged (merging only drops collinear vertices)
    assert after.stats.extruded_mm3 == pytest.approx(before.stats.extruded_mm3, rel=1e-3)
    assert after.stats.extruded_mm3 == pytest.approx(after_paths.solid_volume_mm3, rel=0.05)
    assert np.allclose(after.stats.bbox_mm, before.stats.bbox_mm, atol=MERGE_TOLERANCE_MM)
    assert after.stats.lines < before.stats.lines
