"""``report.html``: one self-contained page describing a finished (or stopped) print job.

Inline CSS, the layout SVG inlined, one inline script (the 3D view of :mod:`.viewer`) and no
external assets, so the page can be mailed or opened from a USB stick. Sections (each an element
with the id in brackets): the job summary [summary], the layout picture [layout], the flattening,
plate and slicing metrics [flattening, plate, slicing], the pre-print checks [checks], the
simulated prints with the target and the predicted shell in 3D [prediction], the heating
instructions with the cut edges to snap together [heating], the printer session or the offline
file [printer], and the files [files]. A layout split into parts adds, after the picture, its
plates, joins and snap order [parts].

:func:`render_scan_report` is the page of ``evaluate --report``: a scan's distances to its
target, and the scan in 3D coloured by them.

Example
-------
>>> from freeshell_fab.fileio import write_text_atomic
>>> from freeshell_fab.job.model import JobReport
>>> job_report = JobReport.model_validate_json(Path("mask-job/job.json").read_text())
>>> html = render_report(job_report, Path("mask-job/layout.svg").read_text())
>>> [name for name in SECTIONS if f'id="{name}"' not in html]   # every section is there
[]
>>> write_text_atomic("mask-job/report.html", html)
"""

from __future__ import annotations

import re
from html import escape
from typing import TYPE_CHECKING, Any

import numpy as np

from freeshell_fab.job.viewer import VIEWER_CSS, ViewLayer, viewer_html
from freeshell_fab.progress import duration_text

if TYPE_CHECKING:
    from freeshell_fab.fidelity.evaluate import ScanEvaluation
    from freeshell_fab.fidelity.tolerances import TolerancePrediction
    from freeshell_fab.flatten.closing import ClosingDesign
    from freeshell_fab.job.model import JobReport
    from freeshell_fab.layout import Layout

#: Section ids, in page order (tests and readers rely on them).
SECTIONS = ("summary", "layout", "flattening", "plate", "slicing", "checks", "prediction", "heating", "printer", "files")

# Labels for the metrics the stages report; anything else is shown with a label made from its key.
_LABELS = {
    "faces": "Faces",
    "vertices": "Vertices",
    "boundary_loops": "Boundary loops",
    "mean_edge_mm": "Mean edge length",
    "edge_spread": "Edge-length spread",
    "min_edge_mm": "Shortest edge",
    "max_edge_mm": "Longest edge",
    "area_mm2": "Surface area",
    "bbox_mm": "Bounding box",
    "linkages": "Linkages",
    "retained": "Retained (connectors)",
    "cut": "Cut (interlocks)",
    "mean_gap_mm": "Mean gap",
    "max_gap_mm": "Largest gap",
    "target_gap_mm": "Target gap",
    "shrink_rate": "Shrink rate used",
    "cutting_rate": "Cutting rate",
    "required_shrink_min": "Needed shrink, min",
    "required_shrink_mean": "Needed shrink, mean",
    "required_shrink_max": "Needed shrink, max",
    "max_congruence_error_mm": "Largest congruence error",
    "overlapping_pairs": "Overlapping tile pairs",
    "connected": "Tile graph connected",
    "seconds": "Computing time",
    "tiles": "Tiles",
    "connectors": "Connectors",
    "interlocks": "Interlocks",
    "tile_volume_mm3": "Tile volume",
    "connector_volume_mm3": "Connector volume",
    "fits_bed": "Fits the bed",
    "size_mm": "Size",
    "bed_mm": "Bed",
    "rotation_deg": "Rotated on the bed",
    "thickness_mm": "Thickness",
    "connector_band_mm": "Connector band",
    "slot_mm": "Connector slot",
    "max_bevel_deg": "Steepest bevel",
    "congruence_error_mm": "Congruence error",
    "flat_overlap_mm3": "Tile overlap (flat)",
    "clearance_violation_mm3": "Connector clearance violation",
    "folded_face_error_mm": "Folded side-face error",
    "folded_penetration_mm": "Folded penetration",
    "folded_overlap_mm3": "Folded overlap",
    "valid": "Valid manifolds",
    "estimated_seconds": "Estimated print time",
    "filament_mm": "Filament length",
    "filament_g": "Filament weight",
    "extruded_mm3": "Extruded volume",
    "solid_volume_mm3": "Plate solid volume",
    "slicing_seconds": "Slicing time",
    "lines": "G-code lines",
    "retracts": "Retractions",
    "layers": "Layers",
    "tile_layers": "Tile layers",
    "connector_layers": "Connector layers",
    "flavor": "G-code flavour",
    "lines_total": "Lines to send",
    "lines_sent": "Lines sent",
    "lines_acked": "Lines acknowledged",
    "resends": "Resends",
    "timeouts": "Timeouts",
    "errors": "Printer errors",
    "completed": "Completed",
    "stopped_at_line": "Stopped at file line",
    "resume_hint": "Resume option",
    "firmware": "Firmware",
    "flow_control": "Flow control",
    "resend_sends_ok": "ok after Resend (Marlin 1.1 style)",
}

