"""``freeshell-fab evaluate`` (a scanned print against its target) and ``freeshell-fab predict``
(the folded shell a layout should give, before printing).

Example
-------
$ freeshell-fab evaluate scan.ply --target layout.json -o error.ply
$ freeshell-fab evaluate scan.xyz --target hemisphere.obj --clamp 3 --json --report scan.html
$ freeshell-fab predict layout.json --profile x1-polyterra -o folded.stl --json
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

#: Open linkages listed in the table (all of them are in --json).
_SHOWN_OPEN = 12


def register(app: typer.Typer) -> None:
    """Add the ``evaluate`` and ``predict`` commands to the app."""
    app.command("evaluate")(evaluate_command)
    app.command("predict")(predict_command)


def evaluate_command(
    scan: Annotated[Path, typer.Argument(metavar="SCAN", help="Scan of the printed shell: point cloud or mesh (PLY, OBJ, STL, OFF, XYZ/TXT/PTS/CSV), mm.")],
    target: Annotated[Path, typer.Option("--target", "-t", metavar="MESH|LAYOUT.json", help="The target: layout.json (its exact target) or a mesh file (prepared with the mesh options).")],
    align: Annotated[bool, typer.Option("--align/--no-align", help="Register the scan to the target first (off: the scan is already in the target's frame).")] = True,
    fit_scale: Annotated[bool, typer.Option("--fit-scale/--no-fit-scale", help="Also fit a uniform scale (scans in other units); off by default, as it would hide real shrinkage.")] = False,
    clamp: Annotated[float, typer.Option("--clamp", metavar="MM", help="Distance drawn red in the error PLY (blue = 0 mm).")] = 5.0,
    output: Annotated[Optional[Path], typer.Option("--output", "-o", metavar="ERROR.ply", help="Write the aligned scan coloured by its distance to the target.")] = None,
    report_path: Annotated[Optional[Path], typer.Option("--report", metavar="FILE.html", help="Write a page with the figures and the scan in 3D, coloured by its distance.")] = None,
    size: SizeOpt = None,
    scale: ScaleOpt = None,
    edge: EdgeOpt = None,
    faces: FacesOpt = None,
    json_: JsonOpt = False,
) -> None:
    """Measure a scanned print against its target: distance from every scan point to the target
    after rigid registration (mean, 95th percentile, max, in mm; the paper's Table 1).

    A mesh target is used as it is (scaled by --size / --scale); --edge or --faces remesh it as
    flatten would. A layout.json's target is the exact mesh that was flattened."""
    import numpy as np

    from freeshell_fab.cli.progress import stage_progress, stderr_console
    from freeshell_fab.errors import MeshError
    from freeshell_fab.fidelity.evaluate import (
        check_registrable,
        evaluate_scan,
        load_scan,
        load_target,
        rotation_angle_deg,
        save_error_ply,
    )

    if not clamp > 0:
        raise MeshError(f"--clamp must be a positive distance in mm, got {clamp:g}")
    if output is not None and output.suffix.lower() != ".ply":
        raise MeshError(f"{output}: the error map is written as PLY; name it *.ply")
    if report_path is not None and report_path.suffix.lower() not in (".html", ".htm"):
        raise MeshError(f"{report_path}: the report is a web page; name it *.html")
    options = None
    if target.suffix.lower() != ".json" and any(v is not None for v in (size, scale, edge, faces)):
        # remeshed only when asked: the scan is measured against the surface the user named
        options = mesh_options(size, scale, edge, faces, no_remesh=edge is None and faces is None)
    V, F = load_target(target, options)
    points = load_scan(scan)
    if align:
        check_registrable(points)  # before the progress bar, so the error stays one line
    with stage_progress("Registering" if align else "Measuring") as report:
        result = evaluate_scan(points, V, F, align=align, scale=fit_scale, progress=report)
    if output is not None:
        save_error_ply(output, result.points, result.distances_mm, clamp_mm=clamp, faces=result.faces)
    stats, reg = result.stats, result.registration
    if report_path is not None:
        from freeshell_fab.fileio import write_text_atomic
        from freeshell_fab.job.report import render_scan_report

        write_text_atomic(report_path, render_scan_report(result, V, F, f"{scan.name} against {target.name}", clamp,
                                                          reg.warning if align else None))
    summary = {
        "mean_mm": stats.mean_mm,
        "p95_mm": stats.p95_mm,
        "max_mm": stats.max_mm,
        "rms_mm": stats.rms_mm,
        "points": stats.points,
        "aligned": align,
        "scale": reg.scale,
        "rotation": reg.rotation.tolist(),
        "translation_mm": reg.translation.tolist(),
        "icp_rms_mm": reg.rms_mm if align else None,
        "starts": reg.starts if align else None,
        "target_faces": len(F),
        "ambiguity": None if reg.ambiguity is None else {
            "angle_deg": reg.ambiguity.angle_deg, "apart_mm": reg.ambiguity.apart_mm, "rms_mm": reg.ambiguity.rms_mm},
        "warning": reg.warning if align else None,
    }
    if output is not None:
        summary["output"] = str(output)
    if report_path is not None:
        summary["report"] = str(report_path)
    if align and reg.warning:
        stderr_console.print(f"warning: {reg.warning}", highlight=False)
    if json_:
        typer.echo(json.dumps(summary, indent=1))
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"{scan.name} against {target.name}", show_header=True)
    table.add_column("points", justify="right")
    table.add_column("mean mm", justify="right")
    table.add_column("p95 mm", justify="right")
    table.add_column("max mm", justify="right")
    table.add_column("rms mm", justify="right")
    table.add_row(str(stats.points), f"{stats.mean_mm:.3f}", f"{stats.p95_mm:.3f}", f"{stats.max_mm:.3f}", f"{stats.rms_mm:.3f}")
    Console().print(table)
    if align:
        angle = rotation_angle_deg(reg.rotation)
        stderr_console.print(
            f"registration: rotated {angle:.2f} deg, moved {np.linalg.norm(reg.translation):.2f} mm"
            + (f", scaled x{reg.scale:.5g}" if fit_scale else "")
            + f", residual {reg.rms_mm:.3f} mm (best of {reg.starts} starts)",
            highlight=False,
        )
    stderr_console.print(f"target: {target.name}, {len(F)} faces" + (" (remeshed)" if options is not None and options.remesh else ""),
                         highlight=False)
    if output is not None:
        stderr_console.print(f"{output}: error map, blue 0 mm to red {clamp:g} mm", highlight=False)
    if report_path is not None:
        stderr_console.print(f"{report_path}: the figures and the scan in 3D", highlight=False)


