"""``freeshell-fab plate``: layout (or mesh) -> the flat plate's printable solids.

A ``layout.json`` is used as is; a mesh is prepared and flattened first. Writes the plate as 3MF
(objects ``tiles`` and ``connectors``, for per-object layer heights in PrusaSlicer/OrcaSlicer) or
STL, optionally the folded preview, and prints the plate's metrics and checks (a table, or JSON).

Example
-------
$ freeshell-fab plate layout.json --profile x1-pla -o plate.3mf --folded folded.stl
$ freeshell-fab plate mask.obj --profile mk4-pla -o plate.stl --json
$ freeshell-fab plate layout.json -o plate.3mf --prusa plate.prusa.3mf   # for PrusaSlicer
"""

from __future__ import annotations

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


def register(app: typer.Typer) -> None:
    """Add the ``plate`` command to the app."""
    app.command("plate")(plate_command)


def plate_command(
    source: Annotated[Path, typer.Argument(metavar="LAYOUT.json|MESH", help="A layout.json from 'flatten', or a target shell (OBJ, STL, PLY, OFF, 3MF).")],
    output: Annotated[Path, typer.Option("--output", "-o", metavar="FILE", help="plate.3mf (objects 'tiles' and 'connectors') or plate.stl.")],
    folded: Annotated[Optional[Path], typer.Option("--folded", metavar="FILE", help="Also write the folded preview (every tile at its 3D position), e.g. folded.stl.")] = None,
    prusa: Annotated[Optional[Path], typer.Option("--prusa", metavar="FILE", help="Also write a PrusaSlicer project (.3mf): one object with parts 'tiles' and 'connectors', fine layers in the connector band.")] = None,
    force: Annotated[bool, typer.Option("--force", help="Write the plate even if tiles overlap or it does not fit the bed (for inspection).")] = False,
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
    from freeshell_fab.errors import LayoutError, MeshError, PlateError

    for path in (output, folded):
        if path is not None and path.suffix.lower() not in (".3mf", ".stl"):
            raise PlateError(f"{path}: unknown output type '{path.suffix}'; use .3mf or .stl")
    if prusa is not None and prusa.suffix.lower() != ".3mf":
        raise PlateError(f"{prusa}: a PrusaSlicer project is a .3mf file")
    resolved = profile_from_options(profile, printer, material, set_, profiles_dir, temperature)
    is_layout = source.suffix.lower() == ".json"
    if not source.is_file():
        raise (LayoutError if is_layout else MeshError)(f"{source}: no such file")
    if is_layout:
        from freeshell_fab.layout import load_layout

        layout = load_layout(source)
    else:
        from freeshell_fab.flatten import flatten_mesh
        from freeshell_fab.mesh import prepare_mesh

        with stage_progress("Mesh") as report:
            prepared = prepare_mesh(source, mesh_options(size, scale, edge, faces, no_remesh))
            report(1.0, f"{prepared.stats.faces} faces")
        with stage_progress("Flattening") as report:
            layout = flatten_mesh(prepared, resolved, progress=report)

    from freeshell_fab.plate import build_plate, fold_tiles, save_plate, save_prusa_project

    with stage_progress("Plate") as report:
        plate = build_plate(layout, resolved, progress=report, strict=not force)
        save_plate(plate, output)
        if folded is not None:
            _save_folded(fold_tiles(plate), folded)
        if prusa is not None:
            save_prusa_project(plate, resolved, prusa)
    if json_:
        typer.echo(plate.metrics.model_dump_json(indent=2))
    else:
        _print_table(plate.metrics, output, folded, prusa)


def _save_folded(mesh, path: Path) -> None:
    from freeshell_fab.fileio import write_bytes_atomic

    write_bytes_atomic(path, mesh.export(file_type=path.suffix.lower().lstrip(".")))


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
