"""Small generated target meshes (mm) for the flattening tests: a spherical cap, a saddle, a
developable cylinder strip. Vectorised numpy grids, no files."""

from __future__ import annotations

import numpy as np
from scipy.spatial import Delaunay


def _disc(rings: int) -> tuple[np.ndarray, np.ndarray]:
    counts = [1] + [6 * r for r in range(1, rings + 1)]
    radius = np.concatenate([np.full(c, r / rings) for r, c in enumerate(counts)])
    angle = np.concatenate([np.arange(c) * 2 * np.pi / c for c in counts])
    P = np.stack([radius * np.cos(angle), radius * np.sin(angle)], 1)
    return P, Delaunay(P).simplices.astype(np.int64)


def sphere_cap(rings: int = 5, radius_mm: float = 60.0, cap_deg: float = 90.0) -> tuple[np.ndarray, np.ndarray]:
    """A spherical cap (hemisphere at 90 degrees) of about 6 rings^2 faces."""
    P, F = _disc(rings)
    rho, theta = np.linalg.norm(P, axis=1) * np.radians(cap_deg), np.arctan2(P[:, 1], P[:, 0])
    V = radius_mm * np.stack([np.sin(rho) * np.cos(theta), np.sin(rho) * np.sin(theta), np.cos(rho)], 1)
    return V, F


def _grid_faces(rows: int, cols: int) -> np.ndarray:
    i, j = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    a = (i * (cols + 1) + j).ravel()
    b, c, d = a + 1, a + cols + 1, a + cols + 2
    return np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)]).astype(np.int64)


def saddle(n: int = 8, size_mm: float = 120.0, k: float = 0.004) -> tuple[np.ndarray, np.ndarray]:
    """z = k (x^2 - y^2) over a square grid: negative Gaussian curvature."""
    x = np.linspace(-size_mm / 2, size_mm / 2, n + 1)
    X, Y = np.meshgrid(x, x, indexing="ij")
    return np.stack([X, Y, k * (X**2 - Y**2)], -1).reshape(-1, 3), _grid_faces(n, n)


def cylinder_strip(n_around: int = 8, n_along: int = 4, radius_mm: float = 50.0, width_mm: float = 100.0,
                   angle_deg: float = 180.0) -> tuple[np.ndarray, np.ndarray]:
    """Part of a cylinder: developable, so it flattens with no stretch (an exact oracle)."""
    t = np.radians(np.linspace(0, angle_deg, n_around + 1))
    y = np.linspace(0, width_mm, n_along + 1)
    Y, T = np.meshgrid(y, t, indexing="ij")
    V = np.stack([radius_mm * np.cos(T), Y, radius_mm * np.sin(T)], -1).reshape(-1, 3)
    return V, _grid_faces(n_along, n_around)


# ---------------------------------------------------------------------------------------------
# tests of the flattening pieces (the shapes above are also used by test_flatten_*.py)

import pytest  # noqa: E402

from freeshell_fab.flatten.energies import (  # noqa: E402
    CentroidDistance,
    EdgeClearance,
    PairTerms,
    fair_energy,
    gap_energy,
    rigid_energy,
)
from freeshell_fab.flatten.initial import harmonic_map, initial_map  # noqa: E402
from freeshell_fab.flatten.metrics import gaps, overlapping_pairs, required_shrink  # noqa: E402
from freeshell_fab.flatten.refine import refine_gaps  # noqa: E402
from freeshell_fab.flatten.rigid import RigidPoses, congruence_error, snap_tiles  # noqa: E402
from freeshell_fab.flatten.targets import linkage_gaps_mm, paper_gap_mm  # noqa: E402
from freeshell_fab.flatten.tiles import build_tile_graph, split_tiles  # noqa: E402
from freeshell_fab.tilegraph import cut_selected, is_connected  # noqa: E402


@pytest.fixture(scope="module")
def cap():
    V, F = sphere_cap(rings=3)
    return V, F, build_tile_graph(V, F)


def _signed_areas(X: np.ndarray) -> np.ndarray:
    e1, e2 = X[:, 1] - X[:, 0], X[:, 2] - X[:, 0]
    return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def _check_gradient(fun, x: np.ndarray, seed: int = 0) -> None:
    """Central differences along random directions match the analytic directional derivative."""
    rng = np.random.default_rng(seed)
    _, grad = fun(x)
    for _ in range(4):
        direction = rng.normal(size=x.size)
        h = 1e-6
        numeric = (fun(x + h * direction)[0] - fun(x - h * direction)[0]) / (2 * h)
        analytic = float(grad @ direction)
        assert numeric == pytest.approx(analytic, rel=1e-5, abs=1e-9)