_CSS = """
:root { --ink:#1d2330; --muted:#5b6475; --line:#dde2ea; --bg:#f5f7fa; --ok:#1f7a3f; --bad:#b3261e;
        --accent:#2456a6; }
* { box-sizing:border-box; }
body { margin:0; background:var(--bg); color:var(--ink);
       font:15px/1.5 system-ui,-apple-system,"Segoe UI",Roboto,"Helvetica Neue",Arial,sans-serif; }
main { max-width:1100px; margin:0 auto; padding:24px 28px 48px; }
header h1 { margin:0 0 4px; font-size:26px; }
header p { margin:0; color:var(--muted); }
section { background:#fff; border:1px solid var(--line); border-radius:10px; padding:18px 22px;
          margin-top:18px; }
h2 { margin:0 0 12px; font-size:18px; }
h3 { margin:16px 0 8px; font-size:15px; }
.status { display:inline-block; padding:2px 10px; border-radius:999px; font-weight:600;
          font-size:13px; color:#fff; background:var(--accent); vertical-align:middle; }
.status.failed { background:var(--bad); } .status.printed { background:var(--ok); }
.cards { display:grid; grid-template-columns:repeat(auto-fit,minmax(150px,1fr)); gap:12px; margin-top:14px; }
.card { border:1px solid var(--line); border-radius:8px; padding:10px 12px; background:#fbfcfe; }
.card b { display:block; font-size:20px; } .card span { color:var(--muted); font-size:13px; }
.grid { display:grid; grid-template-columns:repeat(auto-fit,minmax(320px,1fr)); gap:18px; margin-top:18px; }
.grid section { margin-top:0; }
.cols { display:grid; grid-template-columns:repeat(auto-fit,minmax(300px,1fr)); gap:8px 28px; }
.cols h3 { margin-top:0; }
table { border-collapse:collapse; width:100%; }
td, th { padding:5px 8px; border-bottom:1px solid var(--line); text-align:left; vertical-align:top; }
td.num { text-align:right; font-variant-numeric:tabular-nums; white-space:nowrap; }
th { color:var(--muted); font-weight:600; font-size:13px; }
.picture { text-align:center; }
.picture svg { max-width:100%; height:auto; max-height:760px; }
.pass { color:var(--ok); font-weight:600; } .fail { color:var(--bad); font-weight:600; }
.warn { color:#9a5b00; font-weight:600; }
.error { border-left:4px solid var(--bad); background:#fdf1f0; padding:10px 14px; border-radius:6px; }
ol li, ul li { margin:4px 0; }
.pairs { columns:4 240px; column-gap:24px; margin:0; padding-left:34px; font-variant-numeric:tabular-nums; }
code { background:#eef1f6; padding:1px 5px; border-radius:4px; font-size:13px; }
.muted { color:var(--muted); }
@media print { body { background:#fff; } section { break-inside:avoid; } }
"""


