"""Registration reaches the best pose: synthetic scans of every example shape and of the real face
scan (prepared at 200 mm), with known noise along the normals (0.05, 0.2, 0.5 mm), seeded random
rigid motions, a 30 % hole and 2 % outliers, and the issue's own hemisphere scan through the CLI.

What is asserted, and why:

* the reported mean distance is within 5 % of the true one (the distances of the scan points to
  the target before the motion, outliers included);
* the registration's residual is no worse than the true pose's: the optimiser found the best pose;
* the pose is the true one within 0.05 degrees / 0.02 mm, or within 4 standard deviations of the
  Cramer-Rao bound where the scan does not fix it that well (noisy points on a nearly flat or
  nearly symmetric shell: e.g. 5000 points with 0.5 mm noise on the hemisphere fix its tilt to
  ~0.7 degrees, on the car its translation to ~0.1 mm), modulo the shape's own symmetries
  (a turn about the hemisphere's axis, the half-turns of the saddle, hyperboloid, collar and
  pipe), since a symmetric pose fits exactly as well.
"""

from __future__ import annotations

import json

import igl
import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from freeshell_fab.examples import EXAMPLES, make_example
from freeshell_fab.fidelity.evaluate import Registration, point_distances, register, rotation_angle_deg, trimmed_rms

POINTS = 3000
NOISES_MM = (0.05, 0.2, 0.5)
POSE_DEG, POSE_MM = 0.05, 0.02

# rigid symmetries of the examples (up to their triangulation): a turn about any angle, or
# half-turns, each (axis, a point on the axis)
TURN = {"hemisphere": ((0, 0, 1), (0, 0, 0))}
HALF_TURNS = {
    # z = (x^2 - y^2) / 2R: the same after half a turn about z, and about either diagonal (z -> -z, x <-> y)
    "saddle": [((0, 0, 1), (0, 0, 0)), ((1, 1, 0), (0, 0, 0)), ((1, -1, 0), (0, 0, 0))],
    "hyperboloid": [((0, 1, 0), (0, 0, 0))],
    "neck-brace": [((0, 1, 0), (0, 0, 27.5))],
    "pipe": [((1, 0, 0), (0, 0, 70))],
}


@pytest.fixture(scope="module")
def examples() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    return {name: make_example(name) for name in EXAMPLES}


@pytest.fixture(scope="module")
def face_scan(shared_meshes) -> tuple[np.ndarray, np.ndarray]:
    from freeshell_fab.mesh import MeshOptions, prepare_mesh

    face = prepare_mesh(shared_meshes / "face.obj", MeshOptions(size_mm=200))
    return face.vertices, face.faces


@pytest.fixture()
def target(request, name) -> tuple[np.ndarray, np.ndarray]:
    """(V, F) of the test's ``name``: an example, or the face scan at 200 mm, which alone needs the
    shared meshes (so only its cases skip without them)."""
    return request.getfixturevalue("face_scan") if name == "face" else request.getfixturevalue("examples")[name]


def synthetic_scan(V, F, noise_mm: float, seed: int, n: int = POINTS, hole: bool = True, outliers: bool = True):
    """Points on (V, F) moved along their face normal by N(0, noise); with ``hole`` the 30 % of them
    nearest the target's centroid removed (an occluded patch), with ``outliers`` 2 % pushed 2-10 mm
    off the surface; then a seeded random rigid motion. Returns (unmoved points, scan, R, t)."""
    rng = np.random.default_rng(seed)
    mesh = trimesh.Trimesh(V, F, process=False)
    P, face = trimesh.sample.sample_surface(mesh, n, seed=seed)
    N = mesh.face_normals[face]
    Q = P + rng.normal(0.0, noise_mm, n)[:, None] * N
    keep = np.ones(n, dtype=bool)
    if hole:
        keep[np.argsort(np.linalg.norm(P - P[np.argmin(np.linalg.norm(P - V.mean(axis=0), axis=1))], axis=1))[: int(0.3 * n)]] = False
    Q, N = Q[keep], N[keep]
    if outliers:
        k = rng.choice(len(Q), int(0.02 * len(Q)), replace=False)
        Q[k] += (rng.uniform(2.0, 10.0, len(k)) * rng.choice([-1.0, 1.0], len(k)))[:, None] * N[k]
    R = Rotation.random(random_state=seed).as_matrix()
    t = rng.normal(0.0, 50.0, 3)
    return Q, Q @ R.T + t, R, t


def cramer_rao(Q: np.ndarray, V, F, noise_mm: float) -> tuple[float, float]:
    """Standard deviations (degrees, mm) of the best possible pose estimate from points Q with
    normal noise ``noise_mm``: the inverse Fisher information of point-to-plane residuals, its
    largest rotation and translation eigenvalues. A motion only the boundary fixes (a pipe slid
    along its axis) has no point-to-plane information: its bound is then unbounded."""
    _, face, _ = igl.point_mesh_squared_distance(Q, V, F)
    N = igl.per_face_normals(V, F, np.array([0.0, 0.0, 1.0]))[face]
    A = np.hstack([np.cross(Q - Q.mean(axis=0), N), N])
    information = A.T @ A
    covariance = np.linalg.inv(information + 1e-12 * np.trace(information) * np.eye(6)) * noise_mm**2
    return (float(np.degrees(np.sqrt(np.linalg.eigvalsh(covariance[:3, :3]).max()))),
            float(np.sqrt(np.linalg.eigvalsh(covariance[3:, 3:]).max())))


