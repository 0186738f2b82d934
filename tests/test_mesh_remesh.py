"""Uniform remeshing of the examples and of the real meshes in ../shared/meshes: edge lengths near
the target and even, face count near the request, the boundary kept on the input boundary, and a
single manifold component without duplicate vertices."""

from __future__ import annotations

import igl
import numpy as np
import pytest

from freeshell_fab import examples
from freeshell_fab.errors import MeshError
from freeshell_fab.mesh import (
    MeshOptions,
    boundary_edges,
    boundary_loops,
    boundary_segments,
    check_mesh,
    distance_to_polylines,
    edge_for_faces,
    edge_lengths,
    load_mesh,
    prepare_mesh,
    remesh,
    scale_mesh,
    surface_area,
)


def assert_good_remesh(V, F, U, G, h, loops):
    """The properties every remeshed target must have (h: the target edge length, mm)."""
    check_mesh(U, G, "remeshed")  # finite, no degenerate faces, manifold, oriented, one piece, open
    assert len(boundary_loops(G)) == loops
    # No duplicate vertices (remesh_botsch can return split ones) and none unused.
    assert len(np.unique(np.round(U, 9), axis=0)) == len(U)
    assert np.array_equal(np.unique(G), np.arange(len(U)))
    # Edges about h, evenly: the spread of a good isotropic remesh is ~0.15.
    lengths = edge_lengths(U, G)
    assert 0.85 * h < lengths.mean() < 1.15 * h
    assert lengths.std() / lengths.mean() < 0.25
    # No sliver tiles: the smallest inscribed radius is a good part of an equilateral one (0.29 h).
    a, b, c = (np.linalg.norm(U[G[:, (k + 1) % 3]] - U[G[:, k]], axis=1) for k in range(3))
    double_area = np.linalg.norm(np.cross(U[G[:, 1]] - U[G[:, 0]], U[G[:, 2]] - U[G[:, 0]]), axis=1)
    assert (double_area / (a + b + c)).min() > 0.08 * h
    # The boundary: every boundary vertex on the input boundary polyline, boundary edges about h.
    on = np.unique(boundary_edges(G))
    scale = float(np.ptp(V, axis=0).max())
    assert distance_to_polylines(U[on], boundary_segments(V, F))[0].max() < 1e-9 * scale
    be = boundary_edges(G)
    assert 0.75 * h < np.linalg.norm(U[be[:, 1]] - U[be[:, 0]], axis=1).mean() < 1.25 * h
    # Every vertex on the input surface, and the area kept (chords cut curved parts slightly).
    d2, _, _ = igl.point_mesh_squared_distance(U, V, F)
    assert np.sqrt(d2.max()) < 1e-6 * scale
    assert 0.9 < surface_area(U, G) / surface_area(V, F) <= 1.0 + 1e-3
    # Consistent orientation with the input: normals agree with the nearest input face.
    _, nearest, _ = igl.point_mesh_squared_distance(U[G].mean(axis=1), V, F)
    n_out = np.cross(U[G[:, 1]] - U[G[:, 0]], U[G[:, 2]] - U[G[:, 0]])
    n_in = np.cross(V[F[nearest, 1]] - V[F[nearest, 0]], V[F[nearest, 2]] - V[F[nearest, 0]])
    assert ((n_out * n_in).sum(axis=1) > 0).mean() > 0.95


@pytest.mark.parametrize("name", sorted(examples.PAPER_FACES))
def test_paper_examples_remesh_to_the_paper_face_count(name):
    V, F = examples.make_example(name)
    target = examples.PAPER_FACES[name]
    U, G = remesh(V, F, faces=target)
    assert abs(len(G) - target) <= 0.06 * target
    assert_good_remesh(V, F, U, G, edge_for_faces(surface_area(V, F), target), len(boundary_loops(F)))


@pytest.mark.parametrize("name", ["neck-brace", "saddle", "mask", "hemisphere"])
def test_examples_remesh_to_the_default_12_mm_edge(name):
    V, F = examples.make_example(name)
    U, G = remesh(V, F)
    assert_good_remesh(V, F, U, G, 12.0, len(boundary_loops(F)))


def test_coarse_boundary_is_split_onto_the_input_polyline():
    # The pipe's grid has 13 mm boundary edges: a 6 mm remesh must split them, on the polyline.
    V, F = examples.make_example("pipe")
    U, G = remesh(V, F, edge_mm=6.0)
    check_mesh(U, G)
    be = boundary_edges(G)
    assert len(be) > 1.8 * len(boundary_edges(F))
    on = np.unique(be)
    assert distance_to_polylines(U[on], boundary_segments(V, F))[0].max() < 1e-9
    # Splitting only adds vertices: every input boundary corner is still there, exactly.
    corners = V[np.unique(boundary_edges(F))]
    assert distance_to_polylines(corners, U[be])[0].max() < 1e-9
    assert np.abs(U[on][:, None, :] - corners[None]).sum(axis=2).min(axis=0).max() < 1e-9


REAL = [
    # file, --size (mm), options, expected boundary loops
    ("face.obj", 200.0, {"faces": 250}, 1),
    ("camelhead.off", 150.0, {}, 1),
    ("lilium.obj", 200.0, {"faces": 250}, 1),
    ("halftunnel.off", 200.0, {}, 3),
]


@pytest.mark.parametrize("name, size, options, loops", REAL, ids=[r[0] for r in REAL])
def test_real_meshes_remesh(shared_meshes, name, size, options, loops):
    path = shared_meshes / name
    prepared = prepare_mesh(path, MeshOptions(size_mm=size, **options))
    V, F = load_mesh(path)
    V = scale_mesh(V, size_mm=size)
    U, G = prepared.vertices, prepared.faces
    if "faces" in options:
        assert abs(len(G) - options["faces"]) <= 0.06 * options["faces"]
        h = edge_for_faces(surface_area(V, F), options["faces"])
    else:
        h = 12.0
    stats = prepared.stats
    assert stats.faces == len(G) and stats.boundary_loops == loops and stats.edge_spread < 0.25
    if name == "camelhead.off":
        # Thin ears and lips, ~10 mm at this size: 12 mm edges cut them down, so only the
        # topology and a reduced area are asserted.
        assert surface_area(U, G) / surface_area(V, F) > 0.8
        check_mesh(U, G)
        assert len(boundary_loops(G)) == loops
    else:
        assert max(stats.bbox_mm) == pytest.approx(size, rel=0.02)
        assert_good_remesh(V, F, U, G, h, loops)


def test_remesh_refuses_unreasonable_targets():
    V, F = examples.make_example("hemisphere")
    with pytest.raises(MeshError, match="too small"):
        remesh(V, F, edge_mm=0.05, name="h.obj")
    with pytest.raises(MeshError, match="too long"):
        remesh(V, F, edge_mm=200.0, name="h.obj")
    with pytest.raises(MeshError, match="not both"):
        remesh(V, F, edge_mm=10.0, faces=100)


def test_remesh_reports_progress_in_order():
    V, F = examples.make_example("saddle")
    seen = []
    remesh(V, F, progress=lambda fraction, message: seen.append(fraction))
    assert seen and seen == sorted(seen) and seen[-1] == 1.0 and 0.0 <= seen[0]
