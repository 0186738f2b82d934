"""Benchmark: our per-region slicer against PrusaSlicer on the same plates, and the print time of
both programs as a real firmware's planner (Klipper's, in batch mode) works it out.

For each of the paper's four models (remeshed to the paper's face counts, flattened, built as a
plate for ``--profile``, default mk4-pla) it times ``slice_plate`` + ``write_gcode`` and, when
``prusa-slicer`` is on PATH, PrusaSlicer's CLI slicing the same plate as a PrusaSlicer project
(``plate --prusa``: parts 'tiles' and 'connectors', 0.06 mm layers in the connector band, so the
same process as ours) with the same line settings (2 perimeters, 100 % rectilinear infill,
0.24 mm layers) and the same machine (speeds, accelerations, retraction), in the same run.
Then both G-code files run through Klippy (``freeshell_fab.hardware_mocks.klipper``: the printer's stock
Klipper config with the profile's limits) for their print times, and each slicer's own estimate
is compared with Klippy's. The paper's minutes are the X1's (``--profile x1-pla`` has no Klipper
config, so no Klippy times). Prints the CPU and the load average.

Usage: .venv/bin/python bench/slice.py [--models mask] [--profile ender3-pla] [--no-prusa] [--no-klipper] [--repeat 3]
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # this checkout's freeshell_fab and hardware_mocks

PAPER_MINUTES = {"hemisphere": 150, "hyperboloid": 160, "car": 158, "mask": 228}


def build(name: str, profile):
    """The plate of a paper model: remesh to the paper's face count, flatten, build."""
    from freeshell_fab import examples
    from freeshell_fab.flatten import flatten
    from freeshell_fab.mesh import remesh
    from freeshell_fab.plate import build_plate

    V, F = remesh(*examples.make_example(name), faces=examples.PAPER_FACES[name])
    layout = flatten(V, F, shrink_rate=profile.shrink_rate(), cutting_rate=profile.process.cutting_rate)
    # strict=False: report a plate with slight flat overlaps instead of stopping the benchmark
    return build_plate(layout, profile, strict=False)


def ours(plate, profile, repeat: int):
    """Best wall time (s) of slicing + G-code over ``repeat`` runs, and the last program."""
    from freeshell_fab.slicer import slice_plate, write_gcode

    best, program = float("inf"), None
    for _ in range(repeat):
        start = time.perf_counter()
        toolpaths = slice_plate(plate, profile)
        program = write_gcode(toolpaths, profile)
        best = min(best, time.perf_counter() - start)
    return best, program, toolpaths