def pose_error(name: str, R: np.ndarray, t: np.ndarray, V: np.ndarray) -> tuple[float, float]:
    """(degrees, mm) by which the composed motion x -> R x + t (registration after the scan's
    motion: the identity if exact) differs from the nearest symmetry of the shape, measured as
    the rotation angle and the displacement of the shape's centroid."""
    centroid = V.mean(axis=0)
    if name in TURN:  # any turn about the axis: only the tilt of the axis and its shift count
        axis, point = (np.asarray(v, float) for v in TURN[name])
        on_axis = point + axis * ((centroid - point) @ axis)
        return (float(np.degrees(np.arccos(np.clip((R @ axis) @ axis, -1.0, 1.0)))),
                float(np.linalg.norm(R @ on_axis + t - on_axis)))
    symmetries = [(np.eye(3), np.zeros(3))]
    for axis, point in HALF_TURNS.get(name, []):
        axis, point = np.asarray(axis, float) / np.linalg.norm(axis), np.asarray(point, float)
        S = 2.0 * np.outer(axis, axis) - np.eye(3)
        symmetries.append((S, point - S @ point))
    errors = [(rotation_angle_deg(R @ S.T), float(np.linalg.norm(R @ centroid + t - (S @ centroid + s)))) for S, s in symmetries]
    return min(errors, key=lambda e: e[0] / POSE_DEG + e[1] / POSE_MM)


CASES = [(name, noise) for name in (*EXAMPLES, "face") for noise in NOISES_MM]


@pytest.mark.parametrize("name, noise_mm", CASES, ids=[f"{n}-{s}" for n, s in CASES])
def test_a_partial_noisy_scan_registers_to_the_best_pose(target, name, noise_mm):
    V, F = target
    seed = CASES.index((name, noise_mm)) + 1
    Q, scan, R, t = synthetic_scan(V, F, noise_mm, seed)
    reg = register(scan, V, F, seed=seed)
    true_mean = point_distances(Q, V, F).mean()
    reported = point_distances(reg.apply(scan), V, F).mean()
    assert reported == pytest.approx(true_mean, rel=0.05)
    truth = Registration(rotation=R.T, translation=-R.T @ t)
    at_truth = trimmed_rms(igl.point_mesh_squared_distance(truth.apply(scan), V, F)[0])
    assert reg.rms_mm <= at_truth * 1.005, f"a worse pose than the truth: {reg.rms_mm:.4f} > {at_truth:.4f} mm"
    angle, shift = pose_error(name, reg.rotation @ R, reg.rotation @ t + reg.translation, V)
    bound_deg, bound_mm = cramer_rao(Q, V, F, noise_mm)
    assert angle <= max(POSE_DEG, 4 * bound_deg) and shift <= max(POSE_MM, 4 * bound_mm), (angle, shift, bound_deg, bound_mm)


@pytest.mark.parametrize("name", ["car", "mask", "wrist-brace", "face"])
def test_a_clean_scan_of_an_asymmetric_shell_gives_the_pose_within_0_05_deg_and_0_02_mm(target, name):
    V, F = target
    Q, scan, R, t = synthetic_scan(V, F, 0.05, seed=100 + len(name), hole=False, outliers=False)
    reg = register(scan, V, F)
    angle, shift = pose_error(name, reg.rotation @ R, reg.rotation @ t + reg.translation, V)
    assert angle <= POSE_DEG and shift <= POSE_MM
    assert reg.ambiguity is None


def test_a_symmetric_shell_warns_that_two_poses_fit_equally(examples):
    V, F = examples["saddle"]  # z = (x^2 - y^2) / 2R is the same turned half a turn about z
    _, scan, _, _ = synthetic_scan(V, F, 0.05, seed=7, hole=False, outliers=False)
    reg = register(scan, V, F)
    assert reg.ambiguity is not None and reg.ambiguity.angle_deg == pytest.approx(180.0, abs=1.0)
    assert "fit equally well" in reg.warning


def test_the_issue_hemisphere_scan_through_the_cli(cli, tmp_path):
    """The issue's reproduction: the example hemisphere, 20,000 points, N(0, 0.2 mm) along the
    normal, turned 0.3 rad about (0.3, 1, 0.2), shifted (5, -3, 2) mm: true mean 0.159 mm; the
    old tool reported 0.288 (it compared with the target remeshed to 12 mm edges, whose chords
    lie up to 0.46 mm inside the sphere, and stopped in a tilted pose)."""
    target = tmp_path / "hemisphere.obj"
    assert cli("example", "hemisphere", "-o", target).exit_code == 0
    mesh = trimesh.load(target, process=False)
    P, face = trimesh.sample.sample_surface(mesh, 20000, seed=0)
    Q = P + np.random.default_rng(0).normal(0.0, 0.2, len(P))[:, None] * mesh.face_normals[face]
    true = point_distances(Q, np.asarray(mesh.vertices), np.asarray(mesh.faces))
    assert true.mean() == pytest.approx(0.159, abs=0.001)
    axis = np.array([0.3, 1.0, 0.2]) / np.linalg.norm([0.3, 1.0, 0.2])
    R = Rotation.from_rotvec(0.3 * axis).as_matrix()
    trimesh.PointCloud(Q @ R.T + [5.0, -3.0, 2.0]).export(tmp_path / "scan.ply")
    result = cli("evaluate", tmp_path / "scan.ply", "--target", target, "--align", "--json")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["mean_mm"] == pytest.approx(true.mean(), rel=0.05)
    assert summary["max_mm"] == pytest.approx(true.max(), rel=0.05)
    assert summary["target_faces"] == len(mesh.faces)  # the hemisphere as given, not remeshed
    # the registration undoes the motion up to a turn about the cap's axis; only the rim fixes the
    # tilt, to ~0.14 degrees (one standard deviation) with this noise
    composed = np.asarray(summary["rotation"]) @ R
    assert np.degrees(np.arccos(np.clip((composed @ [0, 0, 1.0])[2], -1, 1))) < 0.5
