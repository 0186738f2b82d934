"""``freeshell-fab flatten``: target mesh -> ``layout.json`` (and an SVG picture of it).

Prepares the mesh (scale; remesh at the profile's edge, or the nearest whose tiles can join, as
``print`` does: :func:`~freeshell_fab.pipeline.prepare_target`), flattens it with the profile's
material rate at the bath temperature and designs it to close at the heat temperature
(:mod:`~freeshell_fab.flatten.closing`; not with ``--shrink-rate``), writes the layout, prints the
metrics as a table (or JSON with ``--json``). A
``layout.json`` given instead of a mesh is not flattened again: its metrics are printed and
``--svg`` draws it.

If some retained linkage still needs more shrink than the material gives (or tiles overlap), the
layout is written anyway, for inspection, and the command exits 2 with a one-line message.
``--time-limit S`` bounds the flattening (default: 120 s, more for meshes beyond 12k faces):
when it runs out, the best layout so far is written and reported, with what was not finished.
``--json`` gives the flattening's own ``seconds`` in its metrics and the command's
``startup_seconds`` (interpreter and imports) and ``mesh_seconds`` beside them.

Example
-------
$ freeshell-fab flatten mask.obj --profile x1-pla --faces 241 -o mask.layout.json --svg mask.svg
$ freeshell-fab flatten mask.layout.json --svg mask.svg --json
"""

from __future__ import annotations

import json
import time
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

#: metrics shown in the table, with their labels and formats
_ROWS = [
    ("faces", "tiles", "{}"),
    ("linkages", "linkages", "{}"),
    ("retained", "connectors (retained)", "{}"),
    ("cut", "cut linkages", "{}"),
    ("mean_gap_mm", "mean gap (mm)", "{:.3f}"),
    ("min_gap_mm", "min gap (mm)", "{:.3f}"),
    ("max_gap_mm", "max gap (mm)", "{:.3f}"),
    ("required_shrink_min", "required shrink min", "{:.4f}"),
    ("required_shrink_mean", "required shrink mean", "{:.4f}"),
    ("required_shrink_max", "required shrink max", "{:.4f}"),
    ("shrink_violations", "linkages beyond the rate", "{}"),
    ("max_congruence_error_mm", "max congruence error (mm)", "{:.2e}"),
    ("overlapping_pairs", "overlapping tile pairs", "{}"),
    ("connected", "connected", "{}"),
    ("bevel_violations", "bevel clearance violations", "{}"),
    ("seam_cuts", "linkages cut as seams", "{}"),
    ("joinable_groups", "tile groups joinable within the rate", "{}"),
    ("trials", "flattenings tried (seam levels x cutting rates)", "{}"),
    ("seconds", "flattening time (s)", "{:.3f}"),
    ("cpu_seconds", "flattening CPU time (s)", "{:.3f}"),
    ("time_limit_s", "time limit (s)", "{:g}"),
]


def register(app: typer.Typer) -> None:
    """Add the ``flatten`` command to the app."""
    app.command("flatten")(flatten_command)


def _print_table(layout, source: Path) -> None:
    from rich.console import Console
    from rich.table import Table

    params, metrics = layout.params, layout.metrics
    table = Table(title=f"{source.name}: shrink rate {params.get('shrink_rate', 0):.3f}, "
                        f"target gap {params.get('target_gap_mm', 0):.3f} mm")
    table.add_column("metric")
    table.add_column("value", justify="right")
    for key, label, fmt in _ROWS:
        if key in metrics:
            table.add_row(label, fmt.format(metrics[key]))
    closing = metrics.get("closing")
    if closing:  # the closing design (flatten/closing.py)
        for label, value in (
            ("designed for the bath (C)", f"{closing['design_temperature_c']:g}"),
            ("heat at (C)", f"{closing['heat_temperature_c']:g} +-{closing['bath_tolerance_c']:g}"),
            (f"all close: as flattened, heated at {closing['design_temperature_c']:g} C", f"{closing['probability_design_bath']:.1%}"),
            (f"all close: as flattened, heated at {closing['heat_temperature_c']:g} C", f"{closing['probability_heated']:.1%}"),
            (f"all close: designed to close, heated at {closing['heat_temperature_c']:g} C", f"{closing['probability']:.1%}"),
            ("linkages with margins", f"{closing['tightened']}"),
            ("cut edges added for closing", f"{closing['cuts_added']}"),
        ):
            table.add_row(label, value)
    Console().print(table)


