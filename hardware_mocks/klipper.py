"""Klipper's real host (klippy) in batch mode: our G-code through a real firmware, no hardware.

Not a mock: klippy's batch mode (``klippy.py CONFIG -i JOB.gcode -o /dev/null -d MCU.dict``) runs
every command through Klipper's own G-code parser, range checks, extrusion checks and look-ahead
motion planner, and writes the MCU commands to a file instead of a serial port. Heaters are not
simulated (M109/M190 do not wait). The run ends with ``Exiting (print time 13145.057s)``, the
planner's duration of the whole file; a refused command (``Move out of range: ...``, ``Move exceeds
maximum extrusion ...``) stops it, and each unknown command is logged as ``Unknown command:"M900"``.

The printer config is one of Klipper's stock configs (:data:`STOCK_CONFIGS`: its pins must exist on
the MCU whose data dictionary is given) with the printer profile's limits written after it
(:func:`printer_config`: Klipper's config reader lets a later section override an earlier one): the
bed and height as the axes' range, ``max_velocity``, ``max_accel``, the junction deviation as
``square_corner_velocity``, ``minimum_cruise_ratio: 0`` (Marlin has no such limit), Z and extruder
limits, and Klipper's own extrusion checks for the profile's nozzle.

Klipper's sources are read from ``../shared/klipper`` beside the checkout (``$FREESHELL_KLIPPER``
names another folder) and copied into a work folder, because klippy compiles its C helper beside
itself (a C compiler is needed). Its four dependencies live in an environment of their own under
``$FREESHELL_CACHE`` (see :mod:`.venvs`), made on first use.

Example
-------
$ python -m freeshell_fab.hardware_mocks.klipper mk4 mask-job/plate.gcode
mk4 (generic-prusa-buddy.cfg + the profile's limits): complete, print time 16915.2 s
unknown commands: M862.1, M862.3, M862.5, M555, G29, M221, M572, M593
"""

from __future__ import annotations

import argparse
import hashlib
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from .venvs import environment_bin

#: klippy's own dependencies, pinned: the versions it was run with here
KLIPPY_REQUIREMENTS = ("cffi==2.1.1", "greenlet==3.5.6", "jinja2==3.1.6", "pyserial==3.5")
#: a refused command stops a run; generous for a 300,000-line job on a slow, loaded machine
RUN_TIMEOUT_S = 1800.0


@dataclass(frozen=True)
class StockConfig:
    """A stock printer config of Klipper's ``config/`` folder and the MCU data dictionaries it
    runs on (``-d`` arguments: ``atmega2560.dict``, or ``z=atmega2560.dict`` for an MCU named z)."""

    file: str
    dictionaries: tuple[str, ...]


#: the stock config each printer profile is checked with (for a Marlin-flavour one, the board nearest the real one)
STOCK_CONFIGS = {
    "mk4": StockConfig("generic-prusa-buddy.cfg", ("stm32f407.dict",)),  # the MK4's xBuddy is an STM32F427
    "mk3s": StockConfig("generic-einsy-rambo.cfg", ("atmega2560.dict",)),
    "ender3": StockConfig("printer-creality-ender3-2018.cfg", ("atmega1284p.dict",)),
    "cr10-s5": StockConfig("printer-creality-cr10s-2017.cfg", ("atmega2560.dict",)),
    "generic-marlin": StockConfig("generic-ramps.cfg", ("atmega2560.dict",)),
    "voron24": StockConfig("kit-voron2-250mm.cfg", ("atmega2560.dict", "z=atmega2560.dict")),  # two Arduino Megas
}

#: What a Klipper printer's own printer.cfg adds to a stock config, for a ``klipper`` flavour profile:
#: the sections Moonraker needs (virtual_sdcard, pause_resume, display_status) and the PRINT_START /
#: PRINT_END macros our start and end code call, doing what the Voron docs' macros do.
KLIPPER_MACROS = """
[virtual_sdcard]
path: ~/printer_data/gcodes
[pause_resume]
[display_status]
[gcode_macro PRINT_START]
gcode:
    {% set bed = params.BED|default(60)|float %}
    {% set extruder = params.EXTRUDER|default(215)|float %}
    M140 S{bed}
    G90
    G28
    M190 S{bed}
    QUAD_GANTRY_LEVEL
    G28 Z
    M109 S{extruder}
    G1 X10 Y5 Z5 F12000
    G1 Z0.3 F900
    M83
    G1 X110 E15 F1500
    G1 X115 F12000
    G1 Z2 F900
[gcode_macro PRINT_END]
gcode:
    M400
    G91
    G1 E-2 F2400
    G1 Z10 F900
    G90
    G1 X{printer.toolhead.axis_maximum.x / 2} Y{printer.toolhead.axis_maximum.y - 2} F12000
    TURN_OFF_HEATERS
    M107
    M84
"""


