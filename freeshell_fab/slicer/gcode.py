"""G-code writer: ordered toolpaths to a Marlin, Klipper or Bambu G-code program.

``write_gcode(toolpaths, profile)`` fills the printer's start and end templates, then prints every
layer: viewer comments (``;LAYER_CHANGE``, ``;Z:``, ``;HEIGHT:``, ``;TYPE:Connector`` /
``;TYPE:Tile perimeter`` / ``;TYPE:Tile infill``; Bambu's ``; CHANGE_LAYER``, ``; Z_HEIGHT:``,
``; FEATURE:`` and ``M73 L`` as well; Klipper's ``SET_PRINT_STATS_INFO`` layer numbers),
``M73 P.. R..`` progress, fan and temperature changes after the first layer, and the moves:
absolute XYZ, absolute or relative E as ``printer.relative_e`` says,
E from the rounded-rectangle flow model, retract and z-hop on travels longer than
``retract_min_travel_mm`` that leave the printed material (one over it is combed:
:func:`combed_travels`; the hop rides on the travel) and at layer changes, never extrusion during
travel. The header gives the
estimated print time (the written program planned as a firmware with the printer's limits plans
it, :mod:`.planner`), the filament length (mm) and weight (g).

Example
-------
>>> profile = resolve_profile("x1-pla")
>>> plate = build_plate(load_layout("layout.json"), profile)
>>> program = write_gcode(slice_plate(plate, profile), profile)
>>> program.stats.estimated_seconds > 0, program.text.count(";LAYER_CHANGE") == program.stats.layers
(True, True)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel

from freeshell_fab import __version__
from freeshell_fab.errors import SliceError
from freeshell_fab.slicer.flow import e_per_mm, filament_area_mm2
from freeshell_fab.slicer.paths import to_loops
from freeshell_fab.slicer.planner import MotionLimits, line_seconds
from freeshell_fab.slicer.travel import comb_routes, reflex_vertices, segments_clear

#: viewer type names (PrusaSlicer-style ``;TYPE:``) of the path kinds
TYPE_NAMES = {"connector": "Connector", "perimeter": "Tile perimeter", "infill": "Tile infill"}

#: lift (mm) above the finished plate before the end template runs, clear of the last layer
PARK_LIFT_MM = 10.0


class GcodeStats(BaseModel):
    """Summary of a G-code program: times in seconds, lengths in mm, weight in g, volume in mm^3."""

    flavor: str
    layers: int
    estimated_seconds: float
    filament_mm: float
    filament_g: float
    extruded_mm3: float
    lines: int
    retracts: int
    bbox_mm: tuple[float, float, float, float]


@dataclass
class GcodeProgram:
    """The G-code ``text`` with its ``stats`` and the plate ``footprint`` (CrossSection of the first
    layer, mm) and ``connector_footprint``, which the Bambu thumbnail draws."""

    text: str
    stats: GcodeStats
    footprint: object
    connector_footprint: object


def format_duration(seconds: float) -> str:
    """A print time as the G-code header writes it for the printer's screen and slicers that read
    it (PrusaSlicer's ``1h 2m 3s``); for people use :func:`freeshell_fab.progress.duration_text`.

    >>> format_duration(3723)
    '1h 2m 3s'
    """
    s = int(round(seconds))
    return f"{s // 3600}h {s % 3600 // 60}m {s % 60}s" if s >= 3600 else f"{s // 60}m {s % 60}s"


def _check_temperatures(material) -> dict[str, float]:
    """The four temperatures (degrees C), each checked against the material's range."""
    temps = {
        "nozzle_temp_c": material.nozzle_temp_c,
        "first_layer_nozzle_temp_c": material.first_layer_nozzle_temp_c or material.nozzle_temp_c,
        "bed_temp_c": material.bed_temp_c,
        "first_layer_bed_temp_c": (
            material.first_layer_bed_temp_c if material.first_layer_bed_temp_c is not None else material.bed_temp_c
        ),
    }
    for name, value in temps.items():
        range_name = "nozzle_temp_range_c" if "nozzle" in name else "bed_temp_range_c"
        lo, hi = getattr(material, range_name)
        if not lo <= value <= hi:
            raise SliceError(f"material '{material.name}': {name} {value:g} is outside {range_name} [{lo:g}, {hi:g}]")
    return temps


def _check_bed(printer, bounds: tuple[float, float, float, float], top_mm: float) -> None:
    """Every path must stay ``bed_margin_mm`` inside the bed, and the z-hop under ``max_z_mm``."""
    m = printer.bed_margin_mm
    xmin, ymin, xmax, ymax = bounds
    if printer.bed_shape == "circular":
        # bed centred on the origin, diameter bed_x_mm: check the bounding box corners
        radius = max(np.hypot(x, y) for x in (xmin, xmax) for y in (ymin, ymax))
        if radius > printer.bed_x_mm / 2 - m:
            raise SliceError(
                f"plate paths reach {radius:.1f} mm from the centre of the round {printer.name} bed "
                f"(radius {printer.bed_x_mm / 2:g} mm less its {m:g} mm margin)"
            )
    else:
        for axis, lo, hi, size in (("x", xmin, xmax, printer.bed_x_mm), ("y", ymin, ymax, printer.bed_y_mm)):
            if lo < m - 1e-6 or hi > size - m + 1e-6:
                raise SliceError(
                    f"plate paths span {axis} {lo:.1f}..{hi:.1f} mm, outside the {printer.name} bed "
                    f"{m:g}..{size - m:g} mm (bed 0..{size:g} mm less its {m:g} mm margin)"
                )
    if top_mm > printer.max_z_mm:
        raise SliceError(f"plate top with z-hop {top_mm:g} mm is above printer '{printer.name}' max_z_mm {printer.max_z_mm:g}")


def template_values(printer, temperatures: dict[str, float], bounds: tuple[float, float, float, float]) -> dict[str, float]:
    """Every start/end G-code placeholder's value (see :class:`~freeshell_fab.profiles.PrinterProfile`):
    the four ``temperatures`` (degrees C, as :func:`_check_temperatures` gives them), the print
    area ``bounds`` (xmin, ymin, xmax, ymax; mm) and its size, the filament diameter and max z (mm).

    >>> profile = resolve_profile("mk4-pla")
    >>> values = template_values(profile.printer, _check_temperatures(profile.material), (20, 30, 200, 180))
    >>> values["print_size_y"], values["nozzle_temp_c"], values["filament_diameter_mm"]
    (150, 220.0, 1.75)
    """
    xmin, ymin, xmax, ymax = bounds
    return {
        **temperatures,
        "print_min_x": xmin, "print_min_y": ymin, "print_max_x": xmax, "print_max_y": ymax,
        "print_size_x": xmax - xmin, "print_size_y": ymax - ymin,
        "filament_diameter_mm": printer.filament_diameter_mm, "max_z_mm": printer.max_z_mm,
    }


def fill_template(template: str, values: dict[str, float], printer_name: str, field: str) -> str:
    """Fill a start/end G-code template's ``{placeholders}`` (str.format syntax); an unknown one is a
    SliceError naming the printer profile and the field.

    >>> fill_template("M104 S{nozzle_temp_c:.0f}", {"nozzle_temp_c": 220.0}, "mk4", "start_gcode")
    'M104 S220'
    """
    try:
        return template.format_map(values)
    except KeyError as missing:
        known = ", ".join(sorted(values))
        raise SliceError(f"printer '{printer_name}': {field} uses unknown placeholder {{{missing.args[0]}}} (known: {known})") from None
    except (ValueError, IndexError) as bad:
        raise SliceError(f"printer '{printer_name}': {field} is not a valid template ({bad})") from None


def combed_travels(layer, material=None, min_mm: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """For each path of ``layer`` in print order, whether the travel to its start from the end of
    the path before runs over material (combing: it needs no retraction and no z-hop); only
    travels longer than ``min_mm`` are tested (a shorter one never retracts). Within an island:
    inside the island's outline, straight or bent once at a reflex vertex of its loops (only there
    can a bend help; :func:`.travel.comb_routes`). From one island to another: straight and inside
    ``material`` (a CrossSection, mm: what is printed up to the nozzle's height by the end of the
    layer, e.g. the layer's region and the connectors just printed to the same height; None:
    never). The first path of a layer is never combed. Returns the mask and the bend points (n, 2) mm (NaN where the
    route is straight or there is none).
    """
    paths, owner, outlines, vias = [], [], [], []
    for index, island in enumerate(layer.islands):
        paths += island.paths
        owner += [index] * len(island.paths)
        outlines.append(island.outline)
        vias.append(reflex_vertices([p.points for p in island.paths if p.closed]))
    owner = np.array(owner, dtype=np.int64)
    combed, via = np.zeros(len(paths), dtype=bool), np.full((len(paths), 2), np.nan)
    if len(paths) < 2:
        return combed, via
    starts = np.array([p.points[0] for p in paths])
    ends = np.array([p.points[0] if p.closed else p.points[-1] for p in paths])
    far = np.hypot(*(starts[1:] - ends[:-1]).T) > min_mm
    same = np.flatnonzero((owner[1:] == owner[:-1]) & far) + 1
    combed[same], via[same] = comb_routes(ends[same - 1], starts[same], owner[same], outlines, vias)
    other = np.flatnonzero((owner[1:] != owner[:-1]) & far) + 1
    if material is not None and len(other):
        combed[other] = segments_clear(ends[other - 1], starts[other], to_loops(material))
    return combed, via


def write_gcode(toolpaths, profile, optimise: bool = True) -> GcodeProgram:
    """G-code for ``toolpaths`` (from :func:`freeshell_fab.slicer.slice_plate`) on ``profile``'s
    printer with its material: coordinates mm, feeds mm/min in the file (profile speeds mm/s),
    temperatures degrees C. Raises SliceError when a path leaves the bed, a temperature is outside
    the material's range, or a template uses an unknown placeholder. With ``optimise`` (the
    default) a travel over printed material (:func:`combed_travels`) neither retracts nor hops,
    however long, and the z-hop of any other rides on the travel (lifting to mid-way, lowering to
    the end); without, every travel over ``retract_min_travel_mm`` retracts and hops
    with Z-only moves (the baseline of ``bench/travel.py``).

    >>> profile = resolve_profile("mk4-pla")
    >>> toolpaths = slice_plate(build_plate(load_layout("layout.json"), profile), profile)
    >>> program = write_gcode(toolpaths, profile)
    >>> program.text.splitlines()[0]
    '; generated by freeshell-fab 0.1.0'
    """
    printer, material, process = profile.printer, profile.material, profile.process
    bambu = printer.flavor == "bambu"
    # Klipper's print_stats shows the layer (Mainsail, Fluidd, Moonraker's API) only when told
    klipper = printer.flavor == "klipper"
    temps = _check_temperatures(material)
    if not toolpaths.layers:
        raise SliceError("the toolpaths have no layers to print")
    bounds = toolpaths.bounds_mm()
    _check_bed(printer, bounds, toolpaths.layers[-1].z_mm + printer.z_hop_mm)
    values = template_values(printer, temps, bounds)
    start = fill_template(printer.start_gcode, values, printer.name, "start_gcode")
    end = fill_template(printer.end_gcode, values, printer.name, "end_gcode")

    travel_f = f"F{printer.travel_speed_mm_s * 60:.0f}"
    retract_f = f"F{printer.retract_speed_mm_s * 60:.0f}"
    r_len, hop = printer.retract_length_mm, printer.z_hop_mm
    fan = round(255 * material.fan_speed_percent / 100)
    fan_on = f"M106 P1 S{fan}" if bambu else f"M106 S{fan}"
    relative = printer.relative_e

    e_total = 0.0  # filament fed, mm (the absolute E axis)
    filament = 0.0
    retracts = 0
    position = None
    retracted = False
    blocks: list[list[str]] = []

    def e_word(delta: float) -> str:
        nonlocal e_total
        e_total += delta
        return f"E{delta:.5f}" if relative else f"E{e_total:.5f}"

    connectors_at: dict[float, object] = {}  # connector regions by top height (mm)
    for layer in toolpaths.layers:
        out: list[str] = [";LAYER_CHANGE", f";Z:{layer.z_mm:.3f}", f";HEIGHT:{layer.height_mm:.3f}"]
        if bambu:
            out += ["; CHANGE_LAYER", f"; Z_HEIGHT: {layer.z_mm:.3f}", f"; LAYER_HEIGHT: {layer.height_mm:.3f}", f"M73 L{layer.index + 1}"]
        if klipper:
            out.append(f"SET_PRINT_STATS_INFO CURRENT_LAYER={layer.index + 1}")
        if layer.index == 1:
            out.append(fan_on)
            if temps["nozzle_temp_c"] != temps["first_layer_nozzle_temp_c"]:
                out.append(f"M104 S{temps['nozzle_temp_c']:.0f}")
            if temps["bed_temp_c"] != temps["first_layer_bed_temp_c"]:
                out.append(f"M140 S{temps['bed_temp_c']:.0f}")
        if not retracted and r_len > 0 and position is not None:
            out.append(f"G1 {e_word(-r_len)} {retract_f}")
            retracted, retracts = True, retracts + 1
        if position is not None:
            out.append(f"G1 Z{layer.z_mm + hop:.3f} {travel_f}")
        # above the layer: lifted here, or wherever the start template left the nozzle
        hopped = True
        kind = None
        paths = layer.paths()
        # a tile layer in the connector band tops out with the connectors printed just before it
        top = round(layer.z_mm, 6)
        if layer.kind == "connector":
            connectors_at[top] = layer.region
        printed = layer.region + connectors_at[top] if layer.kind == "tile" and top in connectors_at else layer.region
        if optimise:
            combed, bends = combed_travels(layer, printed, printer.retract_min_travel_mm)
        else:
            combed, bends = np.zeros(len(paths), dtype=bool), np.full((len(paths), 2), np.nan)
        for path, on_island, bend in zip(paths, combed.tolist(), bends.tolist()):
            # plain floats: paths are short, and numpy's per-call cost would dominate here
            pts = path.points.tolist()
            if path.closed:
                pts.append(pts[0])
            sx, sy = pts[0]
            distance = None if position is None else math.hypot(sx - position[0], sy - position[1])
            far = distance is not None and distance > printer.retract_min_travel_mm
            long_travel = far and not on_island
            if long_travel and not retracted and r_len > 0:
                out.append(f"G1 {e_word(-r_len)} {retract_f}")
                retracted, retracts = True, retracts + 1
            if long_travel and not hopped and hop > 0 and optimise:
                # the lift rides on the travel (up to mid-way, down to the end): no Z-only moves
                mx, my = (position[0] + sx) / 2.0, (position[1] + sy) / 2.0
                out += [f"G0 X{mx:.3f} Y{my:.3f} Z{layer.z_mm + hop:.3f} {travel_f}",
                        f"G0 X{sx:.3f} Y{sy:.3f} Z{layer.z_mm:.3f} {travel_f}"]
            else:
                if long_travel and not hopped and hop > 0:
                    out.append(f"G1 Z{layer.z_mm + hop:.3f} {travel_f}")
                    hopped = True
                if far and on_island and bend[0] == bend[0]:  # bent round a notch (NaN: straight)
                    out.append(f"G0 X{bend[0]:.3f} Y{bend[1]:.3f} {travel_f}")
                out.append(f"G0 X{sx:.3f} Y{sy:.3f} {travel_f}")
            if hopped:
                out.append(f"G1 Z{layer.z_mm:.3f} {travel_f}")
                hopped = False
            if retracted:
                out.append(f"G1 {e_word(r_len)} {retract_f}")
                retracted = False
            if path.kind != kind:
                kind = path.kind
                out.append(f";TYPE:{TYPE_NAMES[kind]}")
                if bambu:
                    out.append(f"; FEATURE: {TYPE_NAMES[kind]}")
            flow = e_per_mm(path.width_mm, layer.height_mm, printer.filament_diameter_mm)
            first = len(out)
            before = e_total
            px, py = sx, sy
            for x, y in pts[1:]:
                de = math.hypot(x - px, y - py) * flow
                e_total += de
                out.append(f"G1 X{x:.3f} Y{y:.3f} E{de if relative else e_total:.5f}")
                px, py = x, y
            out[first] += f" F{path.speed_mm_s * 60:.0f}"
            filament += e_total - before
            position = pts[-1]
        blocks.append(out)

    prelude = [";START_GCODE", start.rstrip("\n"), ";END_START_GCODE", "G90", "M83" if relative else "M82", "G92 E0",
               "M106 P1 S0" if bambu else "M107"]
    if klipper:
        prelude.append(f"SET_PRINT_STATS_INFO TOTAL_LAYER={len(blocks)}")
    finale = ["G1 " + e_word(-r_len) + " " + retract_f if r_len > 0 and not retracted else "",
              f"G1 Z{min(toolpaths.layers[-1].z_mm + PARK_LIFT_MM, printer.max_z_mm):.3f} {travel_f}",
              "M107" if not bambu else "M106 P1 S0", "M73 P100 R0", ";END_GCODE", end.rstrip("\n")]
    finale = [f for f in finale if f]
    # the time of the program as written, start and end templates too; each layer then begins
    # with the progress a printer shows (M73 moves nothing, so adding it changes no time)
    body = "\n".join(prelude + [line for block in blocks for line in block] + finale)
    seconds = line_seconds(body, MotionLimits.from_printer(printer), f"the G-code for printer '{printer.name}'")
    total = float(seconds.sum())
    first = "\n".join(prelude).count("\n") + 1 + np.concatenate([[0], np.cumsum([len(b) for b in blocks])[:-1]])
    elapsed = np.concatenate([[0.0], np.cumsum(seconds)])[first]
    for block, done in zip(blocks, elapsed):
        block.insert(0, f"M73 P{int(100 * done / total) if total else 0} R{int(round((total - done) / 60))}")
    grams = filament * filament_area_mm2(printer.filament_diameter_mm) * material.density_g_cm3 / 1000.0
    extruded = filament * filament_area_mm2(printer.filament_diameter_mm)
    header = [
        f"; generated by freeshell-fab {__version__}",
        f"; profile = {profile.name} (printer {printer.name}, flavor {printer.flavor}, material {material.name})",
        f"; estimated printing time (normal mode) = {format_duration(total)}",
        f"; estimated printing time seconds = {total:.0f}",
        f"; filament used [mm] = {filament:.2f}",
        f"; filament used [cm3] = {extruded / 1000:.3f}",
        f"; filament used [g] = {grams:.2f}",
        f"; total layers count = {len(blocks)}",
        f"; layer heights: first {process.first_layer_height_mm:g} mm, tile {process.tile_layer_height_mm:g} mm, "
        f"connector {process.connector_layer_height_mm:g} mm",
        f"; extrusion: {'relative' if relative else 'absolute'} E, line width {toolpaths.line_width_mm:g} mm",
    ]
    if bambu:
        header = ["; HEADER_BLOCK_START", *header,
                  f"; model printing time: {format_duration(total)}; total estimated time: {format_duration(total)}",
                  f"; total layer number: {len(blocks)}",
                  f"; total filament length [mm] : {filament:.2f}",
                  f"; total filament weight [g] : {grams:.2f}",
                  "; HEADER_BLOCK_END"]
    lines = header + prelude + [line for block in blocks for line in block] + finale
    text = "\n".join(lines) + "\n"
    stats = GcodeStats(
        flavor=printer.flavor, layers=len(blocks), estimated_seconds=total, filament_mm=filament,
        filament_g=grams, extruded_mm3=extruded, lines=len(lines), retracts=retracts,
        bbox_mm=tuple(float(v) for v in bounds),
    )
    first_tile = next(layer for layer in toolpaths.layers if layer.kind == "tile")
    connector = next((layer for layer in toolpaths.layers if layer.kind == "connector"), None)
    return GcodeProgram(text, stats, first_tile.region, connector.region if connector else None)
