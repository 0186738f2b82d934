"""``freeshell-fab calibrate``: the paper's parameter-selection test prints and recording what was measured.

``gap-rate``, ``shrink`` and ``tile-speed`` write a labelled test print (``.gcode``, Bambu
``.gcode.3mf``, or the solids as ``.3mf`` / ``.stl``) and print what to heat, at what temperature,
for how long, and what to measure. ``record`` turns the measurements into the user's material
profile (or preset), so the next ``flatten`` uses them.

Example
-------
$ freeshell-fab calibrate gap-rate --profile x1-pla --rates 0.08:0.20:0.02 --groups G1,G2,G3 -o cal.gcode.3mf
$ freeshell-fab calibrate shrink --profile mk4-pla -o shrink.gcode
$ freeshell-fab calibrate record --material pla --test shrink -m 75:20.02:17.2 -m 80:20.0:16.4
"""

from __future__ import annotations

import json
from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer

from freeshell_fab.cli.options import (
    DEFAULT_PRESET,
    JsonOpt,
    MaterialOpt,
    PrinterOpt,
    ProfileOpt,
    ProfilesDirOpt,
    SetOpt,
    TemperatureOpt,
    profile_from_options,
)

calibrate_app = typer.Typer(
    help="Test prints for a new filament or printer (gap rate, shrink, tile speed) and recording the results.",
    no_args_is_help=True,
)

OutputOpt = Annotated[
    Path,
    typer.Option("--output", "-o", metavar="FILE", help="cal.gcode, cal.gcode.3mf (Bambu SD card), or the solids as cal.3mf / cal.stl."),
]
TileEdgeOpt = Annotated[
    Optional[float],
    typer.Option("--tile-edge", metavar="MM", help="Tile edge length in mm (default: the process's edge_length_mm, the product's tiles)."),
]


class Test(str, Enum):
    shrink = "shrink"
    gap_rate = "gap-rate"
    tile_speed = "tile-speed"


def register(app: typer.Typer) -> None:
    """Add the ``calibrate`` command group to the app."""
    app.add_typer(calibrate_app, name="calibrate")


def _check_output(output: Path, profile) -> None:
    """G-code outputs as for ``slice``; the solids (.3mf, .stl) as for ``plate``."""
    from freeshell_fab.errors import SliceError
    from freeshell_fab.slicer import check_gcode_output

    name = output.name.lower()
    if name.endswith(".gcode") or name.endswith(".gcode.3mf"):
        check_gcode_output(output, profile)
    elif not (name.endswith(".3mf") or name.endswith(".stl")):
        raise SliceError(f"{output}: unknown output type; use .gcode, .gcode.3mf, .3mf or .stl")


def _finish(calibration, output: Path, json_: bool) -> None:
    """Write the print, then show the units and the instructions (JSON with --json)."""
    from rich.table import Table

    from freeshell_fab.calibrate import save_calibration
    from freeshell_fab.cli.progress import stage_progress, stderr_console

    with stage_progress("Writing") as report:
        program = save_calibration(calibration, output)
        report(1.0, output.name)
    summary = {
        "output": str(output),
        "test": calibration.test,
        "profile": calibration.profile.name,
        "units": [
            {"label": " ".join(u.label), "group": u.group, "value": u.value, "settings": u.settings,
             "bbox_mm": [round(v, 2) for v in u.bbox_mm]}
            for u in calibration.units
        ],
        "instructions": calibration.instructions,
    }
    if program is not None:
        summary |= {"layers": program.stats.layers, "estimated_seconds": round(program.stats.estimated_seconds, 1),
                    "filament_g": round(program.stats.filament_g, 2)}
    if json_:
        typer.echo(json.dumps(summary, indent=1))
        return
    table = Table(title=f"{calibration.test}: {len(calibration.units)} units on {calibration.profile.printer.name}")
    keys = list(calibration.units[0].settings)
    for column in ("label", "group", "value", *keys):
        table.add_column(column, justify="right")
    for unit in calibration.units:
        table.add_row(" ".join(unit.label), unit.group, f"{unit.value:g}", *(f"{unit.settings[k]:g}" for k in keys))
    stderr_console.print(table)
    if program is not None:
        from freeshell_fab.progress import duration_text

        stderr_console.print(f"{output}: {program.stats.layers} layers, estimated "
                             f"{duration_text(program.stats.estimated_seconds)}, {program.stats.filament_g:.1f} g",
                             highlight=False)
    for line in calibration.instructions:
        typer.echo(line)


