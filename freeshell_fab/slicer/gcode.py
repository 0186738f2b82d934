"""G-code writer: ordered toolpaths to a Marlin or Bambu G-code program.

``write_gcode(toolpaths, profile)`` fills the printer's start and end templates, then prints every
layer: viewer comments (``;LAYER_CHANGE``, ``;Z:``, ``;HEIGHT:``, ``;TYPE:Connector`` /
``;TYPE:Tile perimeter`` / ``;TYPE:Tile infill``; Bambu's ``; CHANGE_LAYER``, ``; Z_HEIGHT:``,
``; FEATURE:`` and ``M73 L`` as well), ``M73 P.. R..`` progress, fan and temperature changes after
the first layer, and the moves: absolute XYZ, absolute or relative E as ``printer.relative_e`` says,
E from the rounded-rectangle flow model, retract and z-hop on travels longer than
``retract_min_travel_mm`` and at layer changes, never extrusion during travel. The header gives the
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
from freeshell_fab.slicer.planner import MotionLimits, line_seconds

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
    """``3723`` -> ``'1h 2m 3s'``."""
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


def write_gcode(toolpaths, profile) -> GcodeProgram:
    """G-code for ``toolpaths`` (from :func:`freeshell_fab.slicer.slice_plate`) on ``profile``'s
    printer with its material: coordinates mm, feeds mm/min in the file (profile speeds mm/s),
    temperatures degrees C. Raises SliceError when a path leaves the bed, a temperature is outside
    the material's range, or a template uses an unknown placeholder.

    >>> profile = resolve_profile("mk4-pla")
    >>> toolpaths = slice_plate(build_plate(load_layout("layout.json"), profile), profile)
    >>> program = write_gcode(toolpaths, profile)
    >>> program.text.splitlines()[0]
    '; generated by freeshell-fab 0.1.0'
    """
    printer, material, process = profile.printer, profile.material, profile.process
    bambu = printer.flavor == "bambu"
    temps = _check_temperatures(material)
    if not toolpaths.layers:
        raise SliceError("the toolpaths have no layers to print")
    bounds = toolpaths.bounds_mm()
    _check_bed(printer, bounds, toolpaths.layers[-1].z_mm + printer.z_hop_mm)
    values = {
        **temps,
        "print_min_x": bounds[0], "print_min_y": bounds[1], "print_max_x": bounds[2], "print_max_y": bounds[3],
        "print_size_x": bounds[2] - bounds[0], "print_size_y": bounds[3] - bounds[1],
        "filament_diameter_mm": printer.filament_diameter_mm, "max_z_mm": printer.max_z_mm,
    }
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

    for layer in toolpaths.layers:
        out: list[str] = [";LAYER_CHANGE", f";Z:{layer.z_mm:.3f}", f";HEIGHT:{layer.height_mm:.3f}"]
        if bambu:
            out += ["; CHANGE_LAYER", f"; Z_HEIGHT: {layer.z_mm:.3f}", f"; LAYER_HEIGHT: {layer.height_mm:.3f}", f"M73 L{layer.index + 1}"]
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
        for path in layer.paths():
            # plain floats: paths are short, and numpy's per-call cost would dominate here
            pts = path.points.tolist()
            if path.closed:
                pts.append(pts[0])
            sx, sy = pts[0]
            distance = None if position is None else math.hypot(sx - position[0], sy - position[1])
            long_travel = distance is not None and distance > printer.retract_min_travel_mm
            if long_travel and not retracted and r_len > 0:
                out.append(f"G1 {e_word(-r_len)} {retract_f}")
                retracted, retracts = True, retracts + 1
            if long_travel and not hopped and hop > 0:
                out.append(f"G1 Z{layer.z_mm + hop:.3f} {travel_f}")
                hopped = True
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
