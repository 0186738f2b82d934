"""The fused energy (its compiled loops and its numpy form) against the reference terms, the time
budget, the overlap index and the disc cut of a tube: the pieces of the fast flattening (issue 19)."""

from __future__ import annotations

import math
import shutil
import sysconfig

import numpy as np
import pytest

from freeshell_fab.flatten import flatten
from freeshell_fab.flatten import fused as fused_module
from freeshell_fab.flatten.core import contraction_terms
from freeshell_fab.flatten.energies import CentroidDistance, EdgeClearance, Energy, PairTerms
from freeshell_fab.flatten.fused import FusedEnergy
from freeshell_fab.flatten.metrics import OverlapIndex, overlapping_pairs
from freeshell_fab.flatten.rigid import RigidPoses, congruence_error
from freeshell_fab.flatten.seams import SeamLevels, iter_trial_order, seam_levels, trial_order
from freeshell_fab.flatten.targets import linkage_gaps_mm
from freeshell_fab.flatten.tiles import build_tile_graph
from test_flatten import _perturbed_tiles, sphere_cap


@pytest.fixture(scope="module")
def cap():
    V, F = sphere_cap(rings=4)
    return V, F, build_tile_graph(V, F)


def _every_term(graph):
    """One of each kind of term, with one-sided, window, centroid and edge entries."""
    L = graph.n_links
    gap = linkage_gaps_mm(graph, 0.112, 2.4)
    half = np.flatnonzero(np.arange(L) % 2 == 0)
    pairs = (PairTerms.rigid(graph, 1.1, 100.0) + PairTerms.gap(graph, gap, half, weight=10.0) + PairTerms.fair(graph, gap, half)
             + PairTerms.cross(graph, gap, half) + PairTerms.cross(graph, gap, np.arange(1, L, 2), one_sided=True)
             + PairTerms.separation(graph, gap, np.arange(1, L, 2)) + PairTerms.fan(graph, 3.0))
    # min_flat_mm puts some windows' lower end above their upper one, as a bridge's bevels can
    centroids = (CentroidDistance.window(graph, np.arange(L), 0.2, 0.3, 50.0, min_flat_mm=np.linspace(5.0, 30.0, L))
                 + CentroidDistance.between(graph, np.array([[0, 5], [1, 7], [2, 9]]), 40.0))
    edges = (EdgeClearance.of(graph, np.arange(L), np.full(L, 1.0), 30.0)
             + EdgeClearance.apart(graph, np.array([[0, 1, 2], [9, 10, 11]]), np.array([[15, 16, 17], [21, 22, 23]]), 40.0))
    return Energy((pairs, centroids, edges))


def _relative(a, b) -> float:
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / max(np.max(np.abs(b)), 1e-300))


# without a C compiler at install the compiled loops are not built: their cases skip (and
# test_the_compiled_loops_are_built says whether they should have been)
NOT_BUILT = "the compiled loops were not built (freeshell_fab/flatten/_fused.c)"
FORMS = [pytest.param(True, id="compiled", marks=pytest.mark.skipif(not fused_module.COMPILED, reason=NOT_BUILT)),
         pytest.param(False, id="numpy")]


def test_the_compiled_loops_are_built():
    # the install builds them wherever a C compiler is (setup.py); without one flattening runs
    # the numpy form, which passes every other test here at a quarter of the speed
    compiler = (sysconfig.get_config_var("CC") or "cc").split()[0]
    if not fused_module.COMPILED and shutil.which(compiler) is None:
        pytest.skip(f"no C compiler ({compiler}): flattening runs the numpy form of the energy")
    assert fused_module.COMPILED, "freeshell_fab/flatten/_fused.c was not built: pip install -e . (a C compiler is here)"
    assert FusedEnergy(2, [0], [1], [1.0], [1.0], [1.0], np.zeros((0, 3)), [], [], []).compiled