class KlipperUnavailable(RuntimeError):
    """Klipper cannot run here: its sources are missing, or there is no C compiler for its helper."""


@dataclass(frozen=True)
class BatchRun:
    """What one batch run did.

    ``completed``: the whole file ran; ``print_time_s``: the planner's duration (s) when it did;
    ``refused``: the message that stopped it (None when complete); ``unknown_commands``: each
    command Klipper did not know, once, in order of appearance; ``log``: klippy's log file.
    """

    completed: bool
    print_time_s: float | None
    refused: str | None
    unknown_commands: tuple[str, ...]
    log: Path


def klipper_source() -> Path:
    """Klipper's sources: ``$FREESHELL_KLIPPER``, else ``../shared/klipper`` beside the checkout."""
    named = os.environ.get("FREESHELL_KLIPPER")
    source = Path(named) if named else Path(__file__).resolve().parents[1].parent / "shared" / "klipper"
    if not (source / "klippy" / "klippy.py").is_file():
        raise KlipperUnavailable(f"no Klipper sources at {source} (set FREESHELL_KLIPPER to a Klipper checkout)")
    return source


def square_corner_velocity(junction_deviation_mm: float, accel_mm_s2: float) -> float:
    """Klipper's ``square_corner_velocity`` (mm/s) that plans corners as Marlin's junction deviation
    (mm) does at acceleration ``accel_mm_s2``: ``sqrt(jd * a / (sqrt(2) - 1))``.

    >>> round(square_corner_velocity(0.013, 500.0), 2)
    3.96
    """
    return math.sqrt(junction_deviation_mm * accel_mm_s2 / (math.sqrt(2.0) - 1.0))


def printer_config(printer, stock_text: str) -> str:
    """A klippy config for a printer profile: ``stock_text`` (a stock config) followed by the
    profile's limits, which override the stock values. The axes span the bed (0..bed mm, 0..max_z
    mm); an endstop the stock config put at an axis maximum moves to the new maximum. The stock
    config's TMC drivers are left out (:func:`_without_tmc_drivers`). A ``klipper`` flavour printer
    also gets :data:`KLIPPER_MACROS`."""
    stock_text = _without_tmc_drivers(stock_text)
    endstops = _stock_endstops(stock_text)
    velocity = max(printer.max_print_speed_mm_s, printer.travel_speed_mm_s)
    lines = [
        "", "# --- freeshell-fab: the printer profile's limits, overriding the stock values above ---",
        "[printer]",
        f"max_velocity: {velocity:g}",
        f"max_accel: {printer.max_accel_mm_s2:g}",
        f"square_corner_velocity: {square_corner_velocity(printer.junction_deviation_mm, printer.max_accel_mm_s2):.4f}",
        "minimum_cruise_ratio: 0",
        f"max_z_velocity: {min(printer.max_z_speed_mm_s, velocity):g}",
        f"max_z_accel: {min(printer.max_z_accel_mm_s2, printer.max_accel_mm_s2):g}",
    ]
    for axis, top in (("x", printer.bed_x_mm), ("y", printer.bed_y_mm), ("z", printer.max_z_mm)):
        lines += [f"[stepper_{axis}]", "position_min: 0", f"position_max: {top:g}"]
        endstop = endstops.get(axis)
        if endstop is not None and (endstop[0] >= endstop[1] - 1e-9 or endstop[0] > top):
            lines.append(f"position_endstop: {top:g}")  # homes at the maximum: at the new one
        elif endstop is not None and endstop[0] < 0:
            lines.append("position_endstop: 0")
    lines += [
        "[extruder]",
        f"nozzle_diameter: {printer.nozzle_diameter_mm:g}",
        f"filament_diameter: {printer.filament_diameter_mm:g}",
        f"max_extrude_only_velocity: {printer.max_e_speed_mm_s:g}",
        f"max_extrude_only_accel: {printer.retract_accel_mm_s2:g}",
    ]
    macros = KLIPPER_MACROS if printer.flavor == "klipper" else ""
    return stock_text.rstrip("\n") + "\n" + "\n".join(lines) + "\n" + macros


