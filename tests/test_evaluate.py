"""Scan evaluation: registration recovers known motions, distances match analytic values, error
PLY and every user-facing error."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from freeshell_fab.errors import MeshError
from freeshell_fab.fidelity.evaluate import (
    Scan,
    error_colors,
    evaluate_scan,
    load_scan,
    load_target,
    point_distances,
    register,
    save_error_ply,
)


def rotation(axis, degrees: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=float)
    return trimesh.transformations.rotation_matrix(np.radians(degrees), axis / np.linalg.norm(axis))[:3, :3]


def angle_deg(R: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))


@pytest.fixture(scope="module")
def lilium(shared_meshes):
    """A real, curved, asymmetric sheet (libigl's lilium), scaled to ~100 mm."""
    mesh = trimesh.load(shared_meshes / "lilium.obj", force="mesh", process=False)
    V = np.asarray(mesh.vertices, dtype=float)
    V = (V - V.mean(axis=0)) * (100.0 / np.ptp(V, axis=0).max())
    return V, np.asarray(mesh.faces, dtype=np.int64)


def sample(V, F, n, seed):
    points, _ = trimesh.sample.sample_surface(trimesh.Trimesh(V, F, process=False), n, seed=seed)
    return np.asarray(points)


def sphere(radius: float, subdivisions: int = 4):
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces, dtype=np.int64)


@pytest.mark.parametrize("noise_mm", [0.0, 0.05])
def test_registration_recovers_a_known_rigid_motion(lilium, noise_mm):
    V, F = lilium
    P = sample(V, F, 2000, seed=3)
    R, t = rotation([1.0, -2.0, 0.5], 140.0), np.array([30.0, -20.0, 15.0])
    scan = P @ R.T + t + np.random.default_rng(1).normal(scale=noise_mm, size=P.shape)
    reg = register(scan, V, F)
    # the registration must be the inverse motion: x -> R^T (x - t)
    assert angle_deg(reg.rotation @ R) < 0.5
    assert np.linalg.norm(reg.translation + R.T @ t) < 0.05
    assert reg.scale == 1.0


def test_fitted_scale_recovers_units(lilium):
    V, F = lilium
    P = sample(V, F, 1500, seed=4)
    R, t = rotation([0.0, 1.0, 1.0], 25.0), np.array([0.01, 0.02, -0.03])
    scan = 0.001 * P @ R.T + t  # the same shell scanned in metres
    reg = register(scan, V, F, scale=True)
    assert reg.scale == pytest.approx(1000.0, rel=1e-4)
    assert angle_deg(reg.rotation @ R) < 0.5
    assert np.abs(reg.apply(scan) - P).max() < 0.05


def test_a_sphere_cap_registers_by_its_boundary():
    # every turn about a cap's axis fits the sphere: only the (polygonal) boundary tells them apart
    V, F = sphere(40.0, subdivisions=3)
    cap = trimesh.Trimesh(V, F[V[F].mean(axis=1)[:, 2] > 15.0], process=False)
    cap.remove_unreferenced_vertices()
    V, F = np.asarray(cap.vertices), np.asarray(cap.faces, dtype=np.int64)
    P = sample(V, F, 3000, seed=5)
    R, t = rotation([0.2, 0.5, -0.3], 35.0), np.array([5.0, 6.0, 7.0])
    stats = evaluate_scan(Scan(points=P @ R.T + t), V, F).stats
    assert stats.mean_mm < 0.02 and stats.max_mm < 0.5  # a wrong turn leaves mm at the boundary