def render_report(report: "JobReport", layout_svg: str = "", layout: "Layout | None" = None,
                  prediction: "TolerancePrediction | None" = None) -> str:
    """The job's ``report.html`` as a string (UTF-8 HTML5, self-contained).

    Parameters
    ----------
    report : the job's :class:`~freeshell_fab.job.JobReport` (finished, or stopped with ``error``).
    layout_svg : the text of ``layout.svg``, inlined as the layout picture ('' when there is none).
    layout : the job's layout, for the map of the cut edges to snap together (None: no map).
    prediction : the simulated prints, for the 3D view of the target and the predicted shell
        (with ``layout``; None: the figures of ``report.prediction`` only).

    Example
    -------
    >>> from freeshell_fab.job.model import JobReport
    >>> report = JobReport.model_validate_json(Path("mask-job/job.json").read_text())
    >>> svg = Path("mask-job/layout.svg").read_text()
    >>> "<section id=\\"heating\\"" in render_report(report, svg, load_layout("layout.json"))
    True
    """
    mesh = report.stage("mesh")
    flatten = report.stage("flatten")
    plate = report.stage("plate")
    slicing = report.stage("slice")
    title = f"FreeShell job: {_basename(report.mesh)}"
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{escape(title)}</title><style>{_CSS}{VIEWER_CSS}</style></head><body><main>",
        _summary(report, title),
        _layout_section(layout_svg),
        _parts_section(report, layout),
        _metrics_section("flattening", "Flattening", [("Target mesh", mesh), ("Layout", flatten)]),
        '<div class="grid">',
        _metrics_section("plate", "Plate", [("", plate)]),
        _metrics_section("slicing", "Slicing", [("", slicing)]),
        "</div>",
        _checks_section(report),
        _prediction_section(report, layout, prediction),
        _heating_section(report, layout),
        _printer_section(report),
        _files_section(report),
        "</main></body></html>",
    ]
    return "\n".join(part for part in parts if part) + "\n"  # a section with nothing to say is left out


# --- sections --------------------------------------------------------------------------------


def _summary(report: "JobReport", title: str) -> str:
    p = report.profile
    status_text = {
        "printed": "printed", "dry-run": "dry run (nothing sent)", "offline": "ready for offline printing",
        "failed": "stopped", "running": "running",
    }[report.status]
    cards: list[tuple[str, str]] = []
    flatten = report.stage("flatten")
    plate = report.stage("plate")
    slicing = report.stage("slice")
    if flatten:
        cards.append((_fmt(flatten.metrics.get("faces")), "tiles"))
        cards.append((_fmt(flatten.metrics.get("cut")), "cut edges to snap by hand"))
    if plate and "bbox_mm" in plate.metrics:
        x0, y0, x1, y1 = plate.metrics["bbox_mm"]
        cards.append((f"{x1 - x0:.0f} x {y1 - y0:.0f} mm", "plate footprint"))
    if slicing:
        cards.append((duration_text(slicing.metrics["estimated_seconds"]), "estimated print time"))
        cards.append((f"{slicing.metrics['filament_g']:.1f} g", "filament"))
    heat = report.heating.bath_temperature_c if report.heating is not None else p.bath_temperature_c
    cards.append((f"{heat:g} C", "water bath"))
    error = ""
    if report.error:
        error = (f'<p class="error"><b>The job stopped at the {escape(report.error.stage)} stage '
                 f"({escape(report.error.kind)}):</b> {escape(report.error.message)}</p>")
    return (
        f'<header id="summary"><h1>{escape(title)} <span class="status {escape(report.status)}">'
        f"{escape(status_text)}</span></h1>"
        f"<p>Profile <b>{escape(p.name)}</b>: printer {escape(p.printer)} ({escape(p.printer_flavor)}), "
        f"material {escape(p.material)} ({escape(p.material_vendor)}), shrink rate "
        f"{p.material_shrink_rate:.3f} at {p.bath_temperature_c:g} C. Started {escape(report.started_utc)}, "
        f"took {duration_text(report.seconds)}; mesh <code>{escape(report.mesh)}</code>.</p>"
        f"{error}"
        '<div class="cards">'
        + "".join(f"<div class=\"card\"><b>{escape(v)}</b><span>{escape(k)}</span></div>" for v, k in cards)
        + "</div></header>"
    )


def _layout_section(svg: str) -> str:
    if not svg.strip():
        body = '<p class="muted">No layout was made: the job stopped before flattening finished.</p>'
    else:
        body = f'<div class="picture">{_inline_svg(svg)}</div>'
        body += ('<p class="muted">The flat plate as it is printed: every tile at its place, connectors '
                 "coloured by the shrink they need, cut edges dashed.</p>")
    return f'<section id="layout"><h2>Layout</h2>{body}</section>'


def _metrics_section(section_id: str, heading: str, groups: list[tuple[str, Any]]) -> str:
    body = []
    for subheading, stage in groups:
        if stage is None:
            continue
        if subheading:
            body.append(f"<div><h3>{escape(subheading)}</h3>")
        else:
            body.append("<div>")
        rows = "".join(f"<tr><td>{escape(_label(k))}</td><td class=\"num\">{escape(_fmt(v, k))}</td></tr>"
                       for k, v in stage.metrics.items() if _shown(v))
        rows += f"<tr><td>Stage time (with files)</td><td class=\"num\">{stage.seconds:.2f} s</td></tr>"
        body.append(f"<table>{rows}</table></div>")
    if not body:
        body.append('<p class="muted">Not reached: the job stopped before this stage.</p>')
    return f'<section id="{section_id}"><h2>{escape(heading)}</h2><div class="cols">{"".join(body)}</div></section>'