@calibrate_app.command("gap-rate")
def gap_rate_command(
    output: OutputOpt,
    rates: Annotated[Optional[str], typer.Option("--rates", metavar="START:STOP:STEP|LIST", help="Gap rates r = a/b to print, e.g. 0.08:0.20:0.02 or 0.1,0.14 (default: the material's rate at the bath temperature +-0.06 in steps of 0.02; 0.08:0.20:0.02 for PLA at 75 C).")] = None,
    groups: Annotated[str, typer.Option("--groups", metavar="LIST", help="Parameter sets: G1 (connector layer 0.06 mm, s 0.36 mm), G2 (0.06, 0.30), G3 (0.08, 0.30), or NAME=LAYER/S.")] = "G1,G2,G3",
    tile_edge: TileEdgeOpt = None,
    profile: ProfileOpt = DEFAULT_PRESET,
    printer: PrinterOpt = None,
    material: MaterialOpt = None,
    set_: SetOpt = None,
    profiles_dir: ProfilesDirOpt = None,
    temperature: TemperatureOpt = None,
    json_: JsonOpt = False,
) -> None:
    """Gap-rate units: two tiles and one connector each, one unit per rate and group, labelled
    with group and rate, printed exactly as a real plate's linkage."""
    from freeshell_fab.calibrate import gap_rate_print, parse_gap_groups, parse_rates
    from freeshell_fab.calibrate.sweeps import default_rates
    from freeshell_fab.cli.progress import stage_progress

    resolved = profile_from_options(profile, printer, material, set_, profiles_dir, temperature)
    _check_output(output, resolved)
    rate_values = parse_rates(rates) if rates is not None else default_rates(resolved)
    group_list = parse_gap_groups(groups)
    with stage_progress("Calibration") as report:
        calibration = gap_rate_print(resolved, rate_values, group_list, tile_edge, progress=report)
        report(1.0, f"{len(calibration.units)} units")
    _finish(calibration, output, json_)


@calibrate_app.command("shrink")
def shrink_command(
    output: OutputOpt,
    temperatures: Annotated[Optional[str], typer.Option("--temperatures", metavar="LIST", help="Bath temperatures to test, degrees C, one sheet each (default: Table 2's 70,75,80 and the process's bath temperature).")] = None,
    sheet: Annotated[float, typer.Option("--sheet", metavar="MM", help="Side of the square test sheets, mm (Table 2: 20).")] = 20.0,
    profile: ProfileOpt = DEFAULT_PRESET,
    printer: PrinterOpt = None,
    material: MaterialOpt = None,
    set_: SetOpt = None,
    profiles_dir: ProfilesDirOpt = None,
    temperature: TemperatureOpt = None,
    json_: JsonOpt = False,
) -> None:
    """Table 2's shrink test sheets: connector layers (0.06 mm at 100 mm/s) with every bead along
    x, one sheet per bath temperature, each on a labelled tab."""
    from freeshell_fab.calibrate import parse_numbers, shrink_print
    from freeshell_fab.calibrate.sweeps import default_temperatures
    from freeshell_fab.cli.progress import stage_progress

    resolved = profile_from_options(profile, printer, material, set_, profiles_dir, temperature)
    _check_output(output, resolved)
    temps = (parse_numbers(temperatures, "--temperatures", limit=12) if temperatures is not None
             else default_temperatures(resolved))
    with stage_progress("Calibration") as report:
        calibration = shrink_print(resolved, temps, sheet, progress=report)
        report(1.0, f"{len(calibration.units)} sheets")
    _finish(calibration, output, json_)