def test_distances_to_a_sphere_are_the_radial_offset():
    # points on spheres of radius R + delta / R - delta against a sphere mesh of radius R: the
    # inscribed polyhedron lies between the balls of radii r_in and R, so the distance is delta
    # up to the tessellation error R - r_in, which is bounded here
    R, delta = 50.0, 2.0
    V, F = sphere(R)
    T = V[F]
    normals = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])
    r_in = np.abs(np.einsum("fi,fi->f", normals / np.linalg.norm(normals, axis=1, keepdims=True), T[:, 0])).min()
    tessellation = R - r_in
    assert 0 < tessellation < 0.1
    directions = np.random.default_rng(7).normal(size=(5000, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    outside = point_distances((R + delta) * directions, V, F)
    inside = point_distances((R - delta) * directions, V, F)
    assert outside.min() >= delta - 1e-9 and outside.max() <= delta + tessellation + 1e-9
    assert inside.min() >= delta - tessellation - 1e-9 and inside.max() <= delta + 1e-9
    stats = evaluate_scan(Scan(points=(R + delta) * directions), V, F, align=False).stats
    assert stats.points == 5000
    assert delta <= stats.mean_mm <= stats.p95_mm <= stats.max_mm <= delta + tessellation + 1e-9


def test_error_colors_run_from_blue_to_red():
    colors = error_colors(np.array([0.0, 2.5, 5.0, 12.0, 1.25, 3.75]), clamp_mm=5.0)
    assert colors[0].tolist() == [0, 0, 255]
    assert colors[1].tolist() == [0, 255, 0]
    assert colors[2].tolist() == [255, 0, 0] == colors[3].tolist()
    assert colors[4].tolist() == [0, 255, 255] and colors[5].tolist() == [255, 255, 0]
    ramp = error_colors(np.linspace(0, 5, 50), 5.0).astype(int)
    assert np.all(np.diff(ramp[:, 0]) >= 0) and np.all(np.diff(ramp[:, 2]) <= 0)  # red rises, blue falls


def test_error_ply_holds_colours_and_distances(tmp_path):
    V, F = sphere(10.0, subdivisions=1)
    d = np.linspace(0.0, 6.0, len(V))
    path = tmp_path / "error.ply"
    save_error_ply(path, V, d, clamp_mm=5.0, faces=F)
    mesh = trimesh.load(path, process=False)
    assert len(mesh.vertices) == len(V) and len(mesh.faces) == len(F)
    assert np.allclose(mesh.vertices, V, atol=1e-5)
    assert np.array_equal(mesh.visual.vertex_colors[:, :3], error_colors(d, 5.0))
    # the distance scalar, read back from the binary body with the header's layout
    data = path.read_bytes()
    body = data[data.index(b"end_header\n") + len(b"end_header\n") :]
    vertex = np.frombuffer(body, count=len(V), dtype=[("xyz", "<f4", 3), ("rgb", "u1", 3), ("distance_mm", "<f4")])
    assert np.allclose(vertex["distance_mm"], d, atol=1e-5)
    assert not list(tmp_path.glob(".*.part"))


def test_scan_formats(tmp_path):
    V, F = sphere(10.0, subdivisions=1)
    np.savetxt(tmp_path / "a.xyz", np.hstack([V, np.ones((len(V), 3))]), header="x y z nx ny nz")
    np.savetxt(tmp_path / "a.csv", V, delimiter=",")
    trimesh.PointCloud(V).export(tmp_path / "cloud.ply")
    trimesh.Trimesh(V, F, process=False).export(tmp_path / "mesh.obj")
    for name in ("a.xyz", "a.csv", "cloud.ply"):
        scan = load_scan(tmp_path / name)
        assert np.allclose(scan.points, V, atol=1e-6) and scan.faces is None
    mesh = load_scan(tmp_path / "mesh.obj")
    assert len(mesh.points) == len(V) and len(mesh.faces) == len(F)


def test_target_from_a_layout_is_its_exact_mesh(tmp_path):
    from freeshell_fab.layout import Layout, TargetMesh, save_layout

    V = [[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 1.0]]
    layout = Layout(target=TargetMesh(vertices=V, faces=[[0, 1, 2]]), tiles=[[[0, 0], [10, 0], [0, 10]]], linkages=[])
    save_layout(layout, tmp_path / "layout.json")
    Vt, Ft = load_target(tmp_path / "layout.json")
    assert np.array_equal(Vt, np.array(V)) and Ft.tolist() == [[0, 1, 2]]


# ------------------------------------------------------------------------------------ the CLI


@pytest.fixture()
def files(tmp_path, lilium):
    V, F = lilium
    target = tmp_path / "target.obj"
    trimesh.Trimesh(V, F, process=False).export(target)
    P = sample(V, F, 2000, seed=9)
    R = rotation([0.0, 0.0, 1.0], 30.0)
    np.savetxt(tmp_path / "scan.xyz", P @ R.T + [3.0, 2.0, 1.0])
    return tmp_path, target


def one_line_error(result, *needles):
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert "Traceback" not in result.output
    for needle in needles:
        assert needle in lines[0], lines[0]


def test_cli_evaluate_json_and_error_ply(cli, files):
    tmp, target = files
    out = tmp / "error.ply"
    result = cli("evaluate", tmp / "scan.xyz", "--target", target, "-o", out, "--json")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["points"] == 2000
    assert summary["mean_mm"] <= summary["p95_mm"] <= summary["max_mm"] < 0.05
    mesh = trimesh.load(out, process=False)
    assert len(mesh.vertices) == 2000
    assert np.all(mesh.visual.vertex_colors[:, 2] > 200)  # every point near 0 mm: blue


def test_cli_evaluate_a_mesh_scan_gives_a_coloured_mesh(cli, files, lilium):
    tmp, target = files
    V, F = lilium
    scan = tmp / "scan.ply"
    trimesh.Trimesh(V @ rotation([1.0, 0.0, 0.0], 20.0).T + 1.5, F, process=False).export(scan)
    out = tmp / "error.ply"
    result = cli("evaluate", scan, "--target", target, "-o", out, "--json")
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["max_mm"] < 0.01
    mesh = trimesh.load(out, process=False)
    assert len(mesh.vertices) == len(V) and len(mesh.faces) == len(F)


def test_cli_evaluate_without_alignment_sees_the_offset(cli, files):
    tmp, target = files
    result = cli("evaluate", tmp / "scan.xyz", "--target", target, "--no-align", "--json")
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["mean_mm"] > 1.0


def test_cli_evaluate_table(cli, files):
    tmp, target = files
    result = cli("evaluate", tmp / "scan.xyz", "--target", target)
    assert result.exit_code == 0, result.output
    assert "mean mm" in result.stdout and "2000" in result.stdout


def test_cli_evaluate_errors(cli, files):
    tmp, target = files
    scan = tmp / "scan.xyz"
    one_line_error(cli("evaluate", tmp / "missing.ply", "--target", target), "missing.ply", "no such file")
    one_line_error(cli("evaluate", scan, "--target", tmp / "nope.obj"), "nope.obj")
    bad = tmp / "bad.xyz"
    bad.write_text("1 2 3\n4 5 6\n7 eight 9\n")
    one_line_error(cli("evaluate", bad, "--target", target), "bad.xyz", "line 3")
    short = tmp / "short.xyz"
    short.write_text("1 2 3\n4 5 6\n")
    one_line_error(cli("evaluate", short, "--target", target), "short.xyz", "at least 3")
    line = tmp / "line.xyz"
    line.write_text("0 0 0\n1 1 1\n2 2 2\n3 3 3\n")
    one_line_error(cli("evaluate", line, "--target", target), "line.xyz", "lie on a line")
    weird = tmp / "scan.vtk"
    weird.write_text("x")
    one_line_error(cli("evaluate", weird, "--target", target), "scan.vtk", "unsupported")
    broken = tmp / "broken.ply"
    broken.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nend_header\n1\n")
    one_line_error(cli("evaluate", broken, "--target", target), "broken.ply")
    cloud = tmp / "cloud.ply"
    trimesh.PointCloud(np.random.default_rng(0).normal(size=(10, 3))).export(cloud)
    one_line_error(cli("evaluate", scan, "--target", cloud), "cloud.ply")
    one_line_error(cli("evaluate", scan, "--target", target, "--clamp", "0"), "--clamp")
    one_line_error(cli("evaluate", scan, "--target", target, "-o", tmp / "e.stl"), "e.stl", "PLY")
    one_line_error(cli("evaluate", scan, "--target", tmp / "layout.json"), "layout.json")


def test_load_scan_names_the_file(tmp_path):
    nan = tmp_path / "nan.xyz"
    nan.write_text("1 2 3\n4 nan 6\n7 8 9\n")
    with pytest.raises(MeshError, match=r"nan\.xyz: point 1 has a non-finite coordinate"):
        load_scan(nan)


def test_cli_evaluate_remeshes_the_target_only_when_asked(cli, files):
    tmp, target = files
    as_given = json.loads(cli("evaluate", tmp / "scan.xyz", "--target", target, "--json").stdout)
    remeshed = json.loads(cli("evaluate", tmp / "scan.xyz", "--target", target, "--edge", "12", "--json").stdout)
    faces = len(trimesh.load(target, process=False).faces)
    assert as_given["target_faces"] == faces and remeshed["target_faces"] < faces / 4
    # the scan was sampled on the mesh as given: measured against it, it is on the surface
    assert as_given["mean_mm"] < 0.01 < remeshed["mean_mm"]


def test_cli_evaluate_report_is_one_page_with_the_scan_in_3d(cli, files):
    tmp, target = files
    page = tmp / "scan.html"
    result = cli("evaluate", tmp / "scan.xyz", "--target", target, "--report", page, "--json")
    assert result.exit_code == 0, result.output
    html = page.read_text()
    assert json.loads(result.stdout)["report"] == str(page)
    assert 'id="scan-view"' in html and "<canvas" in html and "2,000" in html
    for external in ("<link", "src=", "url(http", "@import", "https://"):
        assert external not in html
    one_line_error(cli("evaluate", tmp / "scan.xyz", "--target", target, "--report", tmp / "scan.pdf"), "scan.pdf", "html")
