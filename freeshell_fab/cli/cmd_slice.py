"""``freeshell-fab slice``: mesh or layout -> plate -> toolpaths -> G-code (or a Bambu .gcode.3mf).

Runs every stage the input needs through :mod:`freeshell_fab.pipeline`, as ``print`` does (a mesh
is prepared at the profile's edge, or the nearest whose tiles can join, and flattened; a
``layout.json`` is used as is), each with its own progress bar on stderr. ``--keep`` writes the intermediate files next to the
output: ``<name>.target.obj``, ``<name>.layout.json``, ``<name>.plate.3mf``. A layout larger than the
bed (or ``--max-plate``) is split into parts on several plates: ``-o mask.gcode`` then writes
``mask1.gcode``, ``mask2.gcode``, ... and ``-o mask.gcode.3mf`` one archive with every plate.
``--json`` prints one schema for one plate or several (``plates``, one entry each).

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
    klipper = "klipper"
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

    Writes .gcode (Marlin, Klipper or Bambu flavour) or .gcode.3mf (Bambu SD-card archive)."""
    from freeshell_fab.cli.progress import stage_progress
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
    kept = [f"{base}.layout.json", f"{base}.plate.3mf"] + ([] if is_layout_file(source) else [f"{base}.target.obj"])
    summary = _summary(sliced, written, built, resolved, kept if keep else None)
    if json_:
        typer.echo(json.dumps(summary, indent=1))
    else:
        _print_summary(summary, resolved)


def _summary(sliced, written: list[str], built, profile, kept: list[str] | None) -> dict:
    """What the slice wrote, one schema for any number of plates: the files, the parts and joins,
    per plate its file (and member of a .gcode.3mf), layers, estimated time (s), filament (mm, g),
    volumes (mm^3), slicing time (s), G-code lines and bounding box (mm); the totals."""
    plates = []
    for k, plate in enumerate(sliced, 1):
        file = written[0] if len(written) == 1 else written[k - 1]
        metrics = plate.metrics()
        plates.append({
            "plate": k, "file": file,
            "member": f"Metadata/plate_{k}.gcode" if file.lower().endswith(".gcode.3mf") else None,
            "layers": metrics["layers"], "tile_layers": metrics["tile_layers"], "connector_layers": metrics["connector_layers"],
            "estimated_seconds": round(metrics["estimated_seconds"], 1), "filament_mm": round(metrics["filament_mm"], 1),
            "filament_g": round(metrics["filament_g"], 2), "extruded_mm3": round(metrics["extruded_mm3"], 1),
            "solid_volume_mm3": round(metrics["solid_volume_mm3"], 1), "slicing_seconds": round(metrics["slicing_seconds"], 3),
            "lines": metrics["lines"], "bbox_mm": [round(v, 2) for v in metrics["bbox_mm"]],
        })
    summary = {"outputs": written, "profile": profile.name, "flavor": profile.printer.flavor,
               "parts": built.parts, "joins": built.joins, "plates": plates,
               "estimated_seconds": round(sum(p.program.stats.estimated_seconds for p in sliced), 1),
               "filament_g": round(sum(p.program.stats.filament_g for p in sliced), 2)}
    if kept is not None:
        summary["kept"] = kept
    return summary


def _print_summary(summary: dict, profile) -> None:
    """One line per plate on stderr (file, layers, time, filament), and the totals for several."""
    from freeshell_fab.cli.progress import stderr_console
    from freeshell_fab.progress import duration_text

    several = len(summary["plates"]) > 1
    for plate in summary["plates"]:
        where = f"{plate['file']} ({plate['member']})" if several and plate["member"] else plate["file"]
        stderr_console.print(f"{'plate ' + str(plate['plate']) + ': ' if several else ''}{where}: {plate['layers']} layers, "
                             f"estimated {duration_text(plate['estimated_seconds'])}, {plate['filament_mm'] / 1000:.2f} m / "
                             f"{plate['filament_g']:.1f} g of {profile.material.name}", highlight=False)
    if several:
        stderr_console.print(f"{summary['parts']} parts, {summary['joins']} joins to snap after heating; total "
                             f"{duration_text(summary['estimated_seconds'])}, {summary['filament_g']:.1f} g", highlight=False)
