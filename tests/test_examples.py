"""The example shells: valid open meshes at the paper's physical sizes, with the intended curvature,
and the developable wrist-brace and pipe exactly developable (angle sum 2 pi at interior vertices)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from freeshell_fab import examples
from freeshell_fab.errors import MeshError
from freeshell_fab.mesh import (
    boundary_edges,
    boundary_loops,
    check_mesh,
    edge_lengths,
    load_mesh,
    merge_vertices,
    surface_area,
)


def angle_defects(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """2 pi minus the sum of triangle angles at each interior vertex (the discrete Gaussian curvature)."""
    angles = np.zeros(F.shape)
    for k in range(3):
        a = V[F[:, (k + 1) % 3]] - V[F[:, k]]
        b = V[F[:, (k + 2) % 3]] - V[F[:, k]]
        angles[:, k] = np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), (a * b).sum(axis=1))
    total = np.bincount(F.reshape(-1), angles.reshape(-1), minlength=len(V))
    interior = np.ones(len(V), dtype=bool)
    interior[np.unique(boundary_edges(F))] = False
    return 2 * np.pi - total[interior]


@pytest.fixture(scope="module")
def shapes():
    return {name: examples.make_example(name) for name in examples.EXAMPLES}


def test_every_example_is_one_open_manifold_shell(shapes):
    assert set(shapes) == {"hemisphere", "hyperboloid", "car", "mask", "wrist-brace", "neck-brace", "pipe", "saddle"}
    for name, (V, F) in shapes.items():
        assert V.dtype == np.float64 and F.dtype == np.int64 and V.shape[1] == F.shape[1] == 3
        check_mesh(V, F, name)  # raises on any defect: degenerate, non-manifold, pieces, closed
        assert len(boundary_loops(F)) == (3 if name == "mask" else 1), name
        assert len(merge_vertices(V, F)[0]) == len(V), f"{name} has duplicate vertices"


# name: (area cm^2 low, high) — the paper's Table 1 and the sizes
AREAS = {"hemisphere": (99, 101), "hyperboloid": (98, 102), "car": (108, 114), "mask": (195, 215)}


@pytest.mark.parametrize("name", sorted(AREAS))
def test_paper_models_have_the_paper_areas(shapes, name):
    V, F = shapes[name]
    low, high = AREAS[name]
    assert low <= surface_area(V, F) / 100 <= high


def test_hemisphere_is_a_40_mm_half_sphere(shapes):
    V, F = shapes["hemisphere"]
    assert np.allclose(np.linalg.norm(V, axis=1), 40.0)
    assert V[:, 2].min() == pytest.approx(0.0, abs=1e-9) and V[:, 2].max() == pytest.approx(40.0)
    # The inscribed triangles miss a little of 2 pi r^2.
    assert 0.99 < surface_area(V, F) / (2 * np.pi * 40.0**2) < 1.0


def test_mask_is_face_sized_with_two_eye_holes_and_a_nose(shapes):
    V, F = shapes["mask"]
    width, height, depth = np.ptp(V, axis=0)
    assert 200 <= width <= 250 and 100 <= height <= 160 and depth > 40
    loops = sorted(boundary_loops(F), key=len)
    holes = [V[loop] for loop in loops[:2]]
    centres = np.array([h.mean(axis=0) for h in holes])
    # The eye holes mirror each other across the face's middle, at the same height.
    assert centres[:, 0].min() < -20 and centres[:, 0].max() > 20
    assert abs(centres[0, 0] + centres[1, 0]) < 2 and abs(centres[0, 1] - centres[1, 1]) < 2
    # The nose ridge at the middle stands out: the highest point is near x = 0, below the eyes.
    top = V[V[:, 2].argmax()]
    assert abs(top[0]) < 10 and top[1] < centres[:, 1].min()
    # The sides wrap back around the head.
    assert V[np.abs(V[:, 0]) > 0.45 * width, 2].max() < V[:, 2].max() - 30


@pytest.mark.parametrize("name, sign", [("hemisphere", 1), ("hyperboloid", -1), ("neck-brace", -1), ("saddle", -1)])
def test_curvature_has_the_intended_sign(shapes, name, sign):
    defects = angle_defects(*shapes[name])
    assert (sign * defects > 0).all()


def test_car_panel_curvature_varies(shapes):
    defects = angle_defects(*shapes["car"])
    assert defects.max() > 0 and defects.min() < 0  # domed and saddle-shaped regions
    assert np.ptp(defects) > 10 * np.abs(defects).mean() / 2


@pytest.mark.parametrize("name", examples.DEVELOPABLE)
def test_developable_examples_are_exactly_developable(shapes, name):
    V, F = shapes[name]
    defects = angle_defects(V, F)
    assert len(defects) > 50
    assert np.abs(defects).max() < 1e-9
    # Every quad of the ruled grid is planar: both triangles of a quad share a normal.
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    half = len(F) // 2
    assert np.abs(np.einsum("ij,ij->i", n[:half], n[half:]) - 1.0).max() < 1e-12
    # Used as is: edges already about the 12 mm tile size.
    assert 10.0 < edge_lengths(V, F).mean() < 16.0


def test_developable_examples_are_parts_of_a_cylinder_and_a_cone(shapes):
    V, _ = shapes["pipe"]
    assert np.allclose(np.hypot(V[:, 0], V[:, 1]), 25.0)
    V, _ = shapes["wrist-brace"]
    radius = np.hypot(V[:, 0], V[:, 1])
    # A cone: the radius grows linearly along the axis, from the wrist (28) to the forearm (36).
    assert np.allclose(radius, 28.0 + (36.0 - 28.0) * V[:, 2] / 130.0)


@pytest.mark.parametrize("name", ["hemisphere", "hyperboloid", "car", "mask", "neck-brace", "saddle"])
def test_dense_examples_are_fine_enough_to_remesh(shapes, name):
    V, F = shapes[name]
    assert 3.0 < edge_lengths(V, F).mean() < 5.5


def test_paper_faces_match_table_1():
    assert examples.PAPER_FACES == {"hemisphere": 143, "hyperboloid": 162, "car": 188, "mask": 241}


def test_example_command_writes_a_loadable_file(cli, tmp_path, shapes):
    out = tmp_path / "sub" / "brace.obj"
    result = cli("example", "wrist-brace", "-o", out, "--json")
    assert result.exit_code == 0, result.stderr
    assert json.loads(result.stdout)["stats"]["faces"] == len(shapes["wrist-brace"][1])
    V, F = load_mesh(out)
    V0, F0 = shapes["wrist-brace"]
    assert np.array_equal(F, F0) and np.abs(V - V0).max() < 1e-8  # the oracle survives the OBJ round trip
    assert np.abs(angle_defects(V, F)).max() < 1e-7


def test_example_list_names_every_shape(cli):
    result = cli("example", "--list")
    assert result.exit_code == 0
    for name in examples.EXAMPLES:
        assert name in result.stdout


@pytest.mark.parametrize(
    "args, message",
    [
        (["teapot", "-o", "{dir}/t.obj"], "unknown example 'teapot' (known: hemisphere, hyperboloid, car, mask, wrist-brace, neck-brace, pipe, saddle)"),
        (["mask"], "example 'mask': give the output file with --output/-o FILE"),
        ([], "name an example"),
        (["mask", "-o", "{dir}/mask.dxf"], "mask.dxf: cannot write mesh format '.dxf'"),
    ],
)
def test_example_errors_are_one_line_exit_2(cli, tmp_path, args, message):
    result = cli("example", *[a.format(dir=tmp_path) for a in args])
    assert result.exit_code == 2
    assert result.stderr.startswith("error: ") and message in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_unknown_example_in_python_lists_the_names():
    with pytest.raises(MeshError, match="known: hemisphere"):
        examples.make_example("teapot")
