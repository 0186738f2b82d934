"""Benchmark: the travel optimisations (combing, 2-opt island order, collinear merging) against
the same slicer with them switched off, on the same plate, in one run.

For each profile it builds the example mask's plate(s) (remeshed to ``--faces``, flattened,
split to the bed as ``freeshell-fab print`` does) or reads a job's ``layout.json``, slices plate
``--plate`` twice (``slice_plate(optimise=False)`` + ``write_gcode(optimise=False)`` as the baseline,
then the defaults) and prints, from the G-code itself: retractions, z-hops, travel moves, travel
length (m), G-code lines, our estimate, the slicing wall time, and the ratio after / before. With
``--klippy`` each file also runs through Klipper's batch mode with the profile's limits
(:mod:`freeshell_fab.hardware_mocks.klipper`; the purge line of the start code needs
``max_extrude_cross_section: 1.0``, which is added) and its print time is printed.

Usage: .venv/bin/python bench/travel.py [--profiles mk4-pla,ender3-pla] [--layout job/layout.json] [--klippy]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

#: Klipper stock config of each profile's printer (see freeshell_fab.hardware_mocks.klipper.STOCK_CONFIGS)
KLIPPY_PRINTERS = {"mk4-pla": "mk4", "ender3-pla": "ender3"}


def plates_of(profile, faces: int, layout_path: Path | None):
    """The plates of the example mask (or of ``layout_path``) for ``profile``, split to its bed."""
    from freeshell_fab import examples
    from freeshell_fab.flatten import flatten
    from freeshell_fab.layout import load_layout
    from freeshell_fab.mesh import remesh
    from freeshell_fab.plate import build_plates
    from freeshell_fab.plate.split import fit_layout

    if layout_path is not None:
        layout = load_layout(layout_path)
    else:
        V, F = remesh(*examples.make_example("mask"), faces=faces)
        layout = flatten(V, F, shrink_rate=profile.shrink_rate(), cutting_rate=profile.process.cutting_rate)
    return build_plates(fit_layout(layout, profile), profile, strict=False)


def counts(text: str, printer) -> dict[str, float]:
    """Retractions, z-hops, travel moves and travel length (m) of a G-code program's plate moves."""
    from freeshell_fab.slicer import parse_gcode

    moves = parse_gcode(text)
    plate = moves.layer >= 0
    xy = np.hypot(*(moves.end[:, :2] - moves.start[:, :2]).T)
    still = plate & (xy < 1e-9)
    travel = plate & moves.travels()
    return {
        "retractions": int((still & (moves.e < 0)).sum()),
        "z-hops": int((plate & (moves.end[:, 2] > moves.start[:, 2] + 1e-6) & (moves.e == 0)).sum()),
        "travel moves": int(travel.sum()),
        "travel m": float(xy[travel].sum() / 1000.0),
        "lines": text.count("\n"),
    }


def klippy_seconds(klippy, profile_name: str, profile, gcode: Path) -> float | None:
    """Klipper's print time (s) of ``gcode`` on the profile's printer, None if refused."""
    from freeshell_fab.hardware_mocks.klipper import STOCK_CONFIGS, printer_config

    name = KLIPPY_PRINTERS[profile_name]
    stock = STOCK_CONFIGS[name]
    config = printer_config(profile.printer, (klippy.root / "config" / stock.file).read_text(encoding="utf-8"))
    run = klippy.run(config + "max_extrude_cross_section: 1.0\n", gcode, stock.dictionaries, gcode.parent / name)
    if not run.completed:
        print(f"  klippy refused {gcode.name}: {run.refused}")
    return run.print_time_s


def main() -> int:
    from machine import cpu_model, load_average  # bench/machine.py, beside this script

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profiles", default="mk4-pla,ender3-pla")
    parser.add_argument("--faces", type=int, default=241, help="remesh the example mask to this many faces")
    parser.add_argument("--layout", type=Path, default=None, help="a job's layout.json instead of the example mask")
    parser.add_argument("--plate", type=int, default=1, help="which plate of a split job (1-based)")
    parser.add_argument("--klippy", action="store_true", help="also run both files through Klipper's batch mode")
    args = parser.parse_args()

    from freeshell_fab.profiles import resolve_profile
    from freeshell_fab.slicer import slice_plate, write_gcode

    print(f"{cpu_model()}, load average {load_average()}")
    klippy = None
    work = Path(tempfile.mkdtemp(prefix="bench-travel-"))
    if args.klippy:
        from freeshell_fab.hardware_mocks.klipper import Klippy

        klippy = Klippy(work)
    for name in args.profiles.split(","):
        profile = resolve_profile(name)
        plates = plates_of(profile, args.faces, args.layout)
        plate = plates[min(args.plate, len(plates)) - 1]
        rows = {}
        for label, optimise in (("before", False), ("after", True)):
            start = time.perf_counter()
            toolpaths = slice_plate(plate, profile, optimise=optimise)
            program = write_gcode(toolpaths, profile, optimise=optimise)
            row = {"slice+gcode s": time.perf_counter() - start, **counts(program.text, profile.printer),
                   "estimate s": program.stats.estimated_seconds,
                   "volume ratio": program.stats.extruded_mm3 / toolpaths.solid_volume_mm3}
            if klippy is not None and name in KLIPPY_PRINTERS:
                gcode = work / f"{name}-{label}.gcode"
                gcode.write_text(program.text, encoding="utf-8")
                row["klippy s"] = klippy_seconds(klippy, name, profile, gcode) or float("nan")
            rows[label] = row
        print(f"\n{name}: plate {min(args.plate, len(plates))} of {len(plates)}, {plate.metrics.tiles} tiles, "
              f"{plate.metrics.connectors} connectors")
        print(f"  {'':<16}{'before':>12}{'after':>12}{'after/before':>14}")
        for key in rows["before"]:
            b, a = rows["before"][key], rows["after"][key]
            ratio = a / b if b else float("nan")
            print(f"  {key:<16}{b:12.6g}{a:12.6g}{ratio:14.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
