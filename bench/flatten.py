"""Benchmark of the discrete flattening (issue 3).

Part 1: the paper's four models at the paper's face counts; solver seconds (the layout's own
``seconds``: flattening wall time without start-up and file I/O, the run of median CPU time of
five) against the paper's Table 1.
Both the wall time and the process CPU time are printed: on a shared, overloaded machine the CPU
time (one BLAS thread) is what an idle core would take; the speed-up is given for both.
Part 2: cost growth on the hemisphere grown to about 250, 1k, 4k and 16k faces at the paper's
12 mm edges (larger domes, the same tiles), as ratios to the 250-face run measured in the same run.

Run: .venv/bin/python bench/flatten.py [--quick]   (--quick stops the growth at 4k faces)
"""

from __future__ import annotations

import os
import sys
import time


PAPER_SECONDS = {"hemisphere": 64.05, "hyperboloid": 17.02, "car": 36.24, "mask": 49.36}
GROWTH_FACES = [250, 1000, 4000, 16000]
REPEATS = 5


def _load_average() -> str:
    try:
        return " / ".join(f"{v:.1f}" for v in os.getloadavg()) + f" on {os.cpu_count()} cores"
    except OSError:
        return "unknown"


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


def _row(name: str, faces: int, layout, extra: str = "") -> None:
    m = layout.metrics
    print(f"{name:<12}{faces:>7}{m['seconds']:>10.3f}{extra}  cut {m['cut']:>5}  overlaps {m['overlapping_pairs']:>3}  "
          f"beyond rate {m['shrink_violations']:>3}  shrink max {m['required_shrink_max']:.4f}  connected {m['connected']}",
          flush=True)


def main(quick: bool = False) -> None:
    from freeshell_fab.examples import PAPER_FACES, make_example
    from freeshell_fab.flatten import flatten
    from freeshell_fab.mesh import remesh
    from freeshell_fab.profiles import resolve_profile

    profile = resolve_profile("x1-pla")
    rate = profile.shrink_rate()
    print(f"freeshell-fab flatten benchmark: x1-pla shrink rate {rate:.3f}, load average {_load_average()}")
    # warm-up: imports, numpy/scipy first-call costs are start-up, not flattening
    V, F = make_example("hyperboloid")
    flatten(*remesh(V, F, faces=60), shrink_rate=rate)

    print("\n1. paper models at the paper's face counts (Table 1)")
    print(f"{'model':<12}{'faces':>7}{'seconds':>10}{'cpu s':>8}{'paper s':>9}{'speed-up wall/cpu':>19}")
    speedups = []
    for name, target_faces in PAPER_FACES.items():
        V, F = remesh(*make_example(name), faces=target_faces)
        # the median of REPEATS runs: one run of 0.1 s swings by 30 % with the machine's state
        runs = [flatten(V, F, shrink_rate=rate, tile_thickness_mm=profile.process.tile_thickness_mm) for _ in range(REPEATS)]
        layout = sorted(runs, key=lambda run: run.metrics["cpu_seconds"])[REPEATS // 2]
        speedup = PAPER_SECONDS[name] / layout.metrics["seconds"]
        cpu_speedup = PAPER_SECONDS[name] / layout.metrics["cpu_seconds"]
        speedups.append((speedup, cpu_speedup))
        _row(name, len(F), layout, f"{layout.metrics['cpu_seconds']:>8.3f}{PAPER_SECONDS[name]:>9.2f}{speedup:>10.0f}x /{cpu_speedup:>5.0f}x")
    print(f"smallest speed-up over the paper: {min(s[0] for s in speedups):.0f}x wall, "
          f"{min(s[1] for s in speedups):.0f}x cpu (goal >= 200x)")

    print("\n2. cost growth (hemisphere grown at 12 mm edges), ratio to the first row")
    print(f"{'model':<12}{'faces':>7}{'seconds':>10}{'cpu s':>8}{'x cpu':>8}{'x faces':>9}")
    base = None
    for target_faces in GROWTH_FACES[: 3 if quick else 4]:
        V, F = _hemisphere(target_faces)
        start = time.perf_counter()
        layout = flatten(V, F, shrink_rate=rate, tile_thickness_mm=profile.process.tile_thickness_mm)
        wall = time.perf_counter() - start
        base = base or (layout.metrics["cpu_seconds"], len(F))
        _row("hemisphere", len(F), layout, f"{layout.metrics['cpu_seconds']:>8.2f}{layout.metrics['cpu_seconds'] / base[0]:>8.1f}{len(F) / base[1]:>9.1f}")
        if target_faces == 16000:
            print(f"16k faces: {layout.metrics['seconds']:.1f} s wall, {layout.metrics['cpu_seconds']:.1f} s cpu "
                  f"(goal < 30 s; call wall time {wall:.1f} s)")


if __name__ == "__main__":
    main(quick="--quick" in sys.argv)
