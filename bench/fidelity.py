"""Benchmark of shape fidelity (issues 10, 18): scan evaluation and folding prediction.

Part 1, distances: libigl's point_mesh_squared_distance (tree rebuilt per call, as
``point_distances`` uses it once) against one prebuilt libigl AABB tree queried repeatedly (what
ICP does), on the real face scan (face.obj, 51k faces, scaled to 200 mm): seconds per query and
their ratio, measured in this run.
Part 2, registration: the issue's hemisphere scan (20,000 points, N(0, 0.2 mm) along the normal,
0.3 rad about (0.3, 1, 0.2), shifted (5, -3, 2) mm): reported mean against the true one, tilt
error, CPU seconds; the baseline in the same run is one robust ICP from the principal-axes start
alone. Then every example and face.obj at 200 mm, 5000 points, noise 0.05/0.2/0.5 mm, a 30 %
hole and 2 % outliers: how many reported means are within 5 % and how many poses fit at least as
well as the truth, and the CPU seconds per registration.
Part 3, prediction: the paper's four models at the paper's face counts, flattened for PLA (0.14),
then predicted with PLA and with PolyTerra (0.04): mean / max corner distance, open linkages,
LM iterations and seconds, and the largest exit-point mismatch left at the target pose by the
layout's shear (beyond the slot clearance), which bounds what PLA can reach. Then the simulated
prints (default samples) of each PLA layout: the chance that every connector closes, the
deviation bands, and their CPU seconds against the nominal prediction's.

Part 4, closing (issue 24): every example shape at the job's default edge, the mask at the demo's
241 faces and face.obj at 200 mm / 250 faces, on every preset whose material shrinks enough. For
each: the old default (the paper's flattening, margin 0, heated at the 75 C it is designed for)
against the new one (the same flattening heated at the profile's heat temperature, then the
closing design of flatten/closing.py): cut edges and the chance that every connector closes, side
by side, with whether the new layout is valid (within the rate, no overlaps, connected, congruent)
and the closing's CPU seconds. Presets that design and predict alike (same rates, spreads,
process and XY tolerance: the PLA printers and x1-bamboo) are computed once and listed under
each name. Then, where the closing design had to add margins, a single global margin instead:
the flattening for the rate less m (m = 0.01, 0.02, ...) heated alike, its cuts and chance.

CPU times (time.process_time) are printed: the machine is shared, so wall times mislead.

Run: .venv/bin/python bench/fidelity.py [--closing]   (--closing: part 4 only)
"""

from __future__ import annotations

import sys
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

    from freeshell_fab.fidelity.evaluate import register, rotation_angle_deg

    P = np.asarray(trimesh.sample.sample_surface(trimesh.Trimesh(V, F, process=False), 20000, seed=1)[0])
    R, t = _rotation([1.0, 2.0, -0.5], 120.0), np.array([40.0, -25.0, 10.0])
    scan = P @ R.T + t + np.random.default_rng(2).normal(scale=0.1, size=P.shape)
    start = time.process_time()
    reg = register(scan, V, F)
    seconds = time.process_time() - start
    error_deg = rotation_angle_deg(reg.rotation @ R)
    print(f"face.obj, 20000 noisy points (0.1 mm): rotation error {error_deg:.4f} deg, "
          f"translation error {np.linalg.norm(reg.translation + R.T @ t):.4f} mm, {seconds:.1f} s CPU, "
          f"{reg.starts} starts, {reg.iterations} final ICP iterations")