_TMC_SECTION = re.compile(r"\[tmc\w+ (\w+)\]")
_VIRTUAL_ENDSTOP = re.compile(r"^(endstop_pin:\s*)tmc\d+_(\w+):virtual_endstop\s*$", re.M)


def _without_tmc_drivers(stock_text: str) -> str:
    """``stock_text`` without its ``[tmc2130 ...]``/``[tmc2209 ...]`` driver sections. Batch mode
    simulates no driver (every register reads 0), and Klipper's check of a driver's status runs
    on a wall-clock timer: whenever it fires during a run it shuts the printer down ("cs_actual=0
    (Reset?)"), so a long file failed or not by the machine's load. The drivers set currents and
    microstep modes, nothing the planner uses; a stepper that homes on its driver's stall output
    (``tmc2209_stepper_x:virtual_endstop``) homes on that output's pin (``diag_pin``) instead."""
    kept, diag, section = [], {}, None
    for line in stock_text.splitlines():
        stripped = line.split("#")[0].strip()
        if stripped.startswith("["):
            header = _TMC_SECTION.fullmatch(stripped)
            section = header.group(1) if header else None
        elif section is not None:
            key, _, value = stripped.partition(":")
            if key.strip() in ("diag_pin", "diag1_pin"):
                diag[section] = value.strip()
        if section is None:
            kept.append(line)
    text = "\n".join(kept) + "\n"
    return _VIRTUAL_ENDSTOP.sub(lambda m: m.group(1) + diag[m.group(2)], text)


def _stock_endstops(stock_text: str) -> dict[str, tuple[float, float]]:
    """``{axis: (position_endstop, position_max)}`` of the stock config's X, Y and Z steppers that
    give both."""
    found: dict[str, dict[str, float]] = {}
    section = None
    for raw in stock_text.splitlines():
        line = raw.split("#")[0].split(";")[0].strip()
        header = re.fullmatch(r"\[stepper_([xyz])\]", line)
        if header:
            section = header.group(1)
            continue
        if line.startswith("["):
            section = None
        elif section and ":" in line:
            key, value = (part.strip() for part in line.split(":", 1))
            if key in ("position_endstop", "position_max"):
                found.setdefault(section, {})[key] = float(value)
    return {axis: (v["position_endstop"], v["position_max"]) for axis, v in found.items()
            if "position_endstop" in v and "position_max" in v}


def klippy_python() -> Path:
    """The Python of klippy's own environment (made on first use)."""
    tag = hashlib.sha256("\n".join(KLIPPY_REQUIREMENTS).encode()).hexdigest()[:10]
    return environment_bin(f"klippy-{tag}", list(KLIPPY_REQUIREMENTS)) / "python"