def _perturbed_tiles(V, F, graph, scale=0.8, seed=1):
    rng = np.random.default_rng(seed)
    X = split_tiles(initial_map(V, F), F)
    return (X + rng.normal(scale=scale, size=X.shape)).ravel()


def test_tile_graph_has_one_linkage_per_interior_edge(cap):
    V, F, graph = cap
    edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert graph.n_links == int((counts == 2).sum())
    corner_vertex = F.reshape(-1)
    # both copies of a linkage vertex are corners of that vertex, in tiles f and g
    assert np.array_equal(corner_vertex[graph.copies[:, 0, 0]], graph.link_vertices[:, 0])
    assert np.array_equal(corner_vertex[graph.copies[:, 0, 1]], graph.link_vertices[:, 0])
    assert np.array_equal(corner_vertex[graph.copies[:, 1, 1]], graph.link_vertices[:, 1])
    assert np.array_equal(graph.copies[:, 0, 0] // 3, graph.link_faces[:, 0])
    assert np.array_equal(graph.copies[:, 0, 1] // 3, graph.link_faces[:, 1])
    # the apex is the tile's third corner
    assert np.all(corner_vertex[graph.apexes[:, 0]] != graph.link_vertices[:, 0])
    assert np.all(corner_vertex[graph.apexes[:, 0]] != graph.link_vertices[:, 1])
    # fan pairs copy one vertex and are never a linkage's copy pair
    assert np.array_equal(corner_vertex[graph.fan_pairs[:, 0]], corner_vertex[graph.fan_pairs[:, 1]])


def test_canonical_triangles_are_congruent_and_dihedral_of_a_plane_is_zero(cap):
    V, F, graph = cap
    lengths_3d = np.linalg.norm(V[F[:, [1, 2, 0]]] - V[F], axis=2)
    assert np.allclose(graph.tile_edges_mm, lengths_3d, atol=1e-9)
    assert np.all(_signed_areas(graph.canonical) > 0)
    flat_V = V.copy()
    flat_V[:, 2] = 0.0
    assert np.allclose(build_tile_graph(flat_V, F).dihedral_deg, 0.0, atol=1e-6)
    # on a sphere of radius R, the normals of neighbours turn by about the centroid distance / R
    assert np.all(graph.dihedral_deg > 0) and np.all(graph.dihedral_deg < 45)


@pytest.mark.parametrize("name", ["rigid", "gap", "fair", "cross", "separation", "fan", "collide", "window", "bevel", "apart", "all"])
def test_energy_gradients_match_finite_differences(cap, name):
    V, F, graph = cap
    x = _perturbed_tiles(V, F, graph)
    gap = np.full(graph.n_links, 1.2)
    half = np.arange(graph.n_links) % 2 == 0
    funs = {
        "rigid": lambda y: rigid_energy(y, graph, magnification=1.1),
        "gap": lambda y: gap_energy(y, graph, gap, half),
        "fair": lambda y: fair_energy(y, graph, gap),
        "cross": PairTerms.cross(graph, gap, np.flatnonzero(half)),
        "separation": PairTerms.separation(graph, np.full(graph.n_links, 3.0), np.arange(graph.n_links)),
        "fan": PairTerms.fan(graph, 3.0),
        "collide": CentroidDistance.between(graph, np.array([[0, 5], [1, 7], [2, 9]]), 40.0),
        "window": CentroidDistance.window(graph, np.arange(graph.n_links), 0.2, 0.3),
        "bevel": EdgeClearance.of(graph, np.arange(graph.n_links), np.full(graph.n_links, 1.0)),
        "apart": EdgeClearance.apart(graph, np.array([[0, 1, 2], [9, 10, 11]]), np.array([[15, 16, 17], [21, 22, 23]]), 40.0),
        "all": PairTerms.rigid(graph) + PairTerms.gap(graph, gap, np.arange(graph.n_links)) + PairTerms.fan(graph, 3.0),
    }
    energy, _ = funs[name](x)
    assert energy > 0  # the test point is not a minimum, so the gradient is not trivially zero
    _check_gradient(funs[name], x)


def test_rigid_pose_gradient_matches_finite_differences(cap):
    V, F, graph = cap
    poses = RigidPoses(graph.canonical)
    p0 = poses.fit(split_tiles(initial_map(V, F), F))
    terms = PairTerms.gap(graph, np.full(graph.n_links, 1.0), np.arange(graph.n_links))

    def fun(flat):
        p = flat.reshape(-1, 3)
        X = poses.corners(p)
        energy, grad = terms(X.ravel())
        return energy, poses.pull_back(p, X, grad.reshape(X.shape)).ravel()

    _check_gradient(fun, p0.ravel() + 0.01)
    assert congruence_error(poses.corners(p0), graph.canonical).max() < 1e-9


def test_zero_energy_at_the_targets(cap):
    V, F, graph = cap
    X = graph.canonical.ravel()
    assert rigid_energy(X, graph)[0] == pytest.approx(0.0, abs=1e-20)
    assert rigid_energy(X, graph, magnification=1.1)[0] > 0


def test_initial_map_keeps_area_and_orientation(cap):
    V, F, graph = cap
    area_3d = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1).sum()
    H = harmonic_map(V, F)
    assert np.abs(_signed_areas(H[F])).sum() == pytest.approx(area_3d, rel=1e-9)
    UV = initial_map(V, F)
    assert np.all(_signed_areas(UV[F]) > 0)
    # ARAP keeps edge lengths closer to 3D than the harmonic map does
    lengths = lambda P: np.linalg.norm(P[F[:, [1, 2, 0]]] - P[F], axis=2)  # noqa: E731
    target = graph.tile_edges_mm
    assert np.abs(lengths(UV) - target).mean() < np.abs(lengths(H) - target).mean()


def test_initial_map_refuses_a_closed_mesh():
    from freeshell_fab.errors import LayoutError

    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    with pytest.raises(LayoutError, match="closed"):
        initial_map(V, F)


def test_paper_gap_makes_an_equilateral_pair_need_exactly_r():
    E, r = 12.0, 0.14
    a = paper_gap_mm(E, r)
    # two coplanar equilateral tiles sharing the edge x = 0, pulled apart by a
    h = E * np.sqrt(3) / 2
    f = np.array([[0, 0], [0, E], [-h, E / 2]])
    g = np.array([[a, E], [a, 0], [a + h, E / 2]])
    V = np.array([[0, 0, 0], [0, E, 0], [-h, E / 2, 0], [h, E / 2, 0]])
    F = np.array([[0, 1, 2], [1, 0, 3]])
    graph = build_tile_graph(V, F)
    X = np.stack([f, g]).astype(float)
    assert required_shrink(X, graph)[0] == pytest.approx(r, abs=1e-12)
    assert gaps(X, graph)[0] == pytest.approx(a, abs=1e-12)
    # the per-linkage target reproduces the paper's gap for this pair (thin tiles: no bevel bound)
    assert linkage_gaps_mm(graph, r, tile_thickness_mm=0.0)[0] == pytest.approx(a, abs=1e-9)


def test_bevel_bound_raises_the_gap_of_folded_linkages():
    V, F = cylinder_strip(n_around=4, angle_deg=120)  # 30 degree folds
    graph = build_tile_graph(V, F)
    folded = graph.dihedral_deg > 1
    thin = linkage_gaps_mm(graph, 0.02, tile_thickness_mm=0.8)
    thick = linkage_gaps_mm(graph, 0.02, tile_thickness_mm=6.0)
    assert np.all(thick[folded] >= 6.0 * np.tan(np.radians(graph.dihedral_deg[folded]) / 2))
    assert np.all(thick[folded] > thin[folded])


def test_overlap_test_separates_touching_from_overlapping():
    tri = np.array([[0, 0], [10, 0], [0, 10]], dtype=float)
    apart = np.stack([tri, tri + [10.5, 0]])
    touching = np.stack([tri, np.array([[10, 0], [0, 10], [10, 10]], dtype=float)])
    crossing = np.stack([tri, tri + [3, 3]])
    assert len(overlapping_pairs(apart)) == 0
    assert len(overlapping_pairs(touching)) == 0
    assert overlapping_pairs(crossing).tolist() == [[0, 1]]


def test_snap_makes_tiles_exactly_congruent_without_mirroring(cap):
    V, F, graph = cap
    rng = np.random.default_rng(3)
    X = split_tiles(initial_map(V, F), F) + rng.normal(scale=0.5, size=(len(F), 3, 2))
    snapped = snap_tiles(X, graph.canonical)
    assert congruence_error(snapped, graph.canonical).max() < 1e-9
    assert np.all(_signed_areas(snapped) > 0)
    # a mirror image is not congruent under proper motions
    mirrored = graph.canonical * [-1, 1]
    assert congruence_error(mirrored, graph.canonical).max() > 0.1


def _random_graph(rng, n):
    """A connected random graph on n nodes: a random tree plus random extra edges."""
    tree = np.stack([rng.integers(0, np.arange(1, n)), np.arange(1, n)], 1)
    extra = rng.integers(0, n, size=(2 * n, 2))
    extra = extra[extra[:, 0] != extra[:, 1]]
    pairs = np.unique(np.sort(np.concatenate([tree, extra]), axis=1), axis=0)
    return pairs[rng.permutation(len(pairs))]


def _reverse_delete(n, pairs, severity):
    """The paper's procedure, literally: remove selected linkages in decreasing order, put one
    back when the graph falls apart."""
    kept = np.ones(len(pairs), dtype=bool)
    for index in np.argsort(-severity, kind="stable"):
        if severity[index] <= 0:
            break
        kept[index] = False
        if not is_connected(n, pairs[kept]):
            kept[index] = True
    return kept


@pytest.mark.parametrize("seed", range(8))
def test_auto_cut_never_disconnects_and_equals_reverse_delete(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(5, 60))
    pairs = _random_graph(rng, n)
    gaps_mm = rng.uniform(0.0, 3.0, size=len(pairs)) + 1e-6 * np.arange(len(pairs))  # distinct
    severity = np.where(rng.random(len(pairs)) < 0.7, gaps_mm, 0.0)
    kept = cut_selected(n, pairs, np.ones(len(pairs), dtype=bool), severity)
    assert is_connected(n, pairs[kept])
    assert np.all(kept[severity == 0])  # only selected linkages are cut
    assert np.array_equal(kept, _reverse_delete(n, pairs, severity))
    # maximal: putting back any cut linkage is unnecessary, removing any kept selected one disconnects
    for index in np.flatnonzero(kept & (severity > 0)):
        trial = kept.copy()
        trial[index] = False
        assert not is_connected(n, pairs[trial])


def test_refinement_moves_the_mean_gap_to_the_target_and_keeps_tiles():
    V, F = cylinder_strip()
    graph = build_tile_graph(V, F)
    # the developable strip maps isometrically; tiles spread 10% apart have true gaps
    X = snap_tiles(split_tiles(initial_map(V, F), F), graph.canonical)
    X = X - X.mean(axis=1, keepdims=True) + 1.1 * X.mean(axis=1, keepdims=True)
    retained = np.ones(graph.n_links, dtype=bool)
    before = gaps(X, graph).mean()
    for target in (0.5 * before, 1.5 * before):
        Y = refine_gaps(X, graph, retained, target)
        assert gaps(Y, graph).mean() == pytest.approx(target, abs=1e-4)
        assert congruence_error(Y, graph.canonical).max() < 1e-9


def test_pull_bridges_brings_a_bridge_connector_inside_the_rate():
    """Two flat tiles joined by one linkage (a bridge: cutting it splits the plate) laid too far
    apart: the smaller side moves along the connector until it needs rate - margin, exactly."""
    from freeshell_fab.flatten.core import pull_bridges
    from freeshell_fab.flatten.metrics import required_shrink
    from freeshell_fab.flatten.tiles import build_tile_graph, split_tiles

    V = np.array([[0.0, 0.0, 0.0], [12.0, 0.0, 0.0], [6.0, 10.0, 0.0], [6.0, -10.0, 0.0]])
    F = np.array([[0, 1, 2], [1, 0, 3]])
    graph = build_tile_graph(V, F)
    X = split_tiles(V[:, :2], F)
    X[1] += [0.0, -3.0]  # 3 mm gap: far beyond what 0.14 can close
    retained = np.ones(graph.n_links, dtype=bool)
    assert required_shrink(X, graph)[0] > 0.14
    pulled = pull_bridges(X, graph, retained, 0.14, margin=0.005)
    assert required_shrink(pulled, graph)[0] == pytest.approx(0.135, abs=1e-12)
    # rigid move: both tiles keep their shape
    assert np.allclose(pulled[0], X[0]) and np.allclose(pulled[1] - pulled[1].mean(0), X[1] - X[1].mean(0))


def test_restricted_terms_keep_the_moving_tiles_energy_and_gradient(cap):
    from freeshell_fab.flatten.energies import Energy

    V, F, graph = cap
    x = _perturbed_tiles(V, F, graph)
    gap = np.full(graph.n_links, 1.2)
    full = Energy((PairTerms.gap(graph, gap, np.arange(graph.n_links)) + PairTerms.fan(graph, 3.0),
                   CentroidDistance.window(graph, np.arange(graph.n_links), 0.2, 0.3),
                   EdgeClearance.of(graph, np.arange(graph.n_links), np.full(graph.n_links, 1.0))))
    moving = np.zeros(graph.n_tiles, dtype=bool)
    moving[:3] = True
    part = full.restricted(moving)
    _, g_full = full(x)
    _, g_part = part(x)
    corners = np.repeat(moving, 6)
    assert np.allclose(g_part[corners], g_full[corners]) and np.any(g_part[corners] != 0)
    # moving those tiles changes both energies by the same amount: the dropped terms are constant
    step = np.where(corners, 0.05, 0.0)
    assert full(x + step)[0] - full(x)[0] == pytest.approx(part(x + step)[0] - part(x)[0], rel=1e-9)