def issue_scan() -> None:
    """The issue's hemisphere scan: the registration against the baseline of one ICP run."""
    import igl
    import trimesh
    from scipy.spatial.transform import Rotation

    from freeshell_fab.examples import make_example
    from freeshell_fab.fidelity import evaluate as E

    V, F = make_example("hemisphere")
    mesh = trimesh.Trimesh(V, F, process=False)
    P, face = trimesh.sample.sample_surface(mesh, 20000, seed=0)
    Q = P + np.random.default_rng(0).normal(0.0, 0.2, len(P))[:, None] * mesh.face_normals[face]
    true = E.point_distances(Q, V, F).mean()
    R = Rotation.from_rotvec(0.3 * np.array([0.3, 1.0, 0.2]) / np.linalg.norm([0.3, 1.0, 0.2])).as_matrix()
    scan = Q @ R.T + [5.0, -3.0, 2.0]

    def baseline(points):
        tree = igl.AABB()
        tree.init(V, F)
        t_mean, t_cov = E.surface_moments(V, F)
        S, T = E._proper_axes(np.linalg.eigh(np.cov(points.T))[1]), E._proper_axes(np.linalg.eigh(t_cov)[1])
        R0 = T @ S.T
        start = E.Registration(rotation=R0, translation=t_mean - R0 @ points.mean(axis=0))
        return E._icp(points, lambda Y: tree.squared_distance(V, F, np.ascontiguousarray(Y)),
                      igl.per_face_normals(V, F, np.array([0.0, 0.0, 1.0])), start, False, 100)

    print(f"issue scan: 20000 points, true mean {true:.4f} mm")
    for name, method in (("one ICP run (baseline)", baseline), ("register", lambda points: E.register(points, V, F))):
        start = time.process_time()
        reg = method(scan)
        seconds = time.process_time() - start
        mean = E.point_distances(reg.apply(scan), V, F).mean()
        tilt = np.degrees(np.arccos(np.clip((reg.rotation @ R @ [0, 0, 1.0])[2], -1, 1)))
        print(f"  {name:<24} mean {mean:.4f} mm ({(mean / true - 1) * 100:+.1f} %), tilt {tilt:.3f} deg, {seconds:.2f} s CPU")


def registration_matrix() -> None:
    """Every example and face.obj at 200 mm: 5000 points, three noises, hole and outliers."""
    import igl
    import trimesh
    from scipy.spatial.transform import Rotation

    from freeshell_fab.examples import EXAMPLES, make_example
    from freeshell_fab.fidelity.evaluate import Registration, point_distances, register, trimmed_rms
    from freeshell_fab.mesh import MeshOptions, prepare_mesh

    shapes = {name: make_example(name) for name in EXAMPLES}
    face = prepare_mesh(MESHES / "face.obj", MeshOptions(size_mm=200))
    shapes["face"] = (face.vertices, face.faces)
    within, best, total, seconds, seed = 0, 0, 0, 0.0, 0
    for V, F in shapes.values():
        for noise in (0.05, 0.2, 0.5):
            seed += 1
            rng = np.random.default_rng(seed)
            mesh = trimesh.Trimesh(V, F, process=False)
            P, fi = trimesh.sample.sample_surface(mesh, 5000, seed=seed)
            Q = P + rng.normal(0, noise, len(P))[:, None] * mesh.face_normals[fi]
            N = mesh.face_normals[fi]
            keep = np.argsort(np.linalg.norm(P - P[rng.integers(len(P))], axis=1))[int(0.3 * len(P)):]
            Q, N = Q[keep], N[keep]
            k = rng.choice(len(Q), int(0.02 * len(Q)), replace=False)
            Q[k] += (rng.uniform(2, 10, len(k)) * rng.choice([-1, 1], len(k)))[:, None] * N[k]
            R, t = Rotation.random(random_state=seed).as_matrix(), rng.normal(0, 50, 3)
            scan = Q @ R.T + t
            start = time.process_time()
            reg = register(scan, V, F, seed=seed)
            seconds += time.process_time() - start
            true = point_distances(Q, V, F).mean()
            within += abs(point_distances(reg.apply(scan), V, F).mean() / true - 1) <= 0.05
            at_truth = trimmed_rms(igl.point_mesh_squared_distance(Registration(rotation=R.T, translation=-R.T @ t).apply(scan), V, F)[0])
            best += reg.rms_mm <= at_truth * 1.005
            total += 1
    print(f"{total} partial scans with outliers: mean within 5 % in {within}, a pose at least as good as the "
          f"truth in {best}; {seconds / total:.2f} s CPU per registration")