def _checks_section(report: "JobReport") -> str:
    if not report.checks:
        return '<section id="checks"><h2>Checks before printing</h2><p class="muted">Not reached.</p></section>'
    def result(c) -> tuple[str, str]:
        if c.passed:
            return "pass", "passed"
        return ("warn", "warning") if c.severity == "warning" else ("fail", "failed")

    rows = "".join(
        f"<tr><td>{escape(_CHECK_NAMES[c.name])}</td>"
        f"<td class=\"{result(c)[0]}\">{result(c)[1]}</td>"
        f"<td>{escape(c.message)}</td></tr>" for c in report.checks)
    return (f'<section id="checks"><h2>Checks before printing</h2><table>'
            f"<tr><th>Check</th><th>Result</th><th>Detail</th></tr>{rows}</table></section>")


_CHECK_NAMES = {"fits_bed": "Plate fits the bed", "shrink": "Material shrinks enough",
                "can_stream": "Printer link", "destination": "Network printer ready",
                "closing": "Every connector closes (simulated prints)"}


def assembly_svg(layout: "Layout") -> str:
    """A map of the cut edges: every tile outline with its id, each cut edge drawn in red on both
    tiles' copies and numbered, so edge k on one tile is snapped to edge k on the other.

    Input: a layout (mm). Output: SVG text, 1 user unit = 1 mm, y up as in the layout.

    Example
    -------
    >>> svg = assembly_svg(load_layout("layout.json"))
    >>> svg.count("<polygon")   # one per tile
    241
    """
    X = layout.tile_array()
    F = layout.face_array()
    link_faces, link_vertices, retained = layout.linkage_arrays()
    lo, hi = X.reshape(-1, 2).min(axis=0), X.reshape(-1, 2).max(axis=0)
    span = float(max(hi - lo))
    margin = 0.03 * span + 2.0
    width, height = float(hi[0] - lo[0]) + 2 * margin, float(hi[1] - lo[1]) + 2 * margin
    edge = float(np.linalg.norm(X[:, 1] - X[:, 0], axis=1).mean()) if len(X) else 10.0
    font, stroke = 0.2 * edge, max(0.08, 0.003 * span)

    def xy(points: np.ndarray) -> np.ndarray:  # flip y: SVG y grows downwards
        return np.column_stack([points[:, 0] - lo[0] + margin, hi[1] - points[:, 1] + margin])

    corners = xy(X.reshape(-1, 2)).reshape(-1, 3, 2)
    centres = corners.mean(axis=1)
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {width:.2f} {height:.2f}" '
             f'width="{width:.1f}mm" height="{height:.1f}mm" font-family="sans-serif">',
             f'<g fill="#f1f3f7" stroke="#8a93a3" stroke-width="{stroke:.3f}">']
    parts += [f'<polygon points="{" ".join(f"{x:.2f},{y:.2f}" for x, y in tile)}"/>' for tile in corners]
    parts.append(f'</g><g fill="#5b6475" font-size="{font:.2f}" text-anchor="middle" dominant-baseline="central">')
    # tile ids sit a little off-centre so they do not collide with the cut-edge numbers
    parts += [f'<text x="{x:.2f}" y="{y:.2f}">{i}</text>' for i, (x, y) in enumerate(centres)]
    parts.append("</g>")
    part = layout.part_array()
    inside = part[link_faces[:, 0]] == part[link_faces[:, 1]]  # joins between parts have their own numbers
    cut_faces, cut_vertices = link_faces[~retained & inside], link_vertices[~retained & inside]
    if len(cut_faces):
        tiles = cut_faces.reshape(-1)  # both tiles of each cut linkage: f0, g0, f1, g1, ...
        ends = np.repeat(cut_vertices, 2, axis=0)
        rows = np.arange(len(tiles))
        a = corners[tiles, np.argmax(F[tiles] == ends[:, :1], axis=1)]
        b = corners[tiles, np.argmax(F[tiles] == ends[:, 1:], axis=1)]
        mid = (a + b) / 2
        label = mid + 0.3 * (centres[tiles] - mid)  # pulled towards the tile so it sits inside it
        number = rows // 2 + 1
        parts.append(f'<g stroke="#d32f2f" stroke-width="{2.5 * stroke:.3f}" stroke-linecap="round">')
        parts += [f'<line x1="{p[0]:.2f}" y1="{p[1]:.2f}" x2="{q[0]:.2f}" y2="{q[1]:.2f}"/>' for p, q in zip(a, b)]
        parts.append(f'</g><g fill="#b71c1c" font-weight="bold" font-size="{1.25 * font:.2f}" '
                     f'text-anchor="middle" dominant-baseline="central" stroke="#fff" '
                     f'stroke-width="{0.15 * font:.2f}" paint-order="stroke">')
        parts += [f'<text x="{x:.2f}" y="{y:.2f}">{k}</text>' for k, (x, y) in zip(number, label)]
        parts.append("</g>")
    parts.append("</svg>")
    return "\n".join(parts)


