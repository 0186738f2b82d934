"""Benchmark of the discrete flattening (issues 3 and 19).

Part 1: the fast path against the reference in the same run: one energy-and-gradient evaluation
of :class:`~freeshell_fab.flatten.fused.FusedEnergy` (its compiled loops, and its numpy form)
against the reference terms of :mod:`~freeshell_fab.flatten.energies` (the same numbers to
1e-10), on each paper model's
contraction terms (free corners) and polish terms (centroid window, bevel clearance), at its
flattened layout. Median of REPEATS timings of a batch of calls, CPU time.
Part 2: the paper's four models at the paper's face counts; the flattening's own ``seconds``
(no start-up, no file I/O), median of REPEATS runs, wall and CPU, against the paper's Table 1
and the goals of issue 19 (set on a 2-core 2.0 GHz Xeon).
Part 3: cost growth on the hemisphere grown to about 250, 1k, 4k and 16k faces at the paper's
12 mm edges (larger domes, the same tiles), as ratios to the 250-face row of the same run.
Part 4: what scipy's L-BFGS-B costs on its own in each paper model's flattening: its solves'
sizes and evaluation counts, times its CPU per evaluation at each size measured on a quadratic
whose evaluation is nearly free (one BLAS thread), against the model's flattening CPU time of
part 2: the floor no faster energy can go below while the solver is scipy's.
Every row says whether its layout meets the acceptance (shrink in [0, rate], no overlapping
tiles, connected, congruent).

On a shared, loaded machine the CPU time (one BLAS thread) is closer to what an idle core would
take than the wall time: both are printed, with the load average and the CPU model.

Run: .venv/bin/python bench/flatten.py [--quick]   (--quick: one run per model, growth to 4k)
"""

from __future__ import annotations

import statistics
import sys
import time

from machine import cpu_model, load_average

PAPER_SECONDS = {"hemisphere": 64.05, "hyperboloid": 17.02, "car": 36.24, "mask": 49.36}
#: issue 19's goals (s), >= 200x Table 1 on a 2-core 2.0 GHz Xeon
GOAL_SECONDS = {"hemisphere": 0.32, "hyperboloid": 0.085, "car": 0.18, "mask": 0.25}
GROWTH_FACES = [250, 1000, 4000, 16000]
GROWTH_GOAL_S = 15.0
REPEATS = 5


def _hemisphere(faces: int):
    """The hemisphere example grown to about ``faces`` faces at the paper's edge length (its 147
    faces at 80 mm are 12 mm edges): a dome of 80 sqrt(faces / 147) mm. Remeshing the 80 mm
    hemisphere itself to 16k faces gives 1.2 mm tiles, thinner across than they are thick: no
    connector within 14 % can join them (7184 joinable groups), so that is no printable job."""
    import numpy as np

    from freeshell_fab.examples import PAPER_FACES, make_example
    from freeshell_fab.mesh import remesh

    V, F = make_example("hemisphere")
    return remesh(V * np.sqrt(faces / PAPER_FACES["hemisphere"]), F, faces=faces)


def _valid(layout, rate: float) -> bool:
    """The acceptance, measured afresh from the layout's arrays."""
    from freeshell_fab.flatten.metrics import overlapping_pairs, required_shrink
    from freeshell_fab.flatten.rigid import congruence_error
    from freeshell_fab.flatten.tiles import build_tile_graph
    from freeshell_fab.tilegraph import is_connected

    V, F, X = layout.vertex_array(), layout.face_array(), layout.tile_array()
    graph = build_tile_graph(V, F)
    _, _, retained = layout.linkage_arrays()
    shrink = required_shrink(X, graph)[retained]
    return bool(shrink.size == 0 or (shrink.min() >= 0.0 and shrink.max() <= rate + 1e-12)) and len(overlapping_pairs(X)) == 0 \
        and is_connected(len(F), graph.link_faces[retained]) and float(congruence_error(X, graph.canonical).max()) <= 1e-6


def _row(name: str, faces: int, layout, valid: bool, extra: str = "") -> None:
    m = layout.metrics
    print(f"{name:<12}{faces:>7}{extra}  cut {m['cut']:>5}  overlaps {m['overlapping_pairs']:>3}  beyond rate {m['shrink_violations']:>3}  "
          f"shrink max {m['required_shrink_max']:.4f}  {'valid' if valid else 'NOT VALID'}", flush=True)


def _evaluation_seconds(energy, x, calls: int) -> float:
    """Median CPU seconds of one call, over REPEATS batches of ``calls`` calls."""
    energy(x)
    batches = []
    for _ in range(REPEATS):
        start = time.process_time()
        for _ in range(calls):
            energy(x)
        batches.append((time.process_time() - start) / calls)
    return statistics.median(batches)


