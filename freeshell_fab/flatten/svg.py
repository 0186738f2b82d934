"""The layout as SVG: tiles, connectors coloured by the shrink they need, cut linkages dashed.

One SVG user unit is 1 mm (y up, as on the printer bed). A retained linkage is drawn from tile
centroid to tile centroid, coloured from blue (no shrink) through green to red (the material's
rate); anything outside [0, rate] is magenta. Cut linkages are grey dashes along the shared edge.

Example
-------
>>> save_layout_svg(load_layout("layout.json"), "layout.svg")
>>> Path("layout.svg").read_text().count("<polygon")      # one per tile
241
"""

from __future__ import annotations

import os
from xml.sax.saxutils import escape

import numpy as np

from freeshell_fab.fileio import write_text_atomic
from freeshell_fab.flatten.parts_svg import parts_svg, shrink_colour
from freeshell_fab.layout import Layout


def layout_svg(layout: Layout) -> str:
    """SVG text (mm units) of a layout; see the module docstring for the drawing. A layout split
    into parts is drawn by :func:`~freeshell_fab.flatten.parts_svg.parts_svg` instead."""
    if layout.split is not None:
        return parts_svg(layout)
    X = layout.tile_array()
    F = layout.face_array()
    link_faces, link_vertices, retained = layout.linkage_arrays()
    rate = float(layout.params.get("shrink_rate", 0.14))
    c2 = X.mean(axis=1)
    shrink = layout.linkage_shrink()

    lo, hi = X.reshape(-1, 2).min(axis=0), X.reshape(-1, 2).max(axis=0)
    margin = 0.04 * float(max(hi - lo)) + 2.0
    legend_h = 14.0
    width, height = float(hi[0] - lo[0]) + 2 * margin, float(hi[1] - lo[1]) + 2 * margin + legend_h
    stroke = max(0.08, 0.004 * float(max(hi - lo)))

    def pt(p: np.ndarray) -> str:  # flip y: SVG y grows downwards
        return f"{p[0] - lo[0] + margin:.3f},{hi[1] - p[1] + margin:.3f}"

    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width:.2f}mm" height="{height:.2f}mm" '
        f'viewBox="0 0 {width:.3f} {height:.3f}">',
        f"<title>{escape(f'FreeShell layout: {len(X)} tiles, {int(retained.sum())} connectors, {int((~retained).sum())} cut')}</title>",
        '<rect width="100%" height="100%" fill="white"/>',
        f'<g fill="#e6e6e6" stroke="#555" stroke-width="{stroke:.3f}">',
    ]
    parts += [f'<polygon points="{" ".join(pt(p) for p in tile)}"/>' for tile in X]
    parts.append("</g>")
    colours = shrink_colour(shrink[retained], rate)
    parts.append(f'<g stroke-width="{3 * stroke:.3f}" stroke-linecap="round">')
    for (f, g), colour, value in zip(link_faces[retained], colours, shrink[retained]):
        (x1, y1), (x2, y2) = pt(c2[f]).split(","), pt(c2[g]).split(",")
        parts.append(f'<line x1="{x1}" y1="{y1}" x2="{x2}" y2="{y2}" stroke="{colour}"><title>shrink {value:.3f}</title></line>')
    parts.append("</g>")
    # a cut linkage: dashed along the shared edge, on both tiles' copies
    parts.append(f'<g stroke="#888" stroke-width="{2 * stroke:.3f}" stroke-dasharray="{6 * stroke:.3f},{4 * stroke:.3f}">')
    tiles = link_faces[~retained].reshape(-1)
    ends = np.repeat(link_vertices[~retained], 2, axis=0)
    a = X[tiles, np.argmax(F[tiles] == ends[:, :1], axis=1)]
    b = X[tiles, np.argmax(F[tiles] == ends[:, 1:], axis=1)]
    for p, q in zip(a, b):
        (x1, y1), (x2, y2) = pt(p).split(","), pt(q).split(",")
        parts.append(f'<line x1="{x1}" y1="{y1}" x2="{x2}" y2="{y2}"/>')
    parts.append("</g>")
    # legend: a colour bar from 0 to the rate
    y = height - legend_h + 3.0
    bar_w = min(60.0, width - 2 * margin)
    parts.append('<defs><linearGradient id="shrink">' + "".join(
        f'<stop offset="{o}" stop-color="{c}"/>' for o, c in zip((0, 0.5, 1), shrink_colour(np.array([0, rate / 2, rate]), rate))
    ) + "</linearGradient></defs>")
    font = 3.0
    parts.append(f'<rect x="{margin:.2f}" y="{y:.2f}" width="{bar_w:.2f}" height="3" fill="url(#shrink)"/>')
    for frac, label in ((0.0, "0"), (0.5, f"{rate / 2:.3f}"), (1.0, f"{rate:.3f}")):
        parts.append(f'<text x="{margin + frac * bar_w:.2f}" y="{y + 3 + font + 0.5:.2f}" font-size="{font}" '
                     f'text-anchor="middle" font-family="sans-serif">{label}</text>')
    parts.append(f'<text x="{margin + bar_w + 3:.2f}" y="{y + 3:.2f}" font-size="{font}" font-family="sans-serif">'
                 f"required shrink (magenta: outside 0..{rate:.3f}; dashed: cut)</text>")
    parts.append("</svg>")
    return "\n".join(parts) + "\n"


def save_layout_svg(layout: Layout, path: str | os.PathLike) -> None:
    """Write :func:`layout_svg` to ``path`` atomically."""
    write_text_atomic(path, layout_svg(layout))