def _heating_section(report: "JobReport", layout: "Layout | None") -> str:
    heating = report.heating
    if heating is None:
        return '<section id="heating"><h2>Heating</h2><p class="muted">Not reached.</p></section>'
    steps = "".join(f"<li>{escape(step)}</li>" for step in heating.steps)
    if heating.cut_linkages:
        pairs = "".join(f"<li>tile {c.tiles[0]} + tile {c.tiles[1]} "
                        f"<span class=\"muted\">(edge {c.vertices[0]}-{c.vertices[1]})</span></li>"
                        for c in heating.cut_linkages)
        cut_map = ""
        if layout is not None:
            cut_map = (f'<div class="picture">{assembly_svg(layout)}</div><p class="muted">Tile ids in grey; '
                       "each cut edge is red and numbered on both of its tiles: join edge k to edge k.</p>")
        cuts = (f"<h3>Cut edges to snap together by hand ({len(heating.cut_linkages)})</h3>{cut_map}"
                '<p class="muted">Cut edge k joins these tiles (the edge is the pair of target-mesh '
                "vertices the two tiles share):</p>"
                f'<ol class="pairs">{pairs}</ol>')
    else:
        cuts = "<h3>Cut edges to snap together by hand</h3><p>None: every edge has a connector.</p>"
    return (f'<section id="heating"><h2>Heating: {heating.bath_temperature_c:g} C water, at least '
            f"{heating.minimum_minutes:g} min</h2><ol>{steps}</ol>{cuts}</section>")


def _parts_section(report: "JobReport", layout: "Layout | None") -> str:
    """[parts], only for a layout split into parts: the plates, the snap order, the joins."""
    if layout is None or layout.split is None:
        return ""
    split = layout.split
    rows = "".join(
        f"<tr><td>{p.plate}</td><td><code>{escape(p.file)}</code>{escape(f' ({p.member})' if p.member else '')}</td>"
        f"<td>{escape(', '.join(map(str, p.parts)))}</td><td class=\"num\">{p.tiles}</td>"
        f"<td class=\"num\">{p.size_mm[0]:.0f} x {p.size_mm[1]:.0f} mm</td>"
        f"<td class=\"num\">{escape(duration_text(p.estimated_seconds))}</td><td class=\"num\">{p.filament_g:.1f} g</td>"
        f"<td>{escape(p.status)}</td></tr>" for p in report.plates)
    plates = (f"<table><tr><th>Plate</th><th>G-code</th><th>Parts</th><th>Tiles</th><th>Size</th><th>Time</th>"
              f"<th>Filament</th><th>Status</th></tr>{rows}</table>") if rows else ""
    steps = report.heating.snap_order if report.heating else []
    faces = layout.linkage_arrays()[0]
    part = layout.part_array()
    joins = "".join(
        f"<li>tile {faces[j.linkage][0]} (part {part[faces[j.linkage][0]] + 1}) + tile {faces[j.linkage][1]} "
        f"(part {part[faces[j.linkage][1]] + 1})</li>" for j in sorted(split.joins, key=lambda j: j.number))
    return (
        f'<section id="parts"><h2>{len(split.parts)} parts on {len(report.plates) or "-"} plates</h2>'
        f"<p>The layout does not fit {escape(report.profile.printer)}'s bed in one piece, so it is printed in "
        f"{len(split.parts)} parts that each fit {split.area_mm[0]:.0f} x {split.area_mm[1]:.0f} mm. In the "
        "picture above every part has its colour and number; the joins between parts are dark red and "
        "numbered on both sides: after heating, snap number k on one part onto number k on the other.</p>"
        f"{plates}<h3>Snap order</h3><ol>{''.join(f'<li>{escape(step)}</li>' for step in steps)}</ol>"
        f"<h3>Joins ({len(split.joins)})</h3><ol class=\"pairs\">{joins}</ol></section>"
    )