def prediction() -> None:
    from freeshell_fab.examples import PAPER_FACES, make_example
    from freeshell_fab.fidelity.predict import predict_layout
    from freeshell_fab.flatten import flatten
    from freeshell_fab.mesh import remesh
    from freeshell_fab.profiles import resolve_profile

    pla, weak = resolve_profile("x1-pla"), resolve_profile("x1-polyterra")
    from freeshell_fab.fidelity.predict import build_terms

    print(f"{'model':<12}{'faces':>6}{'kept':>6}{'shear mm':>9}  {'PLA mean/max mm':>18}{'open':>5}{'it':>5}{'s':>6}  {'PolyTerra mean/max mm':>22}{'open':>5}{'it':>5}{'s':>6}")
    for name, faces in PAPER_FACES.items():
        V, F = make_example(name)
        V, F = remesh(V, F, faces=faces)
        layout = flatten(V, F, shrink_rate=pla.shrink_rate(), cutting_rate=pla.process.cutting_rate)
        terms = build_terms(layout, pla.shrink_rate(), pla.process)[0]
        shear = np.linalg.norm(terms.spring_p[:, 0] - terms.spring_p[:, 1], axis=1).max()
        row = f"{name:<12}{len(F):>6}{layout.metrics['retained']:>6}{shear:>9.3f}  "
        for profile in (pla, weak):
            start = time.perf_counter()
            m = predict_layout(layout, profile).metrics
            seconds = time.perf_counter() - start
            row += f"{m.mean_mm:>9.3f} / {m.max_mm:<6.3f}{m.open:>5}{m.iterations:>5}{seconds:>6.1f}  " + ("    " if profile is pla else "")
        print(row)


def simulated_prints() -> None:
    """predict_tolerances on the paper's models flattened for PLA: its cost against the nominal."""
    from freeshell_fab.examples import PAPER_FACES, make_example
    from freeshell_fab.fidelity.predict import predict_layout
    from freeshell_fab.fidelity.tolerances import DEFAULT_SAMPLES, predict_tolerances
    from freeshell_fab.flatten import flatten
    from freeshell_fab.mesh import remesh
    from freeshell_fab.profiles import resolve_profile

    pla = resolve_profile("x1-pla")
    print(f"{DEFAULT_SAMPLES} simulated prints with PLA (spread {pla.material.shrink_spread_at(75):g}, "
          f"XY {pla.printer.xy_tolerance_mm:g} mm, bath {pla.heat_temperature_c():g} +-{pla.process.bath_tolerance_c:g} C):")
    for name, faces in PAPER_FACES.items():
        V, F = remesh(*make_example(name), faces=faces)
        layout = flatten(V, F, shrink_rate=pla.shrink_rate(), cutting_rate=pla.process.cutting_rate)
        start = time.process_time()
        predict_layout(layout, pla)
        nominal = time.process_time() - start
        start = time.process_time()
        m = predict_tolerances(layout, pla).metrics
        seconds = time.process_time() - start
        print(f"  {name:<12}{len(F):>5} faces: every connector closes in {m.all_close_probability:6.1%}, "
              f"{m.expected_open:4.1f} open, mean {m.mean_mm.expected_mm:.3f} ({m.mean_mm.low_mm:.3f}-{m.mean_mm.high_mm:.3f}) mm, "
              f"max {m.max_mm.expected_mm:.3f} ({m.max_mm.low_mm:.3f}-{m.max_mm.high_mm:.3f}) mm; "
              f"{seconds:.1f} s CPU, {seconds / max(nominal, 1e-9):.1f}x the nominal prediction")


#: The presets of issue 24: every one whose material shrinks enough (not PolyTerra).
CLOSING_PRESETS = ("x1-pla", "mk4-pla", "mk3s-pla", "ender3-pla", "cr10-s5-pla", "x1-bamboo", "x1-polylite",
                   "x1-tinmorry", "x1-esun", "x1-sanlv")


def _closing_meshes(folder: Path, profile):
    """The models of part 4 as the job prepares them for ``profile``: {name: PreparedMesh}."""
    from freeshell_fab.examples import make_example
    from freeshell_fab.mesh import MeshOptions, prepare_mesh, save_mesh
    from freeshell_fab.pipeline import prepare_target  # every command's mesh stage: an edge whose tiles can join

    meshes = {}
    for name in ("hemisphere", "hyperboloid", "car", "mask"):
        path = folder / f"{name}.obj"
        if not path.exists():
            save_mesh(path, *make_example(name))
        meshes[name] = prepare_target(path, MeshOptions(), profile).prepared
    meshes["mask 241 (demo)"] = prepare_mesh(folder / "mask.obj", MeshOptions(faces=241))
    meshes["face 200 mm"] = prepare_mesh(MESHES / "face.obj", MeshOptions(size_mm=200, faces=250))
    return meshes


