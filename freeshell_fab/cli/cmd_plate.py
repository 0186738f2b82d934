"""``freeshell-fab plate``: layout (or mesh) -> the flat plate's printable solids.

A ``layout.json`` is used as is; a mesh is prepared and flattened first, as ``print`` does
(:mod:`freeshell_fab.pipeline`). Writes the plate as 3MF
(objects ``tiles`` and ``connectors``, for per-object layer heights in PrusaSlicer/OrcaSlicer) or
STL, optionally the folded preview, and prints the plate's metrics and checks (a table, or JSON).

Example
-------
$ freeshell-fab plate layout.json --profile x1-pla -o plate.3mf --folded folded.stl
$ freeshell-fab plate mask.obj --profile mk4-pla -o plate.stl --json
$ freeshell-fab plate layout.json -o plate.3mf --prusa plate.prusa.3mf   # for PrusaSlicer
$ freeshell-fab plate layout.json --profile mk4-pla --max-plate 120x120 -o plate.3mf   # parts for a small pot

A layout larger than the bed (or ``--max-plate``) is split into parts (``--layout-out`` saves the
split layout); the 3MF then holds one build item per plate. ``--json`` prints one schema for one
plate or several: ``parts``, ``joins`` and ``plates``, each with its number, parts and metrics.
"""

from __future__ import annotations

import json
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


def register(app: typer.Typer) -> None:
    """Add the ``plate`` command to the app."""
    app.command("plate")(plate_command)