def _prediction_section(report: "JobReport", layout: "Layout | None", prediction: "TolerancePrediction | None") -> str:
    """The simulated prints: deviation bands, the chance that every connector closes, the linkages
    most likely to stay open, and the target with a typical predicted shell in 3D."""
    m = report.prediction
    if m is None:
        return '<section id="prediction"><h2>Predicted shell</h2><p class="muted">Not reached.</p></section>'
    rows = "".join(
        f"<tr><td>{name}</td><td class=\"num\">{band.expected_mm:.3f} mm</td>"
        f"<td class=\"num\">{band.low_mm:.3f} - {band.high_mm:.3f} mm</td></tr>"
        for name, band in (("Mean", m.mean_mm), ("95th percentile", m.p95_mm), ("Max", m.max_mm)))
    odds = "".join(
        f"<tr><td>{o.linkage}</td><td>tiles {o.faces[0]} + {o.faces[1]}</td>"
        f"<td class=\"num\">{o.needed_shrink:.3f}</td><td class=\"num\">{o.close_probability:.0%}</td></tr>"
        for o in m.likely_open)
    chance = "pass" if m.all_close_probability >= 0.95 else "warn"
    body = [
        f'<p>Every connector closes in <b class="{chance}">{m.all_close_probability:.1%}</b> of prints '
        f"({m.expected_open:.1f} connectors expected to stay open), from the material's shrink scatter "
        f"({m.shrink_spread:g} sd), the printer's XY tolerance ({m.xy_tolerance_mm:g} mm sd) and the bath at "
        f"{m.bath_temperature_c:g} +-{m.bath_tolerance_c:g} C.</p>",
        '<div class="cols"><div><h3>Distance of the tile corners to the target</h3>'
        f"<table><tr><th></th><th>expected</th><th>90 % of {m.samples} simulated prints</th></tr>{rows}</table></div>",
        ("<div><h3>Most likely to stay open</h3><table><tr><th>Linkage</th><th>Tiles</th><th>Needs shrink</th>"
         f"<th>Closes</th></tr>{odds}</table></div>" if odds else "<div><h3>Most likely to stay open</h3><p>None: every connector closes in every print.</p></div>"),
        "</div>",
    ]
    if report.closing is not None:
        body.insert(1, _closing_table(report.closing))
    if prediction is not None and layout is not None:
        body.append(_shell_view(layout, prediction))
    return f'<section id="prediction"><h2>Predicted shell</h2>{"".join(body)}</section>'


def _closing_table(c: "ClosingDesign") -> str:
    """What the flattening chose so that every connector closes (:mod:`freeshell_fab.flatten.closing`)."""
    rows = [
        ("Designed for the coolest bath", f"{c.design_temperature_c:g} C"),
        ("Heat at", f"{c.heat_temperature_c:g} +-{c.bath_tolerance_c:g} C: shrink {c.heat_rate[0]:.3f} - {c.heat_rate[1]:.3f}"),
        (f"All close as flattened, heated at {c.design_temperature_c:g} C", f"{c.probability_design_bath:.1%}"),
        (f"All close as flattened, heated at {c.heat_temperature_c:g} C", f"{c.probability_heated:.1%}"),
        ("All close with the margins per linkage", f"{c.probability:.1%}"),
        ("Linkages given a margin", f"{c.tightened}"),
        ("Cut edges added for closing", f"{c.cuts_added} ({c.cuts_flattened + c.cuts_added} in all)"),
        ("Smallest margin (coolest heat shrink less the largest need)", f"{c.margin:.3f}"),
    ]
    cells = "".join(f"<tr><td>{escape(k)}</td><td class=\"num\">{escape(v)}</td></tr>" for k, v in rows)
    return f'<div class="cols"><div><h3>Designed to close</h3><table>{cells}</table></div></div>'


def _nice_clamp(value_mm: float) -> float:
    """A round colour-scale end (mm) at or above ``value_mm``: 0.1, 0.2, 0.5, 1, 2, 5, ..."""
    value = max(float(value_mm), 0.1)
    step = 10.0 ** np.floor(np.log10(value))
    return float(next(k * step for k in (1, 2, 5, 10) if k * step >= value - 1e-12))


