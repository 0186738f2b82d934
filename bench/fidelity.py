"""Benchmark of shape fidelity (issue 10): scan evaluation and folding prediction.

Part 1, distances: libigl's point_mesh_squared_distance (tree rebuilt per call, as
``point_distances`` uses it once) against one prebuilt libigl AABB tree queried repeatedly (what
ICP does), on the real face scan (face.obj, 51k faces, scaled to 200 mm): seconds per query and
their ratio, measured in this run.
Part 2, registration: face.obj sampled (20k points, 0.1 mm noise), moved by a known rigid motion,
registered back: rotation / translation error and seconds.
Part 3, prediction: the paper's four models at the paper's face counts, flattened for PLA (0.14),
then predicted with PLA and with PolyTerra (0.04): mean / max corner distance, open linkages,
LM iterations and seconds, and the largest exit-point mismatch left at the target pose by the
layout's shear (beyond the slot clearance), which bounds what PLA can reach.

Run: .venv/bin/python bench/fidelity.py
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

MESHES = Path(__file__).resolve().parent.parent.parent / "shared" / "meshes"


def _rotation(axis, degrees: float) -> np.ndarray:
    import trimesh

    axis = np.asarray(axis, dtype=float)
    return trimesh.transformations.rotation_matrix(np.radians(degrees), axis / np.linalg.norm(axis))[:3, :3]


def distances(V: np.ndarray, F: np.ndarray, P: np.ndarray, repeats: int = 5) -> None:
    import igl

    start = time.perf_counter()
    for _ in range(repeats):
        fresh = igl.point_mesh_squared_distance(P, V, F)[0]
    per_call = (time.perf_counter() - start) / repeats
    tree = igl.AABB()
    tree.init(V, F)
    start = time.perf_counter()
    for _ in range(repeats):
        reused = tree.squared_distance(V, F, P)[0]
    per_query = (time.perf_counter() - start) / repeats
    assert np.allclose(fresh, reused)
    print(f"{len(P)} points to {len(F)} faces: point_mesh_squared_distance {per_call * 1e3:.1f} ms, "
          f"prebuilt AABB {per_query * 1e3:.1f} ms, ratio {per_call / per_query:.1f}x")


def registration(V: np.ndarray, F: np.ndarray) -> None:
    import trimesh

    from freeshell_fab.fidelity.evaluate import register

    P = np.asarray(trimesh.sample.sample_surface(trimesh.Trimesh(V, F, process=False), 20000, seed=1)[0])
    R, t = _rotation([1.0, 2.0, -0.5], 120.0), np.array([40.0, -25.0, 10.0])
    scan = P @ R.T + t + np.random.default_rng(2).normal(scale=0.1, size=P.shape)
    start = time.perf_counter()
    reg = register(scan, V, F)
    seconds = time.perf_counter() - start
    error_deg = np.degrees(np.arccos(np.clip((np.trace(reg.rotation @ R) - 1) / 2, -1, 1)))
    print(f"registration of 20000 noisy points (0.1 mm): rotation error {error_deg:.3f} deg, "
          f"translation error {np.linalg.norm(reg.translation + R.T @ t):.3f} mm, {seconds:.1f} s, "
          f"{reg.iterations} ICP iterations")


def prediction() -> None:
    from freeshell_fab.examples import PAPER_FACES, make_example
    from freeshell_fab.flatten import flatten
    from freeshell_fab.mesh import remesh
    from freeshell_fab.fidelity.predict import predict_layout
    from freeshell_fab.profiles import resolve_profile

    pla, weak = resolve_profile("x1-pla"), resolve_profile("x1-polyterra")
    from freeshell_fab.fidelity.predict import _build_terms

    print(f"{'model':<12}{'faces':>6}{'kept':>6}{'shear mm':>9}  {'PLA mean/max mm':>18}{'open':>5}{'it':>5}{'s':>6}  {'PolyTerra mean/max mm':>22}{'open':>5}{'it':>5}{'s':>6}")
    for name, faces in PAPER_FACES.items():
        V, F = make_example(name)
        V, F = remesh(V, F, faces=faces)
        layout = flatten(V, F, shrink_rate=pla.shrink_rate(), cutting_rate=pla.process.cutting_rate)
        terms = _build_terms(layout, pla.shrink_rate(), pla.process)[0]
        shear = np.linalg.norm(terms.spring_p[:, 0] - terms.spring_p[:, 1], axis=1).max()
        row = f"{name:<12}{len(F):>6}{layout.metrics['retained']:>6}{shear:>9.3f}  "
        for profile in (pla, weak):
            start = time.perf_counter()
            m = predict_layout(layout, profile).metrics
            seconds = time.perf_counter() - start
            row += f"{m.mean_mm:>9.3f} / {m.max_mm:<6.3f}{m.open:>5}{m.iterations:>5}{seconds:>6.1f}  " + ("    " if profile is pla else "")
        print(row)


def main() -> None:
    import trimesh

    print(f"load average {' / '.join(f'{v:.1f}' for v in os.getloadavg())} on {os.cpu_count()} cores")
    mesh = trimesh.load(MESHES / "face.obj", force="mesh", process=False)
    V = np.asarray(mesh.vertices, dtype=float)
    V = (V - V.mean(axis=0)) * (200.0 / np.ptp(V, axis=0).max())
    F = np.asarray(mesh.faces, dtype=np.int64)
    P = np.asarray(trimesh.sample.sample_surface(trimesh.Trimesh(V, F, process=False), 5000, seed=0)[0]) + 0.5
    distances(V, F, P)
    registration(V, F)
    prediction()


if __name__ == "__main__":
    main()