def flatten_command(
    source: Annotated[Path, typer.Argument(metavar="MESH|LAYOUT.json", help="Target shell (OBJ, STL, PLY, OFF, 3MF), or a layout.json to report on and draw.")],
    output: Annotated[Optional[Path], typer.Option("--output", "-o", metavar="LAYOUT.json", help="Where to write the layout (required for a mesh).")] = None,
    svg: Annotated[Optional[Path], typer.Option("--svg", metavar="FILE.svg", help="Also draw the layout: tiles, connectors coloured by required shrink, cut linkages dashed.")] = None,
    shrink_rate: Annotated[Optional[float], typer.Option("--shrink-rate", metavar="R", help="Connector shrink rate to design for (default: the material's at the bath temperature, then designed to close at the heat temperature; a rate given is flattened as it is).")] = None,
    cutting_rate: Annotated[Optional[float], typer.Option("--cutting-rate", metavar="C", help="Auto-cutting rate c in [0, 1] (default: the process profile's, 0.1).")] = None,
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
    time_limit: Annotated[Optional[float], typer.Option("--time-limit", metavar="S", help="Stop the flattening after S seconds with the best layout so far (default: 120, more beyond 12k faces).")] = None,
    json_: JsonOpt = False,
) -> None:
    """Flatten a curved mesh into rigid tiles joined by shrinking connectors: writes layout.json."""
    from freeshell_fab.errors import LayoutError, MeshError, ProfileError
    from freeshell_fab.flatten.targets import unjoinable_advice

    is_layout = source.suffix.lower() == ".json"
    if not source.is_file():
        raise (LayoutError if is_layout else MeshError)(f"{source}: no such file")
    if shrink_rate is not None and not 0.0 < shrink_rate < 1.0:
        raise ProfileError(f"--shrink-rate {shrink_rate:g} is outside 0 < R < 1")
    if cutting_rate is not None and not 0.0 <= cutting_rate <= 1.0:
        raise ProfileError(f"--cutting-rate {cutting_rate:g} is outside 0 <= C <= 1")
    if svg is not None and svg.suffix.lower() != ".svg":
        raise LayoutError(f"{svg}: --svg needs a .svg file name")
    if time_limit is not None and not time_limit > 0.0:
        raise ProfileError(f"--time-limit {time_limit:g} is not above 0 seconds")

    timing = {}
    if is_layout:
        from freeshell_fab.layout import load_layout

        layout = load_layout(source)
    else:
        if output is None:
            raise LayoutError(f"{source}: flattening a mesh needs --output/-o LAYOUT.json")
        if output.suffix.lower() != ".json":
            raise LayoutError(f"{output}: the layout is JSON; name it *.json")
        resolved = profile_from_options(profile, printer, material, set_, profiles_dir, temperature)
        rate = resolved.shrink_rate() if shrink_rate is None else shrink_rate
        if not 0.0 < rate < 1.0:
            raise ProfileError(f"profile '{resolved.name}': usable shrink rate {rate:g} is not above 0")
        import igl  # noqa: F401  (the flattening's libraries load in the start-up, not in its seconds)

        from freeshell_fab.cli import startup_seconds
        from freeshell_fab.cli.progress import stage_progress
        from freeshell_fab.flatten import flatten_mesh
        from freeshell_fab.layout import save_layout
        from freeshell_fab.pipeline import prepare_target

        timing["startup_seconds"] = startup_seconds()
        start = time.perf_counter()
        with stage_progress("Mesh") as report:
            prepared = prepare_target(source, mesh_options(size, scale, edge, faces, no_remesh), resolved, report).prepared
            report(1.0, f"{prepared.stats.faces} faces")
        timing["mesh_seconds"] = time.perf_counter() - start
        with stage_progress("Flattening") as report:
            layout = flatten_mesh(prepared, resolved, shrink_rate=shrink_rate, cutting_rate=cutting_rate, progress=report,
                                  time_limit_s=time_limit)
        save_layout(layout, output)

    if svg is not None:
        from freeshell_fab.flatten.svg import save_layout_svg

        save_layout_svg(layout, svg)
    if json_:
        typer.echo(json.dumps({"output": str(output or source), "svg": str(svg) if svg else None, **timing,
                               "params": layout.params, "metrics": layout.metrics}, indent=1))
    else:
        _print_table(layout, source)

    metrics = layout.metrics
    stopped = ""
    if metrics.get("unfinished"):
        stopped = f"stopped at the {metrics.get('time_limit_s', 0):g} s time limit ({'; '.join(metrics['unfinished'])})"
        if not is_layout:
            typer.echo(f"note: {stopped}; the best layout so far is written to {output}", err=True)
    problems = []
    if metrics.get("shrink_violations", 0):
        problems.append(f"{metrics['shrink_violations']} retained linkages need a shrink outside 0..{layout.params.get('shrink_rate', 0):.3f}")
    if metrics.get("overlapping_pairs", 0):
        problems.append(f"{metrics['overlapping_pairs']} tile pairs overlap")
    if metrics and not metrics.get("connected", True):
        problems.append("the tile graph is disconnected")
    if problems:
        where = f"written to {output}" if output is not None and not is_layout else f"in {source}"
        groups = int(metrics.get("joinable_groups", 1))
        fix = ("try a finer --edge, a higher --temperature or a larger --cutting-rate" if groups == 1 else
               unjoinable_advice(groups, layout.params.get("tile_thickness_mm", 0.0)))
        if stopped:
            fix += " or a longer --time-limit"
        raise LayoutError(f"{'; '.join(problems)} (layout {where}{', ' + stopped if stopped else ''}); {fix}")