def _shell_view(layout: "Layout", prediction: "TolerancePrediction") -> str:
    from freeshell_fab.fidelity.evaluate import error_colors

    V, F = layout.vertex_array(), layout.face_array()
    corners, errors = prediction.typical_corners_mm, prediction.typical_errors_mm
    clamp = _nice_clamp(errors.max())
    m = len(corners)
    layers = [
        ViewLayer("predicted shell (a typical simulated print)", corners.reshape(-1, 3), error_colors(errors.reshape(-1), clamp),
                  triangles=np.arange(3 * m).reshape(m, 3)),
        ViewLayer("target", V, np.full((len(V), 3), 175, dtype=np.uint8), triangles=F, behind=True),
    ]
    return viewer_html("shell-view", layers, legend_mm=clamp,
                       caption="Tiles coloured by their corners' distance to the target; where the shell stands off "
                               "its target, the grey target shows through.")


def render_scan_report(evaluation: "ScanEvaluation", V: np.ndarray, F: np.ndarray, title: str,
                       clamp_mm: float, warning: str | None = None) -> str:
    """The page of ``evaluate --report``: the distance statistics (mm), the registration, and the
    aligned scan in 3D coloured blue (0 mm) to red (``clamp_mm``) over the grey target (V, F).

    Example
    -------
    >>> from freeshell_fab.fidelity.evaluate import evaluate_scan, load_scan, load_target
    >>> V, F = load_target("mask.obj")
    >>> html = render_scan_report(evaluate_scan(load_scan("scan.xyz"), V, F), V, F, "scan.xyz against mask.obj", 5.0)
    >>> html[html.index("<h1>"):html.index("</h1>") + 5], html.count("<canvas")
    ('<h1>scan.xyz against mask.obj</h1>', 1)
    """
    from freeshell_fab.fidelity.evaluate import error_colors, rotation_angle_deg

    stats, reg = evaluation.stats, evaluation.registration
    rows = [("Points", f"{stats.points:,}"), ("Mean", f"{stats.mean_mm:.3f} mm"), ("95th percentile", f"{stats.p95_mm:.3f} mm"),
            ("Max", f"{stats.max_mm:.3f} mm"), ("RMS", f"{stats.rms_mm:.3f} mm")]
    angle = rotation_angle_deg(reg.rotation)
    moves = [("Rotated", f"{angle:.2f} deg"), ("Moved", f"{np.linalg.norm(reg.translation):.2f} mm"),
             ("Scale", f"{reg.scale:.5g}"), ("Residual (trimmed)", f"{reg.rms_mm:.3f} mm"), ("Starts tried", str(reg.starts))]
    table = "".join(f"<tr><td>{escape(k)}</td><td class=\"num\">{escape(v)}</td></tr>" for k, v in rows)
    moved = "".join(f"<tr><td>{escape(k)}</td><td class=\"num\">{escape(v)}</td></tr>" for k, v in moves)
    colors = error_colors(evaluation.distances_mm, clamp_mm)
    layers = [
        ViewLayer("scan", evaluation.points, colors, triangles=evaluation.faces),
        ViewLayer("target", V, np.full((len(V), 3), 175, dtype=np.uint8), triangles=F, behind=True),
    ]
    note = f'<p class="error">{escape(warning)}</p>' if warning else ""
    return "\n".join([
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{escape(title)}</title><style>{_CSS}{VIEWER_CSS}</style></head><body><main>",
        f'<header id="summary"><h1>{escape(title)}</h1><p>Distance from every scan point to the target after '
        "rigid registration, as in the paper's Table 1.</p></header>",
        f'<section id="scan"><h2>Scan error</h2>{note}<div class="cols"><div><h3>Distance to the target</h3>'
        f"<table>{table}</table></div><div><h3>Registration</h3><table>{moved}</table></div></div>",
        viewer_html("scan-view", layers, legend_mm=clamp_mm,
                    caption="The aligned scan coloured by its distance to the target (grey)."),
        "</section></main></body></html>",
    ]) + "\n"