def closing() -> None:
    """Part 4: the old default (margin 0, heated at 75 C) against the new one, per model and preset."""
    import tempfile

    from freeshell_fab.fidelity.predict import connector_needs
    from freeshell_fab.fidelity.tolerances import close_probabilities
    from freeshell_fab.flatten import flatten_mesh
    from freeshell_fab.flatten.closing import close_layout
    from freeshell_fab.profiles import resolve_profile

    def chance(layout, profile) -> float:
        return close_probabilities(*connector_needs(layout, profile.process), profile)[1]

    def valid(layout) -> str:
        m = layout.metrics
        ok = (m["connected"] and not m["overlapping_pairs"] and not m["shrink_violations"] and m["required_shrink_min"] >= 0
              and m["max_congruence_error_mm"] < 1e-9)
        return "valid" if ok else "INVALID"

    print("closing: cut edges and the chance that every connector closes, old default (margin 0, heated at the "
          "design bath) -> new (heated at the heat bath, margins per linkage)")
    print(f"{'model':<16}{'preset':<13}{'faces':>6}  {'old cuts':>8} {'old P':>7}  {'P heated':>8}  {'new cuts':>8} {'new P':>7}  "
          f"{'heat':>6} {'margins':>7} {'cuts +%':>7}  {'layout':<8}{'CPU s':>6}")
    done, weak = {}, []
    with tempfile.TemporaryDirectory() as folder:
        for preset in CLOSING_PRESETS:
            profile = resolve_profile(preset)
            key = (tuple(profile.material.shrink_rate.items()), tuple(profile.material.shrink_spread.items()), profile.process,
                   profile.printer.xy_tolerance_mm)
            if key not in done:
                rows = []
                for name, prepared in _closing_meshes(Path(folder), profile).items():
                    old = flatten_mesh(prepared, profile, shrink_rate=profile.shrink_rate())  # the paper's, margin 0
                    start = time.process_time()
                    new = close_layout(old, profile)
                    seconds = time.process_time() - start
                    rows.append((name, prepared, old, new, seconds))
                done[key] = (preset, rows)
            first, rows = done[key]
            for name, prepared, old, new, seconds in rows:
                c = new.metrics["closing"]
                old_cuts, new_cuts = old.metrics["cut"], new.metrics["cut"]
                more = f"{100 * (new_cuts - old_cuts) / old_cuts:+.0f}" if old_cuts else ("+0" if new_cuts == 0 else "+inf")
                print(f"{name:<16}{preset:<13}{len(prepared.faces):>6}  {old_cuts:>8} "
                      f"{chance(old, profile.heated_at(profile.process.bath_temperature_c)):>7.1%}  "
                      f"{c['probability_heated']:>8.1%}  {new_cuts:>8} "
                      f"{chance(new, profile):>7.1%}  {c['heat_temperature_c']:>4g} C {c['tightened']:>7} {more:>7}  "
                      f"{valid(new):<8}{seconds:>6.1f}" + ("" if first == preset else f"  (as {first})"))
                if c["tightened"] and first == preset:
                    weak.append((name, preset, prepared, old, new))
    print("a single global margin instead, where the closing design added margins: flattened for the rate less m, "
          "heated at the heat bath (first m reaching 95 %)")
    for name, preset, prepared, _old, new in weak:
        profile = resolve_profile(preset)
        row = f"  {name:<16}{preset:<13} margins per linkage: {new.metrics['cut']:>3} cuts {chance(new, profile):6.1%};  global:"
        for margin in (0.01, 0.02, 0.03, 0.04):
            layout = flatten_mesh(prepared, profile, shrink_rate=profile.shrink_rate() - margin)
            p = chance(layout, profile)
            row += f" m {margin:.2f}: {layout.metrics['cut']:>3} cuts {p:6.1%} {valid(layout)};"
            if p >= 0.95:
                break
        print(row)


def main() -> None:
    import trimesh
    from machine import cpu_model, load_average

    print(f"CPU {cpu_model()}; load average {load_average()}")
    if "--closing" in sys.argv:
        closing()
        return
    mesh = trimesh.load(MESHES / "face.obj", force="mesh", process=False)
    V = np.asarray(mesh.vertices, dtype=float)
    V = (V - V.mean(axis=0)) * (200.0 / np.ptp(V, axis=0).max())
    F = np.asarray(mesh.faces, dtype=np.int64)
    P = np.asarray(trimesh.sample.sample_surface(trimesh.Trimesh(V, F, process=False), 5000, seed=0)[0]) + 0.5
    distances(V, F, P)
    registration(V, F)
    issue_scan()
    registration_matrix()
    prediction()
    simulated_prints()
    closing()


if __name__ == "__main__":
    main()
