"""The picture of a layout split into parts: parts in colours, joins numbered on both sides, snap order.

Each part is drawn where it lies in the layout, moved a little away from the layout's centre so
the seams between parts open up (an exploded view). Tiles are filled with their part's colour and
the part number sits at its centre; connectors are coloured by the shrink they need as in
:func:`~freeshell_fab.flatten.svg.layout_svg`; cut linkages inside a part are grey dashes; every
join (a cut linkage between two parts) is a thick dark edge on both of its tiles with its number
beside it on each side, so number k on one part snaps to number k on the other. Below the
picture, the snap order: which part goes onto which, at which joins. One SVG user unit is 1 mm,
y up as on the bed.

Example
-------
>>> from freeshell_fab.plate.split import part_area, split_layout
>>> parts = split_layout(load_layout("layout.json"), part_area(resolve_profile("ender3-pla").printer))
>>> svg = parts_svg(parts)
>>> svg.count('class="join"')      # each of the 10 joins drawn on both of its tiles
20
"""

from __future__ import annotations

from xml.sax.saxutils import escape

import numpy as np

from freeshell_fab.layout import Layout

#: The connector colour scale's stops (RGB 0..1): no shrink, half the rate, the rate.
_STOPS = np.array([[0.19, 0.33, 0.85], [0.16, 0.70, 0.35], [0.85, 0.18, 0.15]])


def shrink_colour(shrink: np.ndarray, rate: float) -> list[str]:
    """Hex colours for required shrinks (fractions): 0 -> blue, rate/2 -> green, rate -> red,
    outside [0, rate] -> magenta."""
    t = np.clip(np.asarray(shrink, dtype=float) / max(rate, 1e-12), 0.0, 1.0) * 2.0
    lo = np.minimum(t.astype(int), 1)
    frac = (t - lo)[:, None]
    rgb = _STOPS[lo] * (1 - frac) + _STOPS[lo + 1] * frac
    out = ["#%02x%02x%02x" % tuple(int(round(255 * c)) for c in row) for row in rgb]
    bad = (shrink < 0) | (shrink > rate + 1e-12)
    return ["#d000d0" if b else c for c, b in zip(out, bad)]


#: Part fill colours (light, tell-apart), cycled for more parts.
PART_COLOURS = ("#f6c38b", "#9fd0f2", "#b5e3a1", "#f2a7c3", "#d4c1f2", "#f2e38b", "#a7e8dc", "#e8b8a0")
#: Join edges and numbers.
JOIN_COLOUR = "#7a1010"


def snap_steps(layout: Layout) -> list[str]:
    """The snap order as sentences: ``'Snap part 2 onto part 1: joins 1-11.'``, one per step."""
    split = layout.split
    if split is None:
        return []
    steps = []
    for step in split.snap_order:
        onto = " and ".join(str(p) for p in step.onto)
        steps.append(f"Snap part {step.part} onto part{'s' if len(step.onto) > 1 else ''} {onto}: "
                     f"join{'s' if len(step.joins) > 1 else ''} {_ranges(sorted(step.joins))}.")
    return steps