def _printer_section(report: "JobReport") -> str:
    body = []
    if report.printer is not None:
        s = report.printer
        rows = [("Port", s.port), ("Baud", str(s.baud or "-")), ("Result", s.status)]
        # the streamer times the session on the printer's clock (simulated for mock://)
        rows += [("Printing time (printer clock)" if k == "seconds" else _label(k), _fmt(v, k))
                 for k, v in s.summary.items() if _shown(v) and v is not None and k != "port"]
        warnings = s.summary.get("warnings") or []
        if warnings:
            shown = "; ".join(str(w) for w in warnings[:5]) + ("; ..." if len(warnings) > 5 else "")
            rows.append((f"Printer warnings ({len(warnings)})", shown))
        if s.resume_command:
            rows.append(("Resume with", s.resume_command))
        if s.log_file:
            rows.append(("Session log", s.log_file))
        body.append("<table>" + "".join(f"<tr><td>{escape(k)}</td><td>{escape(v)}</td></tr>" for k, v in rows)
                    + "</table>")
        if s.error:
            body.append(f'<p class="error">{escape(s.error)}</p>')
    if report.offline is not None:
        o = report.offline
        steps = "".join(f"<li>{escape(step)}</li>" for step in o.instructions)
        body.append(f"<p>Nothing was streamed: {escape(o.reason)}. Print <code>{escape(o.file)}</code>:</p>"
                    f"<ol>{steps}</ol>")
    if not body:
        body.append('<p class="muted">Not reached: nothing was sent.</p>')
    return f'<section id="printer"><h2>Printer session</h2>{"".join(body)}</section>'


_FILE_ROLES = {
    "target": "the scaled, remeshed target shell (mm)",
    "layout": "the flattened layout (freeshell-layout/1)",
    "layout_svg": "the layout picture",
    "plate": "the flat plate: objects tiles and connectors, for any slicer",
    "gcode": "the G-code to print",
    "printer_log": "the printer session log (or why nothing was sent)",
    "report": "this page",
    "job": "everything on this page, as JSON",
}


def _files_section(report: "JobReport") -> str:
    items = "".join(f"<li><code>{escape(name)}</code> <span class=\"muted\">{escape(_FILE_ROLES.get(role, role.replace('gcode_plate', 'the G-code of plate ')))}</span></li>"
                    for role, name in report.files.items())
    return (f'<section id="files"><h2>Files in {escape(report.out_dir)}</h2>'
            f"<ul>{items}</ul></section>")


# --- formatting ------------------------------------------------------------------------------


def _inline_svg(svg: str) -> str:
    """The SVG element alone (no XML prolog or doctype), ready to sit inside HTML."""
    start = svg.find("<svg")
    return svg[start:] if start >= 0 else ""


def _shown(value: Any) -> bool:
    """Scalars and short lists of numbers make table rows; nested data stays in job.json."""
    if isinstance(value, dict):
        return False
    if isinstance(value, (list, tuple)):
        return 0 < len(value) <= 4 and all(isinstance(v, (int, float)) for v in value)
    return True


def _label(key: str) -> str:
    if key in _LABELS:
        return _LABELS[key]
    text = re.sub(r"_(mm3|mm2|mm_s|mm|s|g|c|percent)$", "", key).replace("_", " ")
    return text[:1].upper() + text[1:]


def _fmt(value: Any, key: str = "") -> str:
    """A metric value with its unit (taken from the key's suffix)."""
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (list, tuple)):
        unit = " mm" if key.endswith("_mm") else ""
        if key == "bbox_mm" and len(value) == 4:
            return f"{value[2] - value[0]:.1f} x {value[3] - value[1]:.1f} mm at ({value[0]:.1f}, {value[1]:.1f})"
        if "band" in key and len(value) == 2:
            return f"z {value[0]:.2f} to {value[1]:.2f}{unit}"
        return " x ".join(_num(float(v)) for v in value) + unit
    if isinstance(value, int):
        return f"{value:,}"
    if isinstance(value, float):
        if key == "seconds" or key.endswith("_seconds") or key.endswith("_s") and "mm_s" not in key:
            return duration_text(value) if value >= 60 else f"{value:.2f} s"
        for suffix, unit in (("_mm3", "mm3"), ("_mm2", "mm2"), ("_mm_s", "mm/s"), ("_mm", "mm"),
                             ("_g", "g"), ("_c", "C"), ("_deg", "deg"), ("_percent", "%")):
            if key.endswith(suffix):
                return f"{_num(value)} {unit}"
        return _num(value)
    return str(value)


def _num(value: float) -> str:
    if value == 0:
        return "0"
    if abs(value) >= 1000:
        return f"{value:,.0f}"
    if abs(value) >= 1:
        return f"{value:.2f}"
    if abs(value) >= 1e-3:
        return f"{value:.3f}"
    return f"{value:.1e}"


def _basename(path: str) -> str:
    return re.split(r"[\\/]", path)[-1]
