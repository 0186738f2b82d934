"""``freeshell-fab slice``: mesh or layout -> plate -> toolpaths -> G-code (or a Bambu .gcode.3mf).

Runs every stage the input needs (a mesh is prepared and flattened, a ``layout.json`` is used as
is), each with its own progress bar on stderr. ``--keep`` writes the intermediate files next to the
output: ``<name>.target.obj``, ``<name>.layout.json``, ``<name>.plate.3mf``. A layout larger than the
bed (or ``--max-plate``) is split into parts on several plates: ``-o mask.gcode`` then writes
``mask1.gcode``, ``mask2.gcode``, ... and ``-o mask.gcode.3mf`` one archive with every plate.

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
    MaxPlateOpt,
    NoRemeshOpt,
    PrinterOpt,
    ProfileOpt,
    ProfilesDirOpt,
    ScaleOpt,
    SetOpt,
    SizeOpt,
    TemperatureOpt,
    max_plate,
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
    max_plate_: MaxPlateOpt = None,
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
    from freeshell_fab.pipeline import is_layout_file, plate_layout, slice_plates, source_layout
    from freeshell_fab.plate import save_plates
    from freeshell_fab.slicer import check_gcode_output, save_gcode_plates

    resolved = profile_from_options(profile, printer, material, set_, profiles_dir, temperature)
    if flavor is not None and flavor.value != resolved.printer.flavor:
        resolved = resolved.model_copy(update={"printer": resolved.printer.model_copy(update={"flavor": flavor.value})})
    check_gcode_output(output, resolved)
    limit = max_plate(max_plate_)
    base = output.parent / _stem(output)
    layout = source_layout(source, mesh_options(size, scale, edge, faces, no_remesh), resolved, stage_progress,
                           target_path=f"{base}.target.obj" if keep else None)
    with stage_progress("Plate") as report:
        built = plate_layout(layout, resolved, limit, progress=report)
        plates = built.plates
        report(1.0, f"{sum(p.metrics.tiles for p in plates)} tiles, {sum(p.metrics.connectors for p in plates)} connectors"
                    + (f" on {len(plates)} plates" if len(plates) > 1 else ""))
    if keep:
        from freeshell_fab.layout import save_layout

        save_layout(built.layout, f"{base}.layout.json")
        save_plates(plates, f"{base}.plate.3mf")
    with stage_progress("Slicing") as report:
        sliced = slice_plates(plates, resolved, progress=report)
    with stage_progress("G-code") as report:
        programs = [s.program for s in sliced]
        written = save_gcode_plates(programs, output, resolved)
        report(1.0, f"{sum(p.stats.lines for p in programs)} lines")
    is_layout = is_layout_file(source)
    if len(plates) > 1:
        _multi_summary(programs, written, built.layout, json_, keep, base, is_layout)
        return
    program, toolpaths = sliced[0].program, sliced[0].toolpaths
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
        from freeshell_fab.progress import duration_text

        stderr_console.print(
            f"{output}: {stats.layers} layers, estimated {duration_text(stats.estimated_seconds)}, "
            f"{stats.filament_mm / 1000:.2f} m / {stats.filament_g:.1f} g of {resolved.material.name}",
            highlight=False,
        )


def _multi_summary(programs, written: list[str], layout, json_: bool, keep: bool, base: Path, is_layout: bool) -> None:
    """What a multi-plate slice wrote: per plate its file, time and filament, and the totals."""
    from freeshell_fab.cli.progress import stderr_console
    from freeshell_fab.progress import duration_text

    plates = [{"plate": k, "file": written[0] if len(written) == 1 else written[k - 1],
               "member": f"Metadata/plate_{k}.gcode" if len(written) == 1 else None,
               "layers": p.stats.layers, "estimated_seconds": round(p.stats.estimated_seconds, 1),
               "filament_g": round(p.stats.filament_g, 2), "lines": p.stats.lines,
               "bbox_mm": [round(v, 2) for v in p.stats.bbox_mm]} for k, p in enumerate(programs, 1)]
    summary = {"outputs": written, "parts": len(layout.split.parts), "joins": len(layout.split.joins), "plates": plates,
               "estimated_seconds": round(sum(p.stats.estimated_seconds for p in programs), 1),
               "filament_g": round(sum(p.stats.filament_g for p in programs), 2)}
    if keep:
        summary["kept"] = [f"{base}.layout.json", f"{base}.plate.3mf"] + ([] if is_layout else [f"{base}.target.obj"])
    if json_:
        typer.echo(json.dumps(summary, indent=1))
        return
    for plate in plates:
        where = f"{plate['file']} ({plate['member']})" if plate["member"] else plate["file"]
        stderr_console.print(f"plate {plate['plate']}: {where}, {plate['layers']} layers, estimated "
                             f"{duration_text(plate['estimated_seconds'])}, {plate['filament_g']:.1f} g", highlight=False)
    stderr_console.print(f"{summary['parts']} parts, {summary['joins']} joins to snap after heating; total "
                         f"{duration_text(summary['estimated_seconds'])}, {summary['filament_g']:.1f} g", highlight=False)
