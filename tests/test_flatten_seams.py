"""Seams for surfaces no disc map can hold, the bevel clearance term, and the joinable groups."""

from __future__ import annotations

import numpy as np
import pytest

from freeshell_fab.examples import PAPER_FACES, make_example
from freeshell_fab.flatten.energies import EdgeClearance
from freeshell_fab.flatten.initial import area_ratios, boundary_loops
from freeshell_fab.flatten.metrics import edge_clearances, gaps
from freeshell_fab.flatten.seams import SeamLevel, preferred_area_ratio, seam_levels, trial_order
from freeshell_fab.flatten.targets import joinable_groups
from freeshell_fab.flatten.tiles import build_tile_graph
from freeshell_fab.mesh import MeshOptions, prepare_mesh, remesh
from freeshell_fab.tilegraph import is_connected


@pytest.fixture(scope="module")
def head(shared_meshes):
    """The face scan: a whole head open at the neck, 200 mm, 248 faces."""
    prepared = prepare_mesh(shared_meshes / "face.obj", MeshOptions(size_mm=200, faces=250))
    V, F = prepared.vertices, prepared.faces
    return V, F, seam_levels(V, F)


def test_the_uncut_head_is_squeezed_and_seams_give_its_area_back(head):
    V, F, levels = head
    assert levels[0].min_area_ratio < 0.0 and len(levels[0].seam_edges) == 0  # folded over
    first = levels[trial_order(levels)[0]]
    assert first.min_area_ratio >= 0.7
    # each level's corners are its map: the area ratios it reports, faces counter-clockwise
    assert area_ratios(V, F, first.corners).min() == pytest.approx(first.min_area_ratio)
    assert np.median(area_ratios(V, F, first.corners)) > 0.9 > np.median(area_ratios(V, F, levels[0].corners))
    # every level keeps the seams of the one before and cuts more
    for before, after in zip(levels, levels[1:]):
        kept = {tuple(e) for e in before.seam_edges}
        assert kept < {tuple(e) for e in after.seam_edges}


def test_seams_are_interior_edge_paths_from_the_boundary_and_keep_the_mesh_in_one_piece(head):
    V, F, levels = head
    seams = levels[-1].seam_edges
    graph = build_tile_graph(V, F)
    n = len(V)
    on_seam = np.isin(np.sort(graph.link_vertices, axis=1) @ [n, 1], seams @ [n, 1])
    assert on_seam.sum() == len(seams)  # every seam edge is an interior edge (a linkage)
    assert is_connected(graph.n_tiles, graph.link_faces[~on_seam])
    # the seam edges form trees, each reaching the boundary
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    _, label = connected_components(coo_matrix((np.ones(len(seams)), (seams[:, 0], seams[:, 1])), shape=(n, n)), directed=False)
    boundary = np.concatenate(boundary_loops(F))
    used = np.unique(seams)
    for component in np.unique(label[used]):
        members = used[label[used] == component]
        assert np.isin(members, boundary).any()
        assert len(members) - 1 == int(np.isin(seams[:, 0], members).sum())  # a tree: no loop cut out


@pytest.mark.parametrize("name", list(PAPER_FACES))
def test_the_paper_models_need_no_seam(name):
    V, F = remesh(*make_example(name), faces=PAPER_FACES[name])
    levels = seam_levels(V, F)
    assert trial_order(levels)[0] == 0 and len(levels[0].seam_edges) == 0


def test_trial_order_starts_at_the_first_level_keeping_the_preferred_area():
    levels = [SeamLevel(np.zeros((1, 3, 2)), np.zeros((0, 2), dtype=np.int64), r) for r in (-0.1, 0.3, 0.72, 0.75, 0.8)]
    assert trial_order(levels, preferred_ratio=0.7, trials=4) == [2, 3, 1, 4]
    assert trial_order(levels[:2], preferred_ratio=0.7) == [1, 0]  # none reaches it: the last first


def _pair(gap_mm: float, turn_deg: float = 0.0) -> tuple[np.ndarray, object]:
    """Two right triangles sharing the edge x = 0 (10 mm long), laid flat with a gap, the second
    turned about the far end of its edge."""
    V = np.array([[0.0, 0, 0], [0, 10, 0], [-8, 0, 0], [8, 0, 0]])
    F = np.array([[0, 1, 2], [1, 0, 3]])
    graph = build_tile_graph(V, F)
    left = V[F[0], :2]
    right = V[F[1], :2] + [gap_mm, 0.0]
    t = np.radians(turn_deg)
    pivot = right[0]  # vertex 1, (gap, 10)
    rotation = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    right = (right - pivot) @ rotation.T + pivot
    return np.stack([left, right]), graph


def test_edge_clearance_is_the_gap_of_a_square_pair_and_sees_a_turned_one():
    X, graph = _pair(1.5)
    assert edge_clearances(X, graph) == pytest.approx([1.5])
    assert gaps(X, graph) == pytest.approx([1.5])
    X, graph = _pair(1.5, turn_deg=-5.0)  # the near end of the edge swings in by 10 sin 5 deg
    assert edge_clearances(X, graph)[0] < 1.5 - 0.8
    energy, grad = EdgeClearance.of(graph, np.array([0]), np.array([1.5]))(X.ravel())
    assert energy > 0 and np.abs(grad).max() > 0
    assert EdgeClearance.of(graph, np.array([0]), np.array([1.5]))(_pair(1.6)[0].ravel())[0] == 0.0


def test_joinable_groups_split_where_a_fold_is_too_tight_for_the_tiles():
    # two triangles folded by 90 degrees: bevels of 2.4 mm tiles need 2.5 mm, which 14 % cannot close
    V = np.array([[0.0, 0, 0], [0, 10, 0], [-8, 0, 0], [0, 0, 8]])
    graph = build_tile_graph(V, np.array([[0, 1, 2], [1, 0, 3]]))
    assert graph.dihedral_deg[0] == pytest.approx(90.0)
    assert joinable_groups(graph, 0.14, 2.4)[0] == 2
    assert joinable_groups(graph, 0.60, 2.4)[0] == 1
    V, F = remesh(*make_example("hemisphere"), faces=PAPER_FACES["hemisphere"])
    assert joinable_groups(build_tile_graph(V, F), 0.14, 2.4)[0] == 1


def test_half_tunnel_at_150_mm_cannot_be_joined_within_pla_rate(shared_meshes):
    prepared = prepare_mesh(shared_meshes / "halftunnel.off", MeshOptions(size_mm=150))
    graph = build_tile_graph(prepared.vertices, prepared.faces)
    assert joinable_groups(graph, 0.14, 2.4)[0] > 10
    assert joinable_groups(graph, 0.14, 1.2)[0] > 1


def test_large_meshes_start_closer_to_their_area():
    assert preferred_area_ratio(250) == 0.7 and preferred_area_ratio(16000) > 0.9


def test_separating_edges_part_overlapping_tiles_the_short_way():
    from freeshell_fab.flatten.metrics import overlapping_pairs, separating_edges

    X, graph = _pair(-1.0)  # the right triangle pushed 1 mm into the left one
    pairs = np.array([[0, 1]])
    assert len(overlapping_pairs(X)) == 1
    lines, points = separating_edges(X, pairs)
    # the shared edge x = 0 of either tile: 1 mm apart, not the long way round
    term = EdgeClearance.apart(graph, lines, points, 0.1)
    energy, grad = term(X.ravel())
    assert energy > 0
    moved = X.copy()
    moved[1] += [1.1, 0.0]
    assert term(moved.ravel())[0] == pytest.approx(0.0, abs=1e-12) and len(overlapping_pairs(moved)) == 0