def prusa(executable: str, plate_3mf: Path, out: Path, profile, timeout_s: float) -> float | None:
    """Wall time (s) of PrusaSlicer's CLI exporting G-code for the plate 3MF, None if it failed.
    Lines as ours, and the printer's speeds, accelerations and retraction (mm, mm/s, mm/s^2); the
    machine limits only for its estimate, not written as M201/M203 (Klipper knows neither)."""
    p, process = profile.printer, profile.process
    speed = f"{process.tile_speed_mm_s:g}"
    command = [
        executable, "--export-gcode", "--dont-arrange", "--gcode-flavor", "marlin2",
        "--layer-height", f"{process.tile_layer_height_mm}", "--first-layer-height", f"{process.first_layer_height_mm}",
        "--perimeters", f"{process.tile_perimeters}", "--fill-density", "100%", "--fill-pattern", "rectilinear",
        "--top-fill-pattern", "rectilinear", "--bottom-fill-pattern", "rectilinear",
        "--extrusion-width", f"{process.line_width_mm}", "--nozzle-diameter", f"{p.nozzle_diameter_mm}",
        "--filament-diameter", f"{p.filament_diameter_mm}",
        "--bed-shape", f"0x0,{p.bed_x_mm:g}x0,{p.bed_x_mm:g}x{p.bed_y_mm:g},0x{p.bed_y_mm:g}",
        "--perimeter-speed", speed, "--external-perimeter-speed", speed, "--infill-speed", speed,
        "--solid-infill-speed", speed, "--top-solid-infill-speed", speed, "--gap-fill-speed", speed,
        "--first-layer-speed", f"{process.first_layer_speed_mm_s:g}", "--travel-speed", f"{p.travel_speed_mm_s:g}",
        "--retract-length", f"{p.retract_length_mm:g}", "--retract-speed", f"{p.retract_speed_mm_s:g}",
        "--retract-lift", f"{p.z_hop_mm:g}", "--retract-before-travel", f"{p.retract_min_travel_mm:g}",
        "--machine-limits-usage", "time_estimate_only",
        "--machine-max-acceleration-extruding", f"{p.max_accel_mm_s2:g}",
        "--machine-max-acceleration-travel", f"{p.max_accel_mm_s2:g}",
        "--machine-max-acceleration-retracting", f"{p.retract_accel_mm_s2:g}",
        "--machine-max-feedrate-x", f"{p.travel_speed_mm_s:g}", "--machine-max-feedrate-y", f"{p.travel_speed_mm_s:g}",
        "--machine-max-feedrate-z", f"{p.max_z_speed_mm_s:g}", "--machine-max-feedrate-e", f"{p.max_e_speed_mm_s:g}",
        "-o", str(out), str(plate_3mf),
    ]
    start = time.perf_counter()
    try:
        result = subprocess.run(command, capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        print(f"  prusa-slicer: timed out after {timeout_s:.0f} s")
        return None
    seconds = time.perf_counter() - start
    if result.returncode != 0 or not out.exists():
        last = (result.stderr or result.stdout).strip().splitlines()[-1:] or ["no output"]
        print(f"  prusa-slicer failed ({result.returncode}): {last[0]}")
        return None
    return seconds


def prusa_estimate_s(gcode: Path) -> float | None:
    """PrusaSlicer's own print-time estimate (s) from its G-code's
    ``; estimated printing time (normal mode) = 1d 2h 3m 4s`` comment, None when absent."""
    with open(gcode, encoding="utf-8", errors="replace") as lines:
        for line in lines:
            if line.startswith("; estimated printing time (normal mode)"):
                units = {"d": 86400, "h": 3600, "m": 60, "s": 1}
                return float(sum(int(n) * units[u] for n, u in re.findall(r"(\d+)([dhms])", line.split("=", 1)[1])))
    return None


def klippy_seconds(klippy, printer, gcode: Path) -> float | None:
    """Klippy's print time (s) of a G-code file on the printer's config, None (and why, printed)
    when the run did not complete."""
    run = klippy.run_printer(printer, gcode, gcode.with_suffix(".klippy"))
    if not run.completed:
        print(f"  klippy refused {gcode.name}: {run.refused}")
    return run.print_time_s


def _minutes(seconds: float | None) -> str:
    return f"{seconds / 60:.1f}" if seconds else "-"


def _error(estimate: float | None, klippy: float | None) -> str:
    return f"{100 * (estimate - klippy) / klippy:+.1f}%" if estimate and klippy else "-"


def main() -> int:
    from machine import cpu_model, load_average  # bench/machine.py, beside this script

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", default=",".join(PAPER_MINUTES))
    parser.add_argument("--profile", default="mk4-pla", help="preset to build and slice for (default mk4-pla)")
    parser.add_argument("--no-prusa", action="store_true", help="skip PrusaSlicer even when installed")
    parser.add_argument("--no-klipper", action="store_true", help="skip the Klippy print times")
    parser.add_argument("--repeat", type=int, default=3, help="runs of our slicer per model (best counts)")
    parser.add_argument("--timeout", type=float, default=900.0, help="PrusaSlicer time limit per plate (s)")
    args = parser.parse_args()

    from freeshell_fab.hardware_mocks.klipper import STOCK_CONFIGS, KlipperUnavailable, Klippy

    from freeshell_fab.errors import SliceError
    from freeshell_fab.plate import save_prusa_project
    from freeshell_fab.profiles import resolve_profile
    from freeshell_fab.progress import duration_text

    profile = resolve_profile(args.profile)
    printer = profile.printer
    print(f"{args.profile} on {cpu_model()}, load average {load_average()}")
    executable = None if args.no_prusa else shutil.which("prusa-slicer")
    if executable is None:
        print("prusa-slicer: " + ("skipped (--no-prusa)" if args.no_prusa else "not on PATH, skipped (Debian: apt-get install prusa-slicer)"))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        klippy = None
        if args.no_klipper or printer.name not in STOCK_CONFIGS:
            print("klippy: " + ("skipped (--no-klipper)" if args.no_klipper else f"skipped (no Klipper config for {printer.name})"))
        else:
            try:
                klippy = Klippy(Path(tmp))
                print(f"klippy: {STOCK_CONFIGS[printer.name].file} with the {printer.name} profile's limits")
            except KlipperUnavailable as reason:
                print(f"klippy: skipped ({reason})")
        for name in args.models.split(","):
            plate = build(name, profile)
            try:
                seconds, program, toolpaths = ours(plate, profile, args.repeat)
            except SliceError as error:  # a paper model's plate larger than this printer's bed
                print(f"{name}: skipped ({error})")
                continue
            stats = program.stats
            volume_ratio = stats.extruded_mm3 / toolpaths.solid_volume_mm3
            print(f"{name}: {plate.metrics.tiles} tiles, {plate.metrics.connectors} connectors, {stats.layers} layers; "
                  f"ours {seconds:.2f} s (slice {toolpaths.seconds:.2f} s); estimated print "
                  f"{duration_text(stats.estimated_seconds)} vs paper {PAPER_MINUTES[name]} min (X1); "
                  f"extruded / solid volume {volume_ratio:.3f}", flush=True)
            our_gcode = Path(tmp) / f"{name}-ours.gcode"
            our_gcode.write_text(program.text, encoding="utf-8")
            our_klippy = klippy_seconds(klippy, printer, our_gcode) if klippy else None
            if our_klippy:
                print(f"  klippy: ours prints in {duration_text(our_klippy)}; our estimate {_error(stats.estimated_seconds, our_klippy)}",
                      flush=True)
            theirs = their_klippy = their_estimate = None
            if executable:
                plate_3mf, their_gcode = Path(tmp) / f"{name}.3mf", Path(tmp) / f"{name}-prusa.gcode"
                save_prusa_project(plate, profile, plate_3mf)
                theirs = prusa(executable, plate_3mf, their_gcode, profile, args.timeout)
                if theirs is not None:
                    print(f"  prusa-slicer {theirs:.2f} s on the same plate: ours is {theirs / seconds:.1f}x faster", flush=True)
                    their_estimate = prusa_estimate_s(their_gcode)
                    their_klippy = klippy_seconds(klippy, printer, their_gcode) if klippy else None
                    if their_klippy:
                        faster = f"; ours prints {their_klippy / our_klippy:.2f}x faster" if our_klippy else ""
                        print(f"  klippy: PrusaSlicer's prints in {duration_text(their_klippy)}; its estimate "
                              f"{_error(their_estimate, their_klippy)}{faster}", flush=True)
            rows.append((name, seconds, theirs, stats.estimated_seconds, our_klippy, their_estimate, their_klippy,
                         PAPER_MINUTES[name]))
    print()
    print(f"{'model':<12} {'ours s':>7} {'prusa s':>8} {'ratio':>6} | {'print min: est':>14} {'klippy':>7} {'error':>7} | "
          f"{'prusa est':>9} {'klippy':>7} {'error':>7} | {'print ratio':>11} {'paper (X1)':>10}")
    for name, mine, theirs, estimate, klipped, their_estimate, their_klipped, paper in rows:
        ratio = f"{theirs / mine:.1f}x" if theirs else "-"
        printing = f"{their_klipped / klipped:.2f}x" if klipped and their_klipped else "-"
        print(f"{name:<12} {mine:7.2f} {theirs if theirs else float('nan'):8.2f} {ratio:>6} | {_minutes(estimate):>14} "
              f"{_minutes(klipped):>7} {_error(estimate, klipped):>7} | {_minutes(their_estimate):>9} {_minutes(their_klipped):>7} "
              f"{_error(their_estimate, their_klipped):>7} | {printing:>11} {paper:10d}")
    return 0

if __name__ == "__main__":
    sys.exit(main())