def plate_command(
    source: Annotated[Path, typer.Argument(metavar="LAYOUT.json|MESH", help="A layout.json from 'flatten', or a target shell (OBJ, STL, PLY, OFF, 3MF).")],
    output: Annotated[Path, typer.Option("--output", "-o", metavar="FILE", help="plate.3mf (objects 'tiles' and 'connectors') or plate.stl.")],
    folded: Annotated[Optional[Path], typer.Option("--folded", metavar="FILE", help="Also write the folded preview (every tile at its 3D position), e.g. folded.stl.")] = None,
    prusa: Annotated[Optional[Path], typer.Option("--prusa", metavar="FILE", help="Also write a PrusaSlicer project (.3mf): one object with parts 'tiles' and 'connectors', fine layers in the connector band.")] = None,
    force: Annotated[bool, typer.Option("--force", help="Write the plate even if tiles overlap or it does not fit the bed, in one piece (for inspection).")] = False,
    layout_out: Annotated[Optional[Path], typer.Option("--layout-out", metavar="FILE", help="Also write the layout as used, with its parts when it was split to fit, e.g. split.layout.json.")] = None,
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
    """Build the flat plate: bevelled tiles, connectors in clearance slots, snap interlocks on cut
    linkages, centred on the printer's bed, with every check measured."""
    from freeshell_fab.cli.progress import stage_progress
    from freeshell_fab.errors import LayoutError, PlateError
    from freeshell_fab.pipeline import plate_layout, source_layout
    from freeshell_fab.plate import fold_tiles, save_plates, save_prusa_project

    for path in (output, folded):
        if path is not None and path.suffix.lower() not in (".3mf", ".stl"):
            raise PlateError(f"{path}: unknown output type '{path.suffix}'; use .3mf or .stl")
    if prusa is not None and prusa.suffix.lower() != ".3mf":
        raise PlateError(f"{prusa}: a PrusaSlicer project is a .3mf file")
    if layout_out is not None and layout_out.suffix.lower() != ".json":
        raise LayoutError(f"{layout_out}: a layout is written as .json")
    limit = max_plate(max_plate_)
    resolved = profile_from_options(profile, printer, material, set_, profiles_dir, temperature)
    layout = source_layout(source, mesh_options(size, scale, edge, faces, no_remesh), resolved, stage_progress)
    with stage_progress("Plate") as report:
        # --force shows the layout as it is, on one plate, even when it does not fit
        built = plate_layout(layout, resolved, limit, progress=report, strict=not force)
        plates = built.plates
        if len(plates) > 1 and (prusa is not None or output.suffix.lower() != ".3mf"):
            raise PlateError(f"{prusa if prusa is not None else output}: the layout is split over {len(plates)} plates; "
                             "write them as one .3mf (-o plate.3mf) and open that in the slicer")
        save_plates(plates, output)
        if folded is not None:
            _save_folded(fold_tiles(plates[0]) if len(plates) == 1 else fold_tiles(built.layout, resolved), folded)
        if prusa is not None:
            save_prusa_project(plates[0], resolved, prusa)
        if layout_out is not None:
            from freeshell_fab.layout import save_layout

            save_layout(built.layout, layout_out)
    if json_:
        typer.echo(json.dumps(built.summary(), indent=2))
    elif len(plates) == 1:
        _print_table(plates[0].metrics, output, folded, prusa)
    else:
        _print_plates(built.layout, plates, output)


def _save_folded(mesh, path: Path) -> None:
    from freeshell_fab.fileio import write_bytes_atomic

    write_bytes_atomic(path, mesh.export(file_type=path.suffix.lower().lstrip(".")))


def _print_plates(layout, plates, output: Path) -> None:
    """One row per plate of a split layout, then the snap order."""
    from rich.console import Console
    from rich.table import Table

    from freeshell_fab.flatten.parts_svg import snap_steps

    table = Table(title=f"plate -> {output}: {len(layout.split.parts)} parts on {len(plates)} plates")
    for column in ("plate", "parts", "tiles / connectors", "interlocks", "size on bed", "valid"):
        table.add_column(column)
    for plate in plates:
        m = plate.metrics
        table.add_row(str(plate.index), ", ".join(map(str, plate.parts)), f"{m.tiles} / {m.connectors}",
                      f"{m.interlocks} placed, {m.interlocks_skipped} skipped",
                      f"{m.size_mm[0]:.1f} x {m.size_mm[1]:.1f} mm", "yes" if m.valid else "NO")
    console = Console()
    console.print(table)
    for k, step in enumerate(snap_steps(layout), 1):
        console.print(f"  {k}. {step}", highlight=False)


def _print_table(metrics, output: Path, folded: Path | None, prusa: Path | None) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"plate -> {output}", show_header=False)
    table.add_column("metric", style="bold")
    table.add_column("value")
    m = metrics
    rows = [
        ("tiles / connectors", f"{m.tiles} / {m.connectors}"),
        ("interlocks", f"{m.interlocks} placed ({m.interlocks_shortened} shortened), {m.interlocks_skipped} skipped"),
        ("tile volume", f"{m.tile_volume_mm3:.1f} mm^3"),
        ("connector volume", f"{m.connector_volume_mm3:.1f} mm^3"),
        ("size on bed", f"{m.size_mm[0]:.1f} x {m.size_mm[1]:.1f} mm (bed {m.bed_mm[0]:g} x {m.bed_mm[1]:g}, rotated {m.rotation_deg:g} deg)"),
        ("connector band / slot", f"z {m.connector_band_mm[0]:g}-{m.connector_band_mm[1]:g} / {m.slot_mm[0]:g}-{m.slot_mm[1]:g} mm"),
        ("largest bevel", f"{m.max_bevel_deg:.2f} deg"),
        ("flat tile overlap", f"{m.flat_overlap_mm3:.4f} mm^3"),
        ("narrowest flat gap", f"{m.min_flat_gap_mm:.3f} mm ({m.narrow_gaps} linkages under 0.2 mm)"),
        ("connector clearance violation", f"{m.clearance_violation_mm3:.4f} mm^3"),
        ("folded side-face mismatch", f"{m.folded_face_error_mm:.2g} mm"),
        ("folded overlap", f"{m.folded_overlap_mm3:.4f} mm^3 (neighbour penetration {m.folded_penetration_mm:.2g} mm)"),
        ("valid solids", "yes" if m.valid else "NO"),
        ("build time", f"{m.seconds:.2f} s"),
    ]
    if folded is not None:
        rows.append(("folded preview", str(folded)))
    if prusa is not None:
        rows.append(("PrusaSlicer project", str(prusa)))
    for key, value in rows:
        table.add_row(key, value)
    Console().print(table)
