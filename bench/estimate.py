"""Benchmark: our print-time estimate against Klipper's own planner, and the estimator's speed.

For each Marlin-flavour printer with a Klipper check (``freeshell_fab.hardware_mocks.klipper.STOCK_CONFIGS``) it
makes the example mask job (``print mask.obj --profile P-pla --dry-run``; the mk4 with ``--faces
241``), each plate of a split job, and the three calibration prints (gap-rate, shrink, tile-speed),
then runs each G-code through klippy's batch mode, one at a time, on the printer's config (the
stock config with the profile's limits; the extrusion check made generous, since it is the Klipper
batch tests' subject). Klippy's time for a file holding only ``G28`` is measured per printer and
taken off (batch mode has no endstops, so homing runs each axis its whole travel: time a real
printer does not spend and the estimate does not count).

Prints per job: G-code lines, Klippy's print time (s), ours (s; the G-code header rounds it), the error (%), and
the estimator's runtime (reading + planning) against the baseline measured in the same run on the
same text: ``parse_gcode``, the project's plain G-code reader.

Usage: .venv/bin/python bench/estimate.py [--printers mk4,ender3] [--jobs mask,shrink] [--work DIR]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CALIBRATIONS = ("gap-rate", "shrink", "tile-speed")


def cli(*args) -> None:
    """Run ``freeshell-fab ARGS`` in a subprocess; stop the benchmark on failure."""
    done = subprocess.run([sys.executable, "-m", "freeshell_fab", *map(str, args)], capture_output=True, text=True)
    if done.returncode:
        sys.exit(f"freeshell-fab {' '.join(map(str, args))} failed: {(done.stderr or done.stdout).strip()[-500:]}")


def jobs(printer: str, kinds: list[str], work: Path) -> list[tuple[str, Path]]:
    """``(label, gcode)`` of every job of one printer, made in ``work``."""
    out = []
    if "mask" in kinds:
        mesh, folder = work / "mask.obj", work / f"{printer}-mask"
        if not mesh.exists():
            cli("example", "mask", "-o", mesh)
        faces = ["--faces", "241"] if printer == "mk4" else []
        cli("print", mesh, *faces, "--profile", f"{printer}-pla", "--dry-run", "--out", folder)
        out += [(f"mask {path.stem}", path) for path in sorted(folder.glob("plate*.gcode"))]
    for test in CALIBRATIONS:
        if test in kinds:
            path = work / f"{printer}-{test}.gcode"
            cli("calibrate", test, "--profile", f"{printer}-pla", "-o", path)
            out.append((test, path))
    return out


def estimator_seconds(text: str, limits, repeat: int) -> tuple[float, float, float]:
    """(estimate s, best runtime of reading + planning s, best runtime of ``parse_gcode`` s)."""
    from freeshell_fab.slicer import parse_gcode
    from freeshell_fab.slicer.planner import estimate_seconds

    ours, base, estimate = float("inf"), float("inf"), 0.0
    for _ in range(repeat):
        start = time.perf_counter()
        estimate = estimate_seconds(text, limits)
        ours = min(ours, time.perf_counter() - start)
        start = time.perf_counter()
        parse_gcode(text)
        base = min(base, time.perf_counter() - start)
    return estimate, ours, base


def main() -> int:
    from freeshell_fab.hardware_mocks.klipper import STOCK_CONFIGS, KlipperUnavailable, Klippy, printer_config
    from machine import cpu_model, load_average  # bench/machine.py, beside this script

    from freeshell_fab.profiles.loader import load_printer
    from freeshell_fab.slicer.planner import MotionLimits

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--printers", default=",".join(sorted(STOCK_CONFIGS)))
    parser.add_argument("--jobs", default="mask," + ",".join(CALIBRATIONS))
    parser.add_argument("--work", type=Path, default=None, help="folder for the jobs and klippy (kept)")
    parser.add_argument("--repeat", type=int, default=2, help="runtime: best of this many runs")
    args = parser.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="bench-estimate-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        klippy = Klippy(work)
    except KlipperUnavailable as reason:
        sys.exit(f"Klipper cannot run here: {reason}")
    print(f"CPU: {cpu_model()}, load average {load_average()}; work {work}")
    print(f"{'printer':15} {'job':18} {'lines':>8} {'Klippy s':>10} {'ours s':>10} {'error':>7} "
          f"{'estimator s':>11} {'parse_gcode s':>13} {'ratio':>6}")
    errors = []
    for name in args.printers.split(","):
        printer = load_printer(name)
        stock = STOCK_CONFIGS[name]
        config = printer_config(printer, (klippy.root / "config" / stock.file).read_text(encoding="utf-8"))
        config += "[extruder]\nmax_extrude_cross_section: 1.0\n"
        homing = work / f"{name}-homing.gcode"
        homing.write_text("G28\n", encoding="utf-8")
        home = klippy.run(config, homing, stock.dictionaries, work / f"klippy-{name}-homing")
        limits = MotionLimits.from_printer(printer)
        for label, gcode in jobs(name, args.jobs.split(","), work):
            run = klippy.run(config, gcode, stock.dictionaries, work / f"klippy-{name}-{gcode.stem}")
            text = gcode.read_text(encoding="utf-8")
            estimate, ours, base = estimator_seconds(text, limits, args.repeat)
            lines = text.count("\n")
            if not run.completed:
                print(f"{name:15} {label:18} {lines:8d} refused: {run.refused}")
                continue
            firmware = run.print_time_s - home.print_time_s
            error = 100.0 * (estimate - firmware) / firmware
            errors.append(abs(error))
            print(f"{name:15} {label:18} {lines:8d} {firmware:10.1f} {estimate:10.1f} {error:+6.2f}% "
                  f"{ours:11.2f} {base:13.2f} {ours / base:6.2f}", flush=True)
    if errors:
        print(f"worst error {max(errors):.2f} % over {len(errors)} jobs (goal: within 5 %)")
    print(f"load average at the end {load_average()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
