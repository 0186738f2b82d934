"""``freeshell-fab mesh`` and ``freeshell-fab example``: the mesh stage on its own.

``mesh`` loads, validates, scales and remeshes a mesh file, prints its statistics (a table, or
JSON with ``--json``) and writes the prepared mesh with ``-o``. ``example`` writes one of the
built-in target shells (``--list`` names them).

Example
-------
$ freeshell-fab mesh ../shared/meshes/face.obj --size 200 --faces 250 -o face.obj --json
$ freeshell-fab example mask -o mask.obj
$ freeshell-fab example --list
"""

from __future__ import annotations

import json
from contextlib import ExitStack
from pathlib import Path
from typing import Annotated, Optional

import typer

from freeshell_fab.cli.options import EdgeOpt, FacesOpt, JsonOpt, NoRemeshOpt, ScaleOpt, SizeOpt, mesh_options

_ROWS = [
    ("faces", "faces", "{}"),
    ("vertices", "vertices", "{}"),
    ("boundary_loops", "boundary loops", "{}"),
    ("mean_edge_mm", "mean edge (mm)", "{:.2f}"),
    ("edge_spread", "edge spread (std/mean)", "{:.3f}"),
    ("min_edge_mm", "shortest edge (mm)", "{:.2f}"),
    ("max_edge_mm", "longest edge (mm)", "{:.2f}"),
    ("area_mm2", "area (cm^2)", None),
    ("bbox_mm", "bounding box (mm)", None),
]


def register(app: typer.Typer) -> None:
    """Add the ``mesh`` and ``example`` commands to the app."""
    app.command("mesh")(mesh_command)
    app.command("example")(example_command)


def _print_stats(title: str, stats) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    table.add_column("statistic")
    table.add_column("value", justify="right")
    values = stats.model_dump()
    for key, label, fmt in _ROWS:
        value = values[key]
        if key == "area_mm2":
            text = f"{value / 100:.1f}"
        elif key == "bbox_mm":
            text = " x ".join(f"{x:.1f}" for x in value)
        else:
            text = fmt.format(value)
        table.add_row(label, text)
    Console().print(table)


def _check_output(output: Path | None) -> None:
    from freeshell_fab.errors import MeshError
    from freeshell_fab.mesh import FORMATS

    if output is not None and output.suffix.lower() not in FORMATS:
        raise MeshError(f"{output}: cannot write mesh format '{output.suffix}' (use {', '.join(FORMATS)})")


def mesh_command(
    mesh: Annotated[Path, typer.Argument(metavar="MESH", help="Target shell (OBJ, STL, PLY, OFF, 3MF); units mm unless --size/--scale.")],
    output: Annotated[Optional[Path], typer.Option("--output", "-o", metavar="OUT.obj", help="Write the prepared mesh (OBJ, STL, PLY, OFF or 3MF).")] = None,
    size: SizeOpt = None,
    scale: ScaleOpt = None,
    edge: EdgeOpt = None,
    faces: FacesOpt = None,
    no_remesh: NoRemeshOpt = False,
    json_: JsonOpt = False,
) -> None:
    """Load, check, scale and uniformly remesh a mesh; print face count, edge lengths, boundary loops."""
    from freeshell_fab.cli.progress import stage_progress
    from freeshell_fab.mesh import prepare_mesh, save_mesh

    options = mesh_options(size, scale, edge, faces, no_remesh)
    _check_output(output)
    with ExitStack() as stack:
        bar = []

        def report(fraction: float, message: str = "") -> None:
            # Start the bar at the first report, which comes after the file was validated, so
            # a bad mesh is one error line on stderr and nothing else.
            if not bar:
                bar.append(stack.enter_context(stage_progress("Mesh")))
            bar[0](fraction, message)

        prepared = prepare_mesh(mesh, options, progress=report)
    if output is not None:
        save_mesh(output, prepared.vertices, prepared.faces)
    if json_:
        typer.echo(json.dumps({"input": str(mesh), "output": str(output) if output else None,
                               "stats": prepared.stats.model_dump()}, indent=1))
    else:
        _print_stats(f"{mesh.name}" + (f" -> {output}" if output else ""), prepared.stats)


def example_command(
    name: Annotated[Optional[str], typer.Argument(metavar="NAME", help="hemisphere, hyperboloid, car, mask, wrist-brace, neck-brace, pipe or saddle.")] = None,
    output: Annotated[Optional[Path], typer.Option("--output", "-o", metavar="FILE", help="Where to write the shell (OBJ, STL, PLY, OFF or 3MF).")] = None,
    list_: Annotated[bool, typer.Option("--list", help="List the example names and exit.")] = False,
    json_: JsonOpt = False,
) -> None:
    """Write a built-in target shell at the paper's physical size (mm), generated from its formula."""
    from freeshell_fab.errors import MeshError
    from freeshell_fab.examples import DEVELOPABLE, EXAMPLES, PAPER_FACES, make_example

    if list_:
        for key, build in EXAMPLES.items():
            note = "developable, use with --no-remesh" if key in DEVELOPABLE else (
                f"paper: {PAPER_FACES[key]} faces" if key in PAPER_FACES else "remesh it")
            summary = (build.__doc__ or "").strip().splitlines()[0]
            typer.echo(f"{key:<12} {summary} [{note}]")
        return
    if name is None:
        raise MeshError(f"name an example ({', '.join(EXAMPLES)}) or use --list")
    if output is None:
        raise MeshError(f"example '{name}': give the output file with --output/-o FILE")
    _check_output(output)
    from freeshell_fab.mesh import mesh_stats, save_mesh

    V, F = make_example(name)
    save_mesh(output, V, F)
    stats = mesh_stats(V, F)
    if json_:
        typer.echo(json.dumps({"example": name, "output": str(output), "stats": stats.model_dump()}, indent=1))
    else:
        _print_stats(f"example {name} -> {output}", stats)
