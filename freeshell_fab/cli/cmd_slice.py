"""``freeshell-fab slice``: mesh or layout -> plate -> toolpaths -> G-code (or a Bambu .gcode.3mf).

Runs every stage the input needs (a mesh is prepared and flattened, a ``layout.json`` is used as
is), each with its own progress bar on stderr. ``--keep`` writes the intermediate files next to the
output: ``<name>.target.obj``, ``<name>.layout.json``, ``<name>.plate.3mf``.

Example
-------
$ freeshell-fab slice mask.obj --profile x1-pla -o mask.gcode.3mf --keep
$ freeshell-fab slice layout.json --profile mk4-pla -o plate.gcode --json
"""

from __future__ import annotations

import json
from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer

from freeshell_fab.cli.options import (
    DEFAULT_PRESET,
    EdgeOpt,
    FacesOpt,
    JsonOpt,
    MaterialOpt,
    NoRemeshOpt,
    PrinterOpt,
    ProfileOpt,
    ProfilesDirOpt,
    ScaleOpt,
    SetOpt,
    SizeOpt,
    TemperatureOpt,
    mesh_options,
    profile_from_options,
)


class Flavor(str, Enum):
    marlin = "marlin"
    bambu = "bambu"


def register(app: typer.Typer) -> None:
    """Add the ``slice`` command to the app."""
    app.command("slice")(slice_command)


def _stem(output: Path) -> str:
    """``plate.gcode.3mf`` / ``plate.gcode`` -> ``plate``."""
    name = output.name
    for suffix in (".gcode.3mf", ".gcode"):
        if name.lower().endswith(suffix):
            return name[: -len(suffix)]
    return output.stem


def slice_command(
    source: Annotated[Path, typer.Argument(metavar="MESH|LAYOUT.json", help="Target shell (OBJ, STL, PLY, OFF, 3MF) or a layout.json from 'flatten'.")],
    output: Annotated[Path, typer.Option("--output", "-o", metavar="FILE", help="plate.gcode, or plate.gcode.3mf for a Bambu printer's SD card.")],
    flavor: Annotated[Optional[Flavor], typer.Option("--flavor", help="G-code flavour (default: the printer profile's).")] = None,
    keep: Annotated[bool, typer.Option("--keep", help="Also write the target mesh, layout and plate next to the output.")] = False,
    size: SizeOpt = None,
    scale: ScaleOpt = None,
    edge: EdgeOpt = None,
    faces: FacesOpt = None,
    no_remesh: NoRemeshOpt = False,
    profile: ProfileOpt = DEFAULT_PRESET,
    printer: PrinterOpt = None,
    material: MaterialOpt = None,
    set_: SetOpt = None,
    profiles_dir: ProfilesDirOpt = None,
    temperature: TemperatureOpt = None,
    json_: JsonOpt = False,
) -> None:
    """Slice a mesh or a layout into G-code: tiles at the coarse layer height, connectors as 0.06 mm
    concentric loops along their pull direction at 100 mm/s.

    Writes .gcode (Marlin or Bambu flavour) or .gcode.3mf (Bambu SD-card archive)."""
    from freeshell_fab.cli.progress import stage_progress, stderr_console
    from freeshell_fab.errors import LayoutError, MeshError
    from freeshell_fab.slicer import check_gcode_output

    resolved = profile_from_options(profile, printer, material, set_, profiles_dir, temperature)
    if flavor is not None and flavor.value != resolved.printer.flavor:
        resolved = resolved.model_copy(update={"printer": resolved.printer.model_copy(update={"flavor": flavor.value})})
    check_gcode_output(output, resolved)
    is_layout = source.suffix.lower() == ".json"
    if not source.is_file():
        error = LayoutError if is_layout else MeshError
        raise error(f"{source}: no such file")

    base = output.parent / _stem(output)
    if is_layout:
        from freeshell_fab.layout import load_layout

        layout = load_layout(source)
    else:
        from freeshell_fab.flatten import flatten_mesh
        from freeshell_fab.mesh import prepare_mesh, save_mesh

        with stage_progress("Mesh") as report:
            prepared = prepare_mesh(source, mesh_options(size, scale, edge, faces, no_remesh))
            report(1.0, f"{prepared.stats.faces} faces")
        if keep:
            save_mesh(f"{base}.target.obj", prepared.vertices, prepared.faces)
        with stage_progress("Flattening") as report:
            layout = flatten_mesh(prepared, resolved, progress=report)
    if keep:
        from freeshell_fab.layout import save_layout

        save_layout(layout, f"{base}.layout.json")

    from freeshell_fab.plate import build_plate, save_plate
    from freeshell_fab.slicer import save_gcode, slice_plate, write_gcode

    with stage_progress("Plate") as report:
        plate = build_plate(layout, resolved)
        report(1.0, f"{plate.metrics.tiles} tiles, {plate.metrics.connectors} connectors")
    if keep:
        save_plate(plate, f"{base}.plate.3mf")
    with stage_progress("Slicing") as report:
        toolpaths = slice_plate(plate, resolved, progress=report)
    with stage_progress("G-code") as report:
        program = write_gcode(toolpaths, resolved)
        save_gcode(program, output, resolved)
        report(1.0, f"{program.stats.lines} lines")

    stats = program.stats
    summary = {
        "output": str(output),
        "profile": resolved.name,
        "flavor": stats.flavor,
        "layers": stats.layers,
        "tile_layers": sum(layer.kind == "tile" for layer in toolpaths.layers),
        "connector_layers": sum(layer.kind == "connector" for layer in toolpaths.layers),
        "estimated_seconds": round(stats.estimated_seconds, 1),
        "filament_mm": round(stats.filament_mm, 1),
        "filament_g": round(stats.filament_g, 2),
        "extruded_mm3": round(stats.extruded_mm3, 1),
        "solid_volume_mm3": round(toolpaths.solid_volume_mm3, 1),
        "slicing_seconds": round(toolpaths.seconds, 3),
        "lines": stats.lines,
        "bbox_mm": [round(v, 2) for v in stats.bbox_mm],
    }
    if keep:
        summary["kept"] = [f"{base}.layout.json", f"{base}.plate.3mf"] + ([] if is_layout else [f"{base}.target.obj"])
    if json_:
        typer.echo(json.dumps(summary, indent=1))
    else:
        from freeshell_fab.slicer.gcode import format_duration

        stderr_console.print(
            f"{output}: {stats.layers} layers, estimated {format_duration(stats.estimated_seconds)}, "
            f"{stats.filament_mm / 1000:.2f} m / {stats.filament_g:.1f} g of {resolved.material.name}",
            highlight=False,
        )