@pytest.mark.parametrize("compiled", FORMS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fused_energy_equals_the_reference_to_1e_10(cap, seed, compiled):
    V, F, graph = cap
    reference = _every_term(graph)
    fused = FusedEnergy.of(reference, graph.n_tiles, compiled=compiled)
    assert fused.compiled == compiled
    x = _perturbed_tiles(V, F, graph, scale=1.5, seed=seed)
    (e_ref, g_ref), (e_fast, g_fast) = reference(x), fused(x)
    assert e_ref > 0 and np.count_nonzero(g_ref) > 0.5 * g_ref.size
    window = reference.terms[1]
    assert np.any(window.lower > window.upper)
    assert e_fast == pytest.approx(e_ref, rel=1e-10)
    assert _relative(g_fast, g_ref) < 1e-10
    # a second call reuses the buffers: the same numbers
    assert fused(x)[0] == e_fast and np.array_equal(fused(x)[1], g_fast)


@pytest.mark.parametrize("compiled", FORMS)
def test_fused_energy_equals_the_reference_on_a_paper_model_contraction(compiled):
    from freeshell_fab.examples import PAPER_FACES, make_example
    from freeshell_fab.flatten.initial import initial_map
    from freeshell_fab.flatten.tiles import split_tiles
    from freeshell_fab.mesh import remesh

    V, F = remesh(*make_example("hyperboloid"), faces=PAPER_FACES["hyperboloid"])
    graph = build_tile_graph(V, F)
    retained = np.arange(graph.n_links) % 7 != 0
    reference = contraction_terms(graph, linkage_gaps_mm(graph, 0.112, 2.4), retained, 2, rigid=False)
    x = split_tiles(initial_map(V, F), F).ravel()
    (e_ref, g_ref), (e_fast, g_fast) = reference(x), FusedEnergy.of(reference, graph.n_tiles, compiled=compiled)(x)
    assert e_fast == pytest.approx(e_ref, rel=1e-10) and _relative(g_fast, g_ref) < 1e-10


@pytest.mark.parametrize("compiled", FORMS)
def test_fused_terms_on_the_moving_tiles_keep_their_gradient_and_energy_changes(cap, compiled):
    V, F, graph = cap
    reference = _every_term(graph)
    x = _perturbed_tiles(V, F, graph, scale=1.5)
    moving = np.zeros(graph.n_tiles, dtype=bool)
    moving[[0, 3, 5, 8, 20]] = True
    local, tiles = FusedEnergy.of(reference, graph.n_tiles, compiled=compiled).for_tiles(moving)
    assert local.compiled == compiled
    k = int(moving.sum())
    assert np.array_equal(tiles[:k], np.flatnonzero(moving)) and not moving[tiles[k:]].any()
    X = x.reshape(-1, 3, 2)
    _, g_ref = reference(x)
    e_local, g_local = local(X[tiles].ravel())
    assert _relative(g_local.reshape(-1, 6)[:k], g_ref.reshape(-1, 6)[moving]) < 1e-10
    # moving those tiles changes the local energy exactly as much as the whole one
    step = np.zeros_like(X)
    step[moving] = 0.3
    moved = X + step
    whole = reference(moved.ravel())[0] - reference(x)[0]
    assert local(moved[tiles].ravel())[0] - e_local == pytest.approx(whole, rel=1e-9)


@pytest.mark.parametrize("compiled", FORMS)
def test_the_energy_of_tile_poses_is_the_corner_energy_and_its_chain_rule(cap, compiled):
    V, F, graph = cap
    reference = _every_term(graph)
    X = _perturbed_tiles(V, F, graph, scale=1.5).reshape(-1, 3, 2)
    moving = np.zeros(graph.n_tiles, dtype=bool)
    moving[[1, 4, 6, 9, 17, 30]] = True
    local, tiles = FusedEnergy.of(reference, graph.n_tiles, compiled=compiled).for_tiles(moving)
    k = int(moving.sum())
    poses = RigidPoses(graph.canonical[tiles[:k]])
    fun = local.on_poses(poses, X[tiles])
    p = poses.fit(X[tiles[:k]]) + np.random.default_rng(3).normal(scale=[0.05, 0.4, 0.4], size=(k, 3))
    value, grad = fun(p.ravel())
    posed = X.copy()
    posed[tiles[:k]] = poses.corners(p)
    # the same energy as the whole reference at those corners, up to the terms no move reaches
    e_whole = reference(posed.ravel())[0]
    e_other = reference(X.ravel())[0] - local(X[tiles].ravel())[0]
    assert value == pytest.approx(e_whole - e_other, rel=1e-10)
    # the pose gradient against central differences of the reference
    h = 1e-6
    numeric = np.empty(3 * k)
    for i in range(3 * k):
        step = np.zeros(3 * k)
        step[i] = h
        up, down = X.copy(), X.copy()
        up[tiles[:k]] = poses.corners((p.ravel() + step).reshape(-1, 3))
        down[tiles[:k]] = poses.corners((p.ravel() - step).reshape(-1, 3))
        numeric[i] = (reference(up.ravel())[0] - reference(down.ravel())[0]) / (2 * h)
    assert np.abs(grad).max() > 1.0 and _relative(grad, numeric) < 1e-6
    # only the fixed tiles' corners are read from the corners given: the moving ones come from p
    given = X[tiles].copy()
    given[:k] = 1e6
    assert local.on_poses(poses, given)(p.ravel())[0] == pytest.approx(value, rel=1e-12)


@pytest.mark.skipif(not fused_module.COMPILED, reason=NOT_BUILT)
def test_the_compiled_loops_refuse_arrays_of_the_wrong_size_or_kind():
    Kernel = fused_module._Kernel
    ids, values, none = np.array([0, 1]), np.ones(2), np.zeros(0)
    with pytest.raises(ValueError, match="b: expected 2 contiguous int64"):
        Kernel(1, ids, ids[:1], values, values, values, np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), none, none)
    with pytest.raises(ValueError, match="lower: expected 2 contiguous float64"):
        Kernel(1, ids, ids, ids, values, values, np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), none, none)
    with pytest.raises(ValueError, match="beyond the tiles"):
        Kernel(1, ids, np.array([0, 9]), values, values, values, np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), none, none)
    kernel = Kernel(1, ids, ids[::-1].copy(), values, values, values, np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), none, none)
    with pytest.raises(ValueError, match="x: expected 6 contiguous float64"):
        kernel.corners(np.zeros(5), np.zeros(6))
    with pytest.raises(ValueError, match="x: expected 6 contiguous float64"):
        kernel.corners(np.zeros(6, dtype=np.int64), np.zeros(6))
    with pytest.raises(ValueError, match="fixed: expected 6 contiguous float64"):
        kernel.poses(np.zeros(3), np.zeros(6), np.zeros(5), np.zeros(3))
    with pytest.raises(ValueError, match="p: expected 3 values a pose for at most 1 tiles"):
        kernel.poses(np.zeros(6), np.zeros(12), np.zeros(6), np.zeros(6))
    frozen = np.zeros(6)
    frozen.setflags(write=False)
    with pytest.raises(ValueError, match="read-only"):  # the gradient is written into
        kernel.corners(np.zeros(6), frozen)