def parts_svg(layout: Layout) -> str:
    """SVG text (mm) of a split layout; see the module docstring for the drawing."""
    split = layout.split
    X = layout.tile_array()
    F = layout.face_array()
    link_faces, link_vertices, retained = layout.linkage_arrays()
    part = layout.part_array()
    n_parts = len(split.parts)
    span = float(np.ptp(X.reshape(-1, 2), axis=0).max())
    centre = X.reshape(-1, 2).mean(axis=0)
    part_centres = np.array([X[tiles].reshape(-1, 2).mean(axis=0) for tiles in split.parts])
    direction = part_centres - centre
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-9)
    shift = direction * (0.04 * span + 6.0)
    X = X + shift[part][:, None, :]
    part_centres = part_centres + shift

    rate = float(layout.params.get("shrink_rate", 0.14))
    c2 = X.mean(axis=1)
    shrink = layout.linkage_shrink()  # retained linkages lie inside a part: the shift leaves them as they are

    steps = snap_steps(layout)
    lo, hi = X.reshape(-1, 2).min(axis=0), X.reshape(-1, 2).max(axis=0)
    margin = 0.04 * float(max(hi - lo)) + 2.0
    font = max(3.0, 0.012 * float(max(hi - lo)))
    legend_h = (len(steps) + 3) * 1.5 * font + 4.0
    width, height = float(hi[0] - lo[0]) + 2 * margin, float(hi[1] - lo[1]) + 2 * margin + legend_h
    stroke = max(0.08, 0.004 * float(max(hi - lo)))
    edge = float(np.linalg.norm(X[:, 1] - X[:, 0], axis=1).mean())

    def xy(p: np.ndarray) -> tuple[float, float]:  # flip y: SVG y grows downwards
        return float(p[0] - lo[0] + margin), float(hi[1] - p[1] + margin)

    def pt(p: np.ndarray) -> str:
        x, y = xy(p)
        return f"{x:.3f},{y:.3f}"

    title = (f"FreeShell layout in {n_parts} parts: {len(X)} tiles, {int(retained.sum())} connectors, "
             f"{len(split.joins)} joins between parts")
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width:.2f}mm" height="{height:.2f}mm" '
        f'viewBox="0 0 {width:.3f} {height:.3f}" font-family="sans-serif">',
        f"<title>{escape(title)}</title>",
        '<rect width="100%" height="100%" fill="white"/>',
    ]
    for index in range(n_parts):
        colour = PART_COLOURS[index % len(PART_COLOURS)]
        parts.append(f'<g class="part" data-part="{index + 1}" fill="{colour}" stroke="#555" stroke-width="{stroke:.3f}">')
        parts += [f'<polygon points="{" ".join(pt(p) for p in X[t])}"/>' for t in split.parts[index]]
        parts.append("</g>")
    parts.append(f'<g stroke-width="{3 * stroke:.3f}" stroke-linecap="round">')
    for (f, g), colour, value in zip(link_faces[retained], shrink_colour(shrink[retained], rate), shrink[retained]):
        (x1, y1), (x2, y2) = xy(c2[f]), xy(c2[g])
        parts.append(f'<line x1="{x1:.3f}" y1="{y1:.3f}" x2="{x2:.3f}" y2="{y2:.3f}" stroke="{colour}">'
                     f"<title>shrink {value:.3f}</title></line>")
    parts.append("</g>")

    def edge_ends(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tiles = link_faces[rows].reshape(-1)
        ends = np.repeat(link_vertices[rows], 2, axis=0)
        a = X[tiles, np.argmax(F[tiles] == ends[:, :1], axis=1)]
        b = X[tiles, np.argmax(F[tiles] == ends[:, 1:], axis=1)]
        return tiles, a, b

    join_rows = np.array([j.linkage for j in split.joins], dtype=np.int64)
    inner_cut = np.setdiff1d(np.flatnonzero(~retained), join_rows)
    parts.append(f'<g stroke="#888" stroke-width="{2 * stroke:.3f}" stroke-dasharray="{6 * stroke:.3f},{4 * stroke:.3f}">')
    _, a, b = edge_ends(inner_cut)
    parts += [f'<line x1="{xy(p)[0]:.3f}" y1="{xy(p)[1]:.3f}" x2="{xy(q)[0]:.3f}" y2="{xy(q)[1]:.3f}"/>' for p, q in zip(a, b)]
    parts.append("</g>")
    tiles, a, b = edge_ends(join_rows)
    numbers = np.repeat([j.number for j in split.joins], 2)
    parts.append(f'<g stroke="{JOIN_COLOUR}" stroke-width="{2.5 * stroke:.3f}" stroke-linecap="round">')
    parts += [f'<line class="join" x1="{xy(p)[0]:.3f}" y1="{xy(p)[1]:.3f}" x2="{xy(q)[0]:.3f}" y2="{xy(q)[1]:.3f}"/>'
              for p, q in zip(a, b)]
    parts.append("</g>")
    label = (a + b) / 2 + 0.32 * (c2[tiles] - (a + b) / 2)  # inside the tile, next to its join edge
    size = min(0.36 * edge, 1.6 * font)
    parts.append(f'<g fill="{JOIN_COLOUR}" font-weight="bold" font-size="{size:.2f}" text-anchor="middle" '
                 f'dominant-baseline="central" stroke="#fff" stroke-width="{0.18 * size:.2f}" paint-order="stroke">')
    parts += [f'<text class="join-number" x="{xy(p)[0]:.2f}" y="{xy(p)[1]:.2f}">{k}</text>' for k, p in zip(numbers, label)]
    parts.append("</g>")
    big = max(3 * font, 0.05 * span)
    parts.append(f'<g font-size="{big:.2f}" font-weight="bold" text-anchor="middle" dominant-baseline="central" '
                 f'fill="#222" fill-opacity="0.55">')
    for index, c in enumerate(part_centres):
        x, y = xy(c)
        parts.append(f'<text class="part-label" x="{x:.2f}" y="{y:.2f}">{index + 1}</text>')
    parts.append("</g>")
    y = height - legend_h + font + 2.0
    parts.append(f'<g font-size="{font:.2f}" fill="#222">')
    parts.append(f'<text x="{margin:.2f}" y="{y:.2f}" font-weight="bold">{escape(title)}</text>')
    parts.append(f'<text x="{margin:.2f}" y="{y + 1.5 * font:.2f}">After heating, snap the parts together in this '
                 "order, the join numbered k on one part onto k on the other:</text>")
    for k, step in enumerate(steps, 1):
        parts.append(f'<text class="snap-step" x="{margin:.2f}" y="{y + 1.5 * font * (k + 1):.2f}">{k}. {escape(step)}</text>')
    parts.append("</g>")
    parts.append("</svg>")
    return "\n".join(parts) + "\n"


def _ranges(numbers: list[int]) -> str:
    """``[1, 2, 3, 5]`` -> ``'1-3, 5'``."""
    out, start = [], None
    for i, k in enumerate(numbers):
        if start is None:
            start = k
        if i + 1 == len(numbers) or numbers[i + 1] != k + 1:
            out.append(f"{start}" if start == k else f"{start}-{k}")
            start = None
    return ", ".join(out)