def predict_command(
    layout_path: Annotated[Path, typer.Argument(metavar="LAYOUT.json", help="A layout from 'flatten'.")],
    output: Annotated[Optional[Path], typer.Option("--output", "-o", metavar="FOLDED.stl", help="Write the predicted folded tiles (mid-surface triangles; STL, OBJ, PLY, OFF).")] = None,
    shrink: Annotated[Optional[float], typer.Option("--shrink", metavar="RATE", help="Connector shrink rate to simulate (default: the material's at the heat temperature, process.heat_temperature_c: unset, the hottest it is measured for less the bath tolerance).")] = None,
    profile: ProfileOpt = DEFAULT_PRESET,
    printer: PrinterOpt = None,
    material: MaterialOpt = None,
    set_: SetOpt = None,
    profiles_dir: ProfilesDirOpt = None,
    temperature: TemperatureOpt = None,
    samples: Annotated[Optional[int], typer.Option("--samples", metavar="N", help="Simulated prints with the tolerances of real printing (default 8; 0: the nominal prediction only).")] = None,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the simulated prints.")] = 0,
    json_: JsonOpt = False,
) -> None:
    """Predict the folded shell of a layout before printing: simulate the connectors shrinking in
    the bath (heated as the job heats: process.heat_temperature_c), report the distance to the
    target (mm) and the linkages that stay open, then simulate N prints with the material's shrink
    scatter, the printer's XY tolerance and the bath's +-1 C: the chance that each linkage closes
    and the spread of the deviation."""
    import numpy as np

    from freeshell_fab.cli.progress import stage_progress, stderr_console
    from freeshell_fab.errors import LayoutError, MeshError
    from freeshell_fab.fidelity.predict import FOLDED_FORMATS, check_orientation, predict_layout, save_folded
    from freeshell_fab.fidelity.tolerances import DEFAULT_SAMPLES, predict_tolerances
    from freeshell_fab.layout import load_layout

    if output is not None and output.suffix.lower().lstrip(".") not in FOLDED_FORMATS:
        raise MeshError(f"{output}: unsupported output format {output.suffix!r}; use one of {', '.join('.' + f for f in FOLDED_FORMATS)}")
    if shrink is not None and not 0.0 <= shrink < 1.0:
        raise LayoutError(f"--shrink must be a rate in [0, 1), got {shrink:g}")
    if samples is None:
        samples = 0 if shrink is not None else DEFAULT_SAMPLES
    if samples < 0:
        raise LayoutError(f"--samples must be 0 or more, got {samples}")
    if shrink is not None and samples:
        raise LayoutError("--shrink fixes one rate for every connector; give --samples 0 with it (the "
                          "simulated prints draw the rates from the material)")
    resolved = profile_from_options(profile, printer, material, set_, profiles_dir, temperature)
    layout = load_layout(layout_path)
    check_orientation(layout)  # before the progress bar, so the error stays one line
    tolerances = None
    with stage_progress("Predicting") as report:
        if samples:
            tolerances = predict_tolerances(layout, resolved, samples=samples, seed=seed, progress=report)
            prediction = tolerances.nominal
        else:
            prediction = predict_layout(layout, resolved, shrink_rate=shrink, seed=seed, progress=report)
    if output is not None:
        save_folded(prediction, output)
    metrics = prediction.metrics
    summary = {
        "mean_mm": metrics.mean_mm,
        "max_mm": metrics.max_mm,
        "open_linkages": [item.model_dump() for item in prediction.open_linkages],
        **metrics.model_dump(exclude={"mean_mm", "max_mm"}),
        "profile": resolved.name,
        "material": resolved.material.name,
        "bath_temperature_c": resolved.heat_temperature_c(),
    }
    if tolerances is not None:
        summary["monte_carlo"] = {
            **tolerances.metrics.model_dump(),
            "close_probability": [None if np.isnan(p) else float(p) for p in tolerances.close_probability],
            "warning": tolerances.warning,
        }
    if output is not None:
        summary["output"] = str(output)
    if tolerances is not None and tolerances.warning:
        stderr_console.print(f"warning: {tolerances.warning}", highlight=False)
    if json_:
        typer.echo(json.dumps(summary, indent=1))
        return
    from rich.console import Console
    from rich.table import Table

    console = Console()
    heat = resolved.heat_temperature_c() if shrink is None else None
    table = Table(title=f"{layout_path.name} with {resolved.material.name}" + (f" at {heat:g} C" if heat is not None else "")
                  + f" (shrink {metrics.shrink_rate:.3f})")
    for column in ("tiles", "retained", "closed", "open", "mean mm", "max mm"):
        table.add_column(column, justify="right")
    table.add_row(str(metrics.tiles), str(metrics.retained), str(metrics.closed), str(metrics.open), f"{metrics.mean_mm:.3f}", f"{metrics.max_mm:.3f}")
    console.print(table)
    if prediction.open_linkages:
        shown = prediction.open_linkages[:_SHOWN_OPEN]
        gaps = Table(title=f"open linkages ({len(prediction.open_linkages)}; all with --json)")
        for column in ("linkage", "faces", "needs shrink", "gap mm"):
            gaps.add_column(column, justify="right")
        for item in shown:
            gaps.add_row(str(item.linkage), f"{item.faces[0]}-{item.faces[1]}", f"{item.needed_shrink:.3f}", f"{item.gap_mm:.2f}")
        console.print(gaps)
        stderr_console.print(
            f"warning: {metrics.open} connectors cannot shrink enough (need up to {metrics.needed_shrink_max:.3f}, "
            f"{resolved.material.name} gives {metrics.shrink_rate:.3f}); use a stronger material, a hotter bath, or "
            f"flatten for this material",
            highlight=False,
        )
    if tolerances is not None:
        console.print(_tolerance_table(tolerances.metrics))
    if not metrics.converged:
        stderr_console.print(f"note: the simulation stopped at {metrics.iterations} iterations before converging", highlight=False)
    if output is not None:
        stderr_console.print(f"{output}: predicted folded tiles", highlight=False)


def _tolerance_table(metrics):
    """The Monte Carlo's figures as a rich table: deviation bands, then the closing odds."""
    from rich.table import Table

    table = Table(title=(f"{metrics.samples} simulated prints: shrink +-{metrics.shrink_spread:g} (sd), XY +-{metrics.xy_tolerance_mm:g} mm (sd), "
                         f"bath {metrics.bath_temperature_c:g} +-{metrics.bath_tolerance_c:g} C"))
    for column in ("deviation", "expected mm", "90 % of prints mm"):
        table.add_column(column, justify="right")
    for name, band in (("mean", metrics.mean_mm), ("p95", metrics.p95_mm), ("max", metrics.max_mm)):
        table.add_row(name, f"{band.expected_mm:.3f}", f"{band.low_mm:.3f} - {band.high_mm:.3f}")
    table.caption = (f"every connector closes in {metrics.all_close_probability:.1%} of prints; {metrics.expected_open:.1f} "
                     "expected open" + ("; least likely to close: " + ", ".join(
                         f"{o.linkage} ({o.close_probability:.0%})" for o in metrics.likely_open[:5]) if metrics.likely_open else ""))
    return table