def _fast_path(name: str, V, F, layout, rate: float, tile_thickness_mm: float) -> float:
    """Part 1 for one model: prints reference, numpy and compiled microseconds; returns the smallest
    speed-up of the compiled loops over the reference."""
    import numpy as np

    from freeshell_fab.flatten.core import W_RIGID, contraction_terms
    from freeshell_fab.flatten.energies import CentroidDistance, EdgeClearance, Energy
    from freeshell_fab.flatten.fused import FusedEnergy
    from freeshell_fab.flatten.metrics import bevel_gap_mm
    from freeshell_fab.flatten.targets import bevel_flat_mm, linkage_gaps_mm
    from freeshell_fab.flatten.tiles import build_tile_graph

    graph = build_tile_graph(V, F)
    _, _, retained = layout.linkage_arrays()
    gap = linkage_gaps_mm(graph, layout.params["design_rate"], tile_thickness_mm)
    kept = np.flatnonzero(retained)
    x = layout.tile_array().ravel()
    cases = {
        "contraction": contraction_terms(graph, gap, retained, 2, rigid=False),
        "polish": Energy((contraction_terms(graph, gap, retained, 8, rigid=True),
                          CentroidDistance.window(graph, kept, 0.005, rate - 0.005, 100.0 * W_RIGID, min_flat_mm=bevel_flat_mm(graph, tile_thickness_mm)),
                          EdgeClearance.of(graph, kept, bevel_gap_mm(graph, tile_thickness_mm) + 0.02, 100.0 * W_RIGID))),
    }
    speedups = []
    for case, reference in cases.items():
        (e_ref, g_ref) = reference(x)
        row = []
        for compiled in (False, True):
            fused = FusedEnergy.of(reference, graph.n_tiles, compiled=compiled)
            e_fast, g_fast = fused(x)
            error = max(abs(e_fast - e_ref) / max(abs(e_ref), 1e-300), float(np.abs(g_fast - g_ref).max() / max(np.abs(g_ref).max(), 1e-300)))
            calls = max(20, int(4e5 / max(fused.a.size, 1)))  # the same terms in both forms
            row.append((_evaluation_seconds(fused, x, calls), error))
        t_ref = _evaluation_seconds(reference, x, calls)
        (t_numpy, error_numpy), (t_fast, error_fast) = row
        speedups.append(t_ref / t_fast)
        print(f"{name:<12}{len(F):>7}  {case:<12}{fused.a.size + fused.points.size:>8}{t_ref * 1e6:>13.1f}{t_numpy * 1e6:>10.1f}"
              f"{t_fast * 1e6:>13.1f}{t_ref / t_numpy:>9.1f}x{t_ref / t_fast:>11.1f}x{max(error_numpy, error_fast):>11.1e}", flush=True)
    return min(speedups)


def _solves(V, F, rate: float, thickness: float) -> list[tuple[int, int]]:
    """(unknowns, evaluations) of each L-BFGS-B solve of one flattening, seen through the
    solver's one call to scipy."""
    from freeshell_fab.flatten import core

    solves, minimize = [], core.minimize

    def counted(fun, x0, **options):
        result = minimize(fun, x0, **options)
        solves.append((len(x0), int(result.nfev)))
        return result

    core.minimize = counted
    try:
        core.flatten(V, F, shrink_rate=rate, tile_thickness_mm=thickness)
    finally:
        core.minimize = minimize
    return solves


def _lbfgsb_seconds_per_evaluation(n: int) -> float:
    """Median CPU seconds L-BFGS-B spends per evaluation on its own at ``n`` unknowns: 60
    iterations with the flattening's options on a diagonal quadratic (no tolerance stops it
    early), less the quadratic's own evaluations."""
    import numpy as np
    from scipy.optimize import minimize
    from threadpoolctl import threadpool_limits

    from freeshell_fab.flatten.core import LBFGS_OPTIONS

    scale = np.linspace(1.0, 1000.0, n)

    def quadratic(x):
        return 0.5 * float(np.dot(scale * x, x)), scale * x

    options = {**LBFGS_OPTIONS, "maxiter": 60, "gtol": 1e-30, "ftol": 1e-30}
    own = []
    with threadpool_limits(limits=1, user_api="blas"):
        for _ in range(REPEATS):
            start = time.process_time()
            result = minimize(quadratic, np.ones(n), jac=True, method="L-BFGS-B", options=options)
            solver = time.process_time() - start
            start = time.process_time()
            for _ in range(result.nfev):
                quadratic(result.x)
            own.append((solver - (time.process_time() - start)) / result.nfev)
    return statistics.median(own)