@calibrate_app.command("tile-speed")
def tile_speed_command(
    output: OutputOpt,
    speeds: Annotated[Optional[str], typer.Option("--speeds", metavar="START:STOP:STEP|LIST", help="Tile speeds to print, mm/s (default: 40 in steps of 20 up to 160 or the printer's max_print_speed_mm_s, whichever is lower).")] = None,
    groups: Annotated[Optional[str], typer.Option("--groups", metavar="LIST", help="Tile layer heights: G4-G8 (0.06, 0.12, 0.18, 0.24, 0.30 mm) or NAME=LAYER (default: the G4-G8 layers up to 75 % of the nozzle diameter).")] = None,
    tile_edge: TileEdgeOpt = None,
    profile: ProfileOpt = DEFAULT_PRESET,
    printer: PrinterOpt = None,
    material: MaterialOpt = None,
    set_: SetOpt = None,
    profiles_dir: ProfilesDirOpt = None,
    temperature: TemperatureOpt = None,
    json_: JsonOpt = False,
) -> None:
    """Tile-speed tiles: one tile per speed and layer height (the paper's G4-G8), labelled H (layer
    mm) and F (speed mm/s), to find the fastest setting whose tiles do not shrink."""
    from freeshell_fab.calibrate import parse_numbers, parse_tile_groups, tile_speed_print
    from freeshell_fab.calibrate.sweeps import default_tile_groups, default_tile_speeds
    from freeshell_fab.cli.progress import stage_progress

    resolved = profile_from_options(profile, printer, material, set_, profiles_dir, temperature)
    _check_output(output, resolved)
    speed_values = parse_numbers(speeds, "--speeds") if speeds is not None else default_tile_speeds(resolved)
    group_map = parse_tile_groups(groups) if groups is not None else default_tile_groups(resolved)
    with stage_progress("Calibration") as report:
        calibration = tile_speed_print(resolved, speed_values, group_map, tile_edge, progress=report)
        report(1.0, f"{len(calibration.units)} tiles")
    _finish(calibration, output, json_)


@calibrate_app.command("record")
def record_command(
    material: Annotated[str, typer.Option("--material", metavar="NAME", help="The material the prints were made of; its user copy gets the result.")],
    test: Annotated[Test, typer.Option("--test", help="Which calibration print was measured.")],
    measure: Annotated[list[str], typer.Option("--measure", "-m", metavar="VALUES", help="One measurement (repeatable): shrink TEMP:BEFORE:AFTER; gap-rate RATE:GAP (at --temperature) or TEMP:RATE:GAP, one per unit; tile-speed SPEED:LAYER:AFTER or SPEED:LAYER:BEFORE:AFTER (C, mm, mm/s).")],
    edge_before: Annotated[Optional[float], typer.Option("--edge-before", metavar="MM", help="tile-speed: edge length before heating when -m gives only AFTER (default: the process's edge_length_mm).")] = None,
    tolerance: Annotated[Optional[float], typer.Option("--tolerance", metavar="X", help="gap-rate: largest a' in mm that counts as closed (default 0); tile-speed: largest edge shrink that counts as none (default 0.005).")] = None,
    profile: ProfileOpt = DEFAULT_PRESET,
    printer: PrinterOpt = None,
    set_: SetOpt = None,
    profiles_dir: ProfilesDirOpt = None,
    temperature: TemperatureOpt = None,
    json_: JsonOpt = False,
) -> None:
    """Record what was measured after heating: writes the material's shrink rate (shrink), its rate
    and spread per bath temperature from which units closed and which stayed open (gap-rate), or the
    preset's tile speed and layer height (tile-speed) into the user profiles directory
    (--profiles-dir, else FREESHELL_PROFILES, else ~/.config/freeshell-fab/profiles)."""
    from freeshell_fab.calibrate.record import (
        parse_measurement,
        record_gap_rate,
        record_shrink,
        record_tile_speed,
        user_profiles_dir,
    )
    from freeshell_fab.cli.progress import stderr_console

    if not measure:
        from freeshell_fab.errors import ProfileError

        raise ProfileError("calibrate record: give at least one measurement with -m")
    fields = {"shrink": 3, "gap-rate": (2, 3), "tile-speed": (3, 4)}[test.value]
    values = [(text, parse_measurement(text, fields, test.value)) for text in measure]
    directory = user_profiles_dir(profiles_dir)
    if test is Test.shrink:
        result = record_shrink(material, values, directory)
    else:
        from freeshell_fab.profiles import resolve_profile

        # the bath temperature being recorded may lie outside the rates measured so far
        resolved = resolve_profile(profile, printer=printer, material=material, overrides=set_ or [],
                                   profiles_dir=directory, temperature_c=temperature, check_temperature=False)
        if test is Test.gap_rate:
            result = record_gap_rate(resolved, material, values, directory, 0.0 if tolerance is None else tolerance)
        else:
            edge = resolved.process.edge_length_mm if edge_before is None else edge_before
            result = record_tile_speed(resolved, material, values, edge, directory,
                                       0.005 if tolerance is None else tolerance)
    if json_:
        typer.echo(result.model_dump_json(indent=1))
        return
    for line in result.details:
        stderr_console.print(line, highlight=False)
    shown = ", ".join(f"{k} = {v}" for k, v in result.values.items())
    typer.echo(f"{result.written}: {shown}")
    typer.echo(f"next runs use it with --profiles-dir {directory} (or FREESHELL_PROFILES={directory})")