def test_overlap_index_counts_what_a_rigid_move_changes():
    rng = np.random.default_rng(5)
    centres = rng.uniform(0, 120, (400, 2))
    X = centres[:, None, :] + rng.normal(scale=3.0, size=(400, 3, 2))
    tiles = rng.choice(400, 40, replace=False)
    inside = np.zeros(400, dtype=bool)
    inside[tiles] = True
    index = OverlapIndex(X)
    for shift in ([0.0, 0.0], [2.5, -1.0], [40.0, 40.0]):
        moved = X.copy()
        moved[tiles] += shift
        across = overlapping_pairs(moved)
        expected = int(np.count_nonzero(inside[across[:, 0]] != inside[across[:, 1]]))
        assert index.between(tiles, moved[tiles]) == expected
    assert index.between(tiles, X[tiles]) > 0  # the test layout does overlap across the boundary


def _tube(n_around: int = 16, n_along: int = 8, radius_mm: float = 40.0, length_mm: float = 120.0):
    """A whole cylinder open at both ends: two boundary loops, no disc map without a cut."""
    t = np.linspace(0.0, 2.0 * np.pi, n_around, endpoint=False)
    z = np.linspace(0.0, length_mm, n_along + 1)
    Z, T = np.meshgrid(z, t, indexing="ij")
    V = np.stack([radius_mm * np.cos(T), radius_mm * np.sin(T), Z], -1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(n_along), np.arange(n_around), indexing="ij")
    a = (i * n_around + j).ravel()
    b = (i * n_around + (j + 1) % n_around).ravel()
    c, d = a + n_around, b + n_around
    return V, np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)]).astype(np.int64)


def test_a_tube_is_cut_open_between_its_loops_and_unrolls_without_overlaps():
    from freeshell_fab.flatten.initial import area_ratios, initial_map

    V, F = _tube(n_along=20, length_mm=300.0)
    # uncut, the tube maps to an annulus: its inner end squeezed to a few % of its area
    assert area_ratios(V, F, initial_map(V, F)[F]).min() < 0.1
    level = seam_levels(V, F)[0]
    assert len(level.seam_edges) == 20 and len(overlapping_pairs(level.corners)) == 0  # one cut along it
    # a cylinder is developable: cut open it keeps every triangle's area
    assert level.min_area_ratio > 0.95


def test_lazy_seam_levels_are_the_listed_ones(cap):
    V, F = sphere_cap(rings=4, cap_deg=130.0)
    listed = seam_levels(V, F, stop_ratio=0.9)
    lazy = SeamLevels(V, F, stop_ratio=0.9)
    assert len(listed) > 1
    for k, level in enumerate(listed):
        assert np.array_equal(lazy[k].corners, level.corners) and np.array_equal(lazy[k].seam_edges, level.seam_edges)
    with pytest.raises(IndexError):
        lazy[len(listed)]
    assert list(iter_trial_order(lazy, 0.7)) == trial_order(listed, 0.7)


def test_a_time_limit_stops_with_a_congruent_layout_and_says_what_it_left():
    V, F = sphere_cap(rings=6)
    limited = flatten(V, F, shrink_rate=0.14, time_limit_s=1e-9)
    m = limited.metrics
    assert m["time_limit_s"] == 1e-9 and m["trials"] == 1
    assert any("contraction after iteration 0 of 8" in item for item in m["unfinished"])
    assert congruence_error(limited.tile_array(), build_tile_graph(V, F).canonical).max() < 1e-9
    free = flatten(V, F, shrink_rate=0.14, time_limit_s=math.inf)
    assert free.metrics["unfinished"] == [] and free.metrics["overlapping_pairs"] == 0