class Klippy:
    """A working copy of Klipper in ``folder`` (copied from :func:`klipper_source` when missing)
    and the environment that runs it; :meth:`run` runs one G-code file.

    Raises KlipperUnavailable when the sources are missing or no C compiler is found, and
    RuntimeError when the C helper does not build with the compiler there is (a failure, not a skip).
    """

    def __init__(self, folder: Path, source: Path | None = None):
        if shutil.which(os.environ.get("CC", "gcc")) is None:
            raise KlipperUnavailable("no C compiler (gcc) for klippy's C helper")
        self.root = Path(folder) / "klipper"
        if not (self.root / "klippy" / "klippy.py").is_file():
            shutil.copytree(source or klipper_source(), self.root, dirs_exist_ok=True)
            for path in [self.root, *self.root.rglob("*")]:  # the shared copy is read-only
                path.chmod(path.stat().st_mode | 0o200)
        self.python = klippy_python()
        self._build_c_helper()

    def _build_c_helper(self) -> None:
        """Build klippy's C helper once, now: klippy builds it lazily on its first run, and runs
        started together from one copy then race to build it (and hang)."""
        built = subprocess.run([str(self.python), "-c", "import chelper; chelper.get_ffi()"], cwd=self.root / "klippy",
                               capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
        if built.returncode != 0:
            raise RuntimeError(f"klippy's C helper did not build: {(built.stderr or built.stdout).strip()[-500:]}")

    def run(self, config_text: str, gcode: Path, dictionaries: tuple[str, ...], work: Path | None = None) -> BatchRun:
        """Run ``gcode`` through klippy with ``config_text`` and the MCU ``dictionaries`` (file names in
        Klipper's ``dict/`` folder, ``name=file`` for a named MCU); config and log go to ``work``
        (a new temporary folder when None)."""
        work = Path(work or tempfile.mkdtemp(prefix="klippy-"))
        work.mkdir(parents=True, exist_ok=True)
        config, log = work / "printer.cfg", work / "klippy.log"
        config.write_text(config_text, encoding="utf-8")
        log.unlink(missing_ok=True)
        command = [str(self.python), str(self.root / "klippy" / "klippy.py"), str(config), "-i", str(gcode),
                   "-o", os.devnull, "-l", str(log)]
        for entry in dictionaries:
            name, _, file = entry.rpartition("=")
            command += ["-d", f"{name}={self.root / 'dict' / file}" if name else str(self.root / "dict" / file)]
        finished = subprocess.run(command, capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
        if not log.exists():
            raise KlipperUnavailable(f"klippy wrote no log (exit {finished.returncode}): {finished.stderr[-2000:]}")
        return parse_log(log)

    def run_printer(self, printer, gcode: Path, work: Path | None = None) -> BatchRun:
        """Run ``gcode`` on the stock config of a printer profile (:data:`STOCK_CONFIGS`) with the
        profile's limits (:func:`printer_config`)."""
        stock = STOCK_CONFIGS[printer.name]
        text = printer_config(printer, (self.root / "config" / stock.file).read_text(encoding="utf-8"))
        return self.run(text, gcode, stock.dictionaries, work)


_EXITING = re.compile(r"^Exiting \(print time ([0-9.]+)s\)")
_UNKNOWN = re.compile(r'^Unknown command:"([^"]*)"')


def parse_log(log: Path) -> BatchRun:
    """A batch run read back from klippy's log: the print time of a complete run, the message that
    stopped an incomplete one, the unknown commands. Only what follows the MCU's configuration is
    the G-code's own (before it, klippy logs its config and start-up)."""
    lines = log.read_text(encoding="utf-8", errors="replace").splitlines()
    start = max((i for i, line in enumerate(lines) if line.startswith("Configured MCU")), default=-1) + 1
    if start == 0:  # klippy stopped before the G-code: a config or start-up error
        tail = [line for line in lines[-20:] if line.strip()]
        return BatchRun(False, None, "klippy did not start: " + (tail[-1] if tail else "empty log"), (), log)
    unknown: dict[str, None] = {}
    messages = []
    print_time = None
    for line in lines[start:]:
        if match := _EXITING.match(line):
            print_time = float(match.group(1))
        elif match := _UNKNOWN.match(line):
            unknown.setdefault(match.group(1).split()[0].upper() if match.group(1).strip() else "", None)
        elif line.strip() and not line.startswith(("See the ", "Stats ", "Dumping ")):
            messages.append(line.strip())
    # a shutdown (not a refused command) logs its reason just before Klipper's advice on it
    shutdown = next((i for i, line in enumerate(messages) if line.startswith("Once the underlying issue is corrected")), 0)
    reason = messages[shutdown - 1] if shutdown else (messages[0] if messages else "klippy stopped without a message")
    refused = None if print_time is not None else reason
    return BatchRun(print_time is not None, print_time, refused, tuple(unknown), log)


def main(argv: list[str] | None = None) -> int:
    from freeshell_fab.profiles.loader import load_printer

    parser = argparse.ArgumentParser(description="Run a G-code file through Klipper's batch mode with a printer profile's limits.")
    parser.add_argument("printer", choices=sorted(STOCK_CONFIGS), help="printer profile name")
    parser.add_argument("gcode", type=Path)
    parser.add_argument("--work", type=Path, default=None, help="folder for the Klipper copy, config and log")
    args = parser.parse_args(argv)
    work = args.work or Path(tempfile.mkdtemp(prefix="klippy-"))
    printer = load_printer(args.printer)
    result = Klippy(work).run_printer(printer, args.gcode, work)
    state = f"complete, print time {result.print_time_s:.1f} s" if result.completed else f"refused: {result.refused}"
    print(f"{printer.name} ({STOCK_CONFIGS[printer.name].file} + the profile's limits): {state}")
    if result.unknown_commands:
        print("unknown commands: " + ", ".join(result.unknown_commands))
    print(f"log: {result.log}")
    return 0 if result.completed else 1


if __name__ == "__main__":
    sys.exit(main())
