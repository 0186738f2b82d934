"""Benchmark: our per-region slicer against PrusaSlicer on the same plates, and the estimated
print time against the paper's Table 1.

For each of the paper's four models (remeshed to the paper's face counts, flattened, built as a
plate for the x1-pla preset) it times ``slice_plate`` + ``write_gcode`` and, when ``prusa-slicer``
is on PATH, PrusaSlicer's CLI slicing the same plate 3MF (tiles and connectors objects) with
the same line settings (2 perimeters, 100 % rectilinear infill, 0.24 mm layers; the PrusaSlicer
CLI cannot give one object 0.06 mm layers, so its connectors get the coarse layers: less work
than ours), in the same run. Prints the ratio and the estimated print time.

Usage: .venv/bin/python bench/slice.py [--models hemisphere,car] [--no-prusa] [--repeat 3]
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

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
    """Wall time (s) of PrusaSlicer's CLI exporting G-code for the plate 3MF, None if it failed."""
    p, process = profile.printer, profile.process
    command = [
        executable, "--export-gcode", "--dont-arrange",
        "--layer-height", f"{process.tile_layer_height_mm}", "--first-layer-height", f"{process.first_layer_height_mm}",
        "--perimeters", f"{process.tile_perimeters}", "--fill-density", "100%", "--fill-pattern", "rectilinear",
        "--top-fill-pattern", "rectilinear", "--bottom-fill-pattern", "rectilinear",
        "--extrusion-width", f"{process.line_width_mm}", "--nozzle-diameter", f"{p.nozzle_diameter_mm}",
        "--bed-shape", f"0x0,{p.bed_x_mm:g}x0,{p.bed_x_mm:g}x{p.bed_y_mm:g},0x{p.bed_y_mm:g}",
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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", default=",".join(PAPER_MINUTES))
    parser.add_argument("--no-prusa", action="store_true", help="skip PrusaSlicer even when installed")
    parser.add_argument("--repeat", type=int, default=3, help="runs of our slicer per model (best counts)")
    parser.add_argument("--timeout", type=float, default=900.0, help="PrusaSlicer time limit per plate (s)")
    args = parser.parse_args()

    from freeshell_fab.plate import save_plate
    from freeshell_fab.profiles import resolve_profile
    from freeshell_fab.progress import duration_text

    profile = resolve_profile("x1-pla")
    executable = None if args.no_prusa else shutil.which("prusa-slicer")
    if executable is None:
        print("prusa-slicer: " + ("skipped (--no-prusa)" if args.no_prusa else "not on PATH, skipped (Debian: apt-get install prusa-slicer)"))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.models.split(","):
            plate = build(name, profile)
            seconds, program, toolpaths = ours(plate, profile, args.repeat)
            stats = program.stats
            volume_ratio = stats.extruded_mm3 / toolpaths.solid_volume_mm3
            print(f"{name}: {plate.metrics.tiles} tiles, {plate.metrics.connectors} connectors, {stats.layers} layers; "
                  f"ours {seconds:.2f} s (slice {toolpaths.seconds:.2f} s); estimated print "
                  f"{duration_text(stats.estimated_seconds)} vs paper {PAPER_MINUTES[name]} min; "
                  f"extruded / solid volume {volume_ratio:.3f}", flush=True)
            theirs = None
            if executable:
                plate_3mf = Path(tmp) / f"{name}.3mf"
                save_plate(plate, plate_3mf)
                theirs = prusa(executable, plate_3mf, Path(tmp) / f"{name}.gcode", profile, args.timeout)
                if theirs is not None:
                    print(f"  prusa-slicer {theirs:.2f} s on the same plate: ours is {theirs / seconds:.1f}x faster", flush=True)
            rows.append((name, seconds, theirs, stats.estimated_seconds / 60, PAPER_MINUTES[name]))
    print()
    print(f"{'model':<12} {'ours s':>8} {'prusa s':>9} {'ratio':>7} {'print min':>10} {'paper min':>10}")
    for name, mine, theirs, minutes, paper in rows:
        ratio = f"{theirs / mine:.1f}x" if theirs else "-"
        print(f"{name:<12} {mine:8.2f} {theirs if theirs else float('nan'):9.2f} {ratio:>7} {minutes:10.1f} {paper:10d}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