def main(quick: bool = False) -> None:
    import numpy as np
    import scipy

    from freeshell_fab.examples import PAPER_FACES, make_example
    from freeshell_fab.flatten import flatten
    from freeshell_fab.flatten.fused import COMPILED
    from freeshell_fab.mesh import remesh
    from freeshell_fab.profiles import resolve_profile

    if not COMPILED:
        sys.exit("bench/flatten.py: the compiled energy (freeshell_fab/flatten/_fused.c) is not built: "
                 "pip install -e . with a C compiler")
    profile = resolve_profile("x1-pla")
    rate, thickness = profile.shrink_rate(), profile.process.tile_thickness_mm
    repeats = 1 if quick else REPEATS
    print(f"freeshell-fab flatten benchmark: x1-pla shrink rate {rate:.3f}")
    print(f"CPU: {cpu_model()}; load average {load_average()}; numpy {np.__version__}, scipy {scipy.__version__}, one BLAS thread")
    # warm-up: imports, numpy/scipy first-call costs are start-up, not flattening
    V, F = make_example("hyperboloid")
    flatten(*remesh(V, F, faces=60), shrink_rate=rate)

    models = {name: remesh(*make_example(name), faces=faces) for name, faces in PAPER_FACES.items()}
    runs = {name: [flatten(V, F, shrink_rate=rate, tile_thickness_mm=thickness) for _ in range(repeats)] for name, (V, F) in models.items()}

    print("\n1. fast path (FusedEnergy, compiled loops) against the reference terms and FusedEnergy's numpy form, "
          "one energy + gradient evaluation, CPU time")
    print(f"{'model':<12}{'faces':>7}  {'terms':<12}{'entries':>8}{'reference us':>13}{'numpy us':>10}{'compiled us':>13}"
          f"{'numpy':>10}{'compiled':>12}{'max error':>11}")
    fast = min(_fast_path(name, V, F, runs[name][0], rate, thickness) for name, (V, F) in models.items())
    print(f"smallest speed-up of the fast path over the reference: {fast:.1f}x (goal >= 5x)")

    print(f"\n2. paper models at the paper's face counts (Table 1), median of {repeats}")
    print(f"{'model':<12}{'faces':>7}{'wall s':>9}{'cpu s':>8}{'goal s':>8}{'paper s':>9}{'speed-up wall/cpu':>19}")
    met = []
    for name, (_, F) in models.items():
        wall = statistics.median(run.metrics["seconds"] for run in runs[name])
        cpu = statistics.median(run.metrics["cpu_seconds"] for run in runs[name])
        layout = runs[name][0]
        met.append((name, wall <= GOAL_SECONDS[name], cpu <= GOAL_SECONDS[name]))
        _row(name, len(F), layout, _valid(layout, rate),
             f"{wall:>9.3f}{cpu:>8.3f}{GOAL_SECONDS[name]:>8.3f}{PAPER_SECONDS[name]:>9.2f}{PAPER_SECONDS[name] / wall:>10.0f}x /"
             f"{PAPER_SECONDS[name] / cpu:>5.0f}x")
    print("goals (set on a 2.0 GHz Xeon) met here: " + ", ".join(f"{name} {'yes' if w else 'no'} wall / {'yes' if c else 'no'} cpu"
                                                              for name, w, c in met))

    print("\n3. cost growth (hemisphere grown at 12 mm edges), ratio to the first row")
    print(f"{'model':<12}{'faces':>7}{'wall s':>9}{'cpu s':>8}{'x cpu':>8}{'x faces':>9}")
    base = None
    for target_faces in GROWTH_FACES[: 3 if quick else 4]:
        V, F = _hemisphere(target_faces)
        layout = flatten(V, F, shrink_rate=rate, tile_thickness_mm=thickness)
        m = layout.metrics
        base = base or (m["cpu_seconds"], len(F))
        _row("hemisphere", len(F), layout, _valid(layout, rate),
             f"{m['seconds']:>9.2f}{m['cpu_seconds']:>8.2f}{m['cpu_seconds'] / base[0]:>8.1f}{len(F) / base[1]:>9.1f}")
        if target_faces == 16000:
            print(f"16k faces: {m['seconds']:.1f} s wall, {m['cpu_seconds']:.1f} s cpu (goal <= {GROWTH_GOAL_S:g} s on the 2.0 GHz Xeon)")

    print("\n4. scipy's L-BFGS-B on its own: its CPU per evaluation at each solve's size times the solves' evaluations")
    print(f"{'model':<12}{'faces':>7}{'solves':>8}{'evaluations':>13}{'unknowns':>14}{'L-BFGS-B s':>12}{'of cpu s':>10}")
    per_evaluation: dict[int, float] = {}
    for name, (V, F) in models.items():
        solves = _solves(V, F, rate, thickness)
        for n, _ in solves:
            if n not in per_evaluation:
                per_evaluation[n] = _lbfgsb_seconds_per_evaluation(n)
        own = sum(evaluations * per_evaluation[n] for n, evaluations in solves)
        cpu = statistics.median(run.metrics["cpu_seconds"] for run in runs[name])
        sizes = f"{min(n for n, _ in solves)}-{max(n for n, _ in solves)}"
        print(f"{name:<12}{len(F):>7}{len(solves):>8}{sum(e for _, e in solves):>13}{sizes:>14}{own:>12.3f}{own / cpu:>9.0%}", flush=True)
    print(f"load average at the end {load_average()}")


if __name__ == "__main__":
    main(quick="--quick" in sys.argv)
