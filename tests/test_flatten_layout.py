"""End-to-end flattening on generated shapes: physical truths of the layout, JSON round trip."""

from __future__ import annotations

import numpy as np
import pytest

from freeshell_fab.flatten import flatten
from freeshell_fab.flatten.metrics import gaps, overlapping_pairs, required_shrink
from freeshell_fab.flatten.rigid import congruence_error
from freeshell_fab.flatten.targets import linkage_gaps_mm
from freeshell_fab.flatten.tiles import build_tile_graph
from freeshell_fab.layout import load_layout, save_layout
from test_flatten import cylinder_strip, saddle, sphere_cap

RATE = 0.14


def _check_acceptance(layout, rate=RATE):
    """The issue's acceptance list, measured afresh from the layout (not trusting its metrics)."""
    V, F, X = layout.vertex_array(), layout.face_array(), layout.tile_array()
    graph = build_tile_graph(V, F)
    _, _, retained = layout.linkage_arrays()
    shrink = required_shrink(X, graph)[retained]
    assert shrink.min() >= 0.0 and shrink.max() <= rate + 1e-12
    assert len(overlapping_pairs(X)) == 0
    from freeshell_fab.tilegraph import is_connected

    assert is_connected(len(F), graph.link_faces[retained])
    assert congruence_error(X, graph.canonical).max() <= 1e-6
    assert layout.metrics["cut"] == int((~retained).sum())
    return graph, retained


@pytest.fixture(scope="module")
def strip_layout():
    V, F = cylinder_strip()
    return flatten(V, F, shrink_rate=RATE)


def test_developable_strip_needs_no_cut_and_meets_the_gap_targets(strip_layout):
    graph, retained = _check_acceptance(strip_layout)
    assert retained.all()
    X = strip_layout.tile_array()
    target = linkage_gaps_mm(graph, strip_layout.params["design_rate"], strip_layout.params["tile_thickness_mm"])
    assert np.allclose(gaps(X, graph), target, rtol=0.02)
    # and every connector needs the design rate: 0.8 x 0.14
    assert np.allclose(required_shrink(X, graph), 0.8 * RATE, atol=0.002)


def test_layout_reports_its_parameters_and_metrics(strip_layout):
    params, metrics = strip_layout.params, strip_layout.metrics
    assert params["shrink_rate"] == RATE and params["cutting_rate"] == 0.1
    for key in ("faces", "linkages", "retained", "cut", "mean_gap_mm", "max_gap_mm", "required_shrink_min",
                "required_shrink_mean", "required_shrink_max", "max_congruence_error_mm", "overlapping_pairs",
                "connected", "bevel_violations", "seconds"):
        assert key in metrics
    assert metrics["faces"] == len(strip_layout.tiles)
    assert metrics["linkages"] == metrics["retained"] + metrics["cut"]
    assert 0 < metrics["seconds"] < 60


def test_layout_round_trips_through_json(strip_layout, tmp_path):
    path = tmp_path / "layout.json"
    save_layout(strip_layout, path)
    again = load_layout(path)
    assert np.array_equal(again.tile_array(), strip_layout.tile_array())
    assert np.array_equal(again.face_array(), strip_layout.face_array())
    for a, b in zip(again.linkage_arrays(), strip_layout.linkage_arrays()):
        assert np.array_equal(a, b)
    assert again.metrics == strip_layout.metrics and again.params == strip_layout.params


def test_hemisphere_cap_flattens_within_the_rate_with_cuts():
    V, F = sphere_cap(rings=5)
    layout = flatten(V, F, shrink_rate=RATE)
    _check_acceptance(layout)
    assert layout.metrics["cut"] > 0  # a hemisphere is not developable


def test_saddle_negative_curvature_flattens_within_the_rate():
    V, F = saddle()
    _check_acceptance(flatten(V, F, shrink_rate=RATE))


def test_a_larger_rate_needs_fewer_cuts():
    V, F = sphere_cap(rings=5)
    low, high = flatten(V, F, shrink_rate=0.10), flatten(V, F, shrink_rate=0.20)
    _check_acceptance(low, 0.10)
    _check_acceptance(high, 0.20)
    assert high.metrics["cut"] <= low.metrics["cut"]


def test_progress_reports_fractions_in_order():
    V, F = cylinder_strip(n_around=4, n_along=2)
    seen = []
    flatten(V, F, progress=lambda fraction, message: seen.append(fraction))
    assert seen[0] == 0.0 and seen[-1] == 1.0
    assert all(b >= a for a, b in zip(seen, seen[1:]))
