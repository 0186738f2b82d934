"""Every shipped Marlin- and Klipper-flavour printer's G-code through a real firmware.

For each printer of :data:`freeshell_fab.hardware_mocks.klipper.STOCK_CONFIGS` (mk4, mk3s, ender3, cr10-s5,
generic-marlin, voron24): the example mask job (``print mask.obj --profile P-pla --dry-run``, each
plate of a split job) and one calibration print of each kind, run by Klipper's host in batch mode
on the printer's stock Klipper config with the profile's limits (real G-code parser, range and
extrusion checks, look-ahead planner). Each run must reach the end with no refused move, and the
commands Klipper does not know must be exactly the printer's listed firmware-specific ones.

The jobs and runs of one printer are made once (a module fixture) and shared by the assertions.
"""

from __future__ import annotations

import json
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from freeshell_fab.hardware_mocks.klipper import STOCK_CONFIGS
from typer.testing import CliRunner

from freeshell_fab.profiles.loader import load_printer

# six printers' jobs, 2.6 million lines of G-code through klippy: minutes on a loaded 2-core machine
pytestmark = pytest.mark.timeout(2400)

CALIBRATIONS = ("gap-rate", "shrink", "tile-speed")

#: the commands a printer may send that Klipper does not know: each one's own firmware's
FIRMWARE_SPECIFIC = {
    "M17": "Marlin: enable the steppers (Klipper enables them at the first move)",
    "M862.1": "Prusa: nozzle diameter check",
    "M862.3": "Prusa: printer model check",
    "M862.5": "Prusa: G-code level check",
    "M555": "Prusa Buddy: the print area G29 probes",
    "G29": "Marlin / Prusa Buddy: bed levelling (Klipper's is BED_MESH_CALIBRATE)",
    "G80": "Prusa MK3: mesh bed levelling",
    "M73": "Marlin: progress (Klipper knows it only with a display or [display_status])",
    "M572": "Prusa Buddy: pressure advance",
    "M593": "Prusa Buddy: input shaper",
}

#: what each printer's G-code sends of them, in order of first appearance
UNKNOWN = {
    "mk4": ("M17", "M862.1", "M862.3", "M862.5", "M555", "G29", "M73", "M572", "M593"),
    "mk3s": ("M862.3", "M862.1", "G80", "M73"),
    "ender3": (),  # Creality's config has a display: M73 is known
    "cr10-s5": (),
    "generic-marlin": ("G29", "M73"),
    "voron24": (),  # a Klipper printer: every command its own
}


def _cli(*args) -> None:
    from freeshell_fab.cli import app

    result = CliRunner().invoke(app, [str(a) for a in args], catch_exceptions=False)
    assert result.exit_code == 0, result.output


@pytest.fixture(scope="module")
def mask(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("mask") / "mask.obj"
    _cli("example", "mask", "-o", path)
    return path


@pytest.fixture(scope="module")
def batch(klippy, mask, tmp_path_factory):
    """``batch(printer)`` -> ``{file name: BatchRun}`` of the printer's mask plates and calibration
    prints, each made and run once."""
    done: dict[str, dict] = {}

    def run(name: str) -> dict:
        if name not in done:
            folder = tmp_path_factory.mktemp(name)
            _cli("print", mask, "--profile", f"{name}-pla", "--dry-run", "--out", folder / "job")
            plates = [folder / "job" / plate["file"] for plate in json.loads((folder / "job" / "job.json").read_text())["plates"]]
            for kind in CALIBRATIONS:
                _cli("calibrate", kind, "--profile", f"{name}-pla", "-o", folder / f"{kind}.gcode")
            files = plates + [folder / f"{kind}.gcode" for kind in CALIBRATIONS]
            printer = load_printer(name)
            # two at a time: klippy is one process per file, its C helper already built
            with ThreadPoolExecutor(max_workers=2) as pool:
                runs = pool.map(lambda f: klippy.run_printer(printer, f, folder / f"klippy-{f.stem}"), files)
                done[name] = {f"job/{f.name}" if f in plates else f.name: r for f, r in zip(files, runs)}
        return done[name]

    return run


@pytest.mark.parametrize("name", sorted(STOCK_CONFIGS))
def test_every_plate_and_calibration_print_runs_to_the_end(batch, name):
    runs = batch(name)
    assert [f for f in runs if f.startswith("job/")], "the mask job made no plate"
    assert {f for f in runs if not f.startswith("job/")} == {f"{kind}.gcode" for kind in CALIBRATIONS}
    for file, run in runs.items():
        assert run.completed and run.refused is None, f"{name} {file}: {run.refused} (see {run.log})"
        assert run.print_time_s > 0


@pytest.mark.parametrize("name", sorted(STOCK_CONFIGS))
def test_unknown_commands_are_the_printers_listed_firmware_specific_ones(batch, name):
    assert set(UNKNOWN[name]) <= set(FIRMWARE_SPECIFIC)
    for file, run in batch(name).items():
        assert run.unknown_commands == UNKNOWN[name], f"{name} {file}"


def test_a_split_job_runs_every_plate(batch):
    # the Ender 3's 220 mm bed takes the mask in two parts
    assert sorted(f for f in batch("ender3") if f.startswith("job/")) == ["job/plate1.gcode", "job/plate2.gcode"]


def test_the_klipper_printer_calls_its_own_macros(batch):
    runs = batch("voron24")
    log = runs["shrink.gcode"].log.read_text(encoding="utf-8", errors="replace")
    # PRINT_START levelled the gantry on the stock config's four probe points
    assert log.count("probe: at ") >= 4 and "quad_gantry_level" in log.lower()
