"""SVG preview of a G-code program: a top view of one layer or of all layers.

Extrusions are drawn as lines one bead wide, coloured by viewer type (connectors blue, tile
perimeters orange, tile infill yellow); travels are thin grey lines. Coordinates are bed mm
(y up, as on the printer).

Example
-------
>>> svg = render_svg(read_gcode("plate.gcode"), layer=5)
>>> svg.startswith("<svg")
True
"""

from __future__ import annotations

import numpy as np

from freeshell_fab.errors import SliceError

COLOURS = {"Connector": "#2f8cff", "Tile perimeter": "#e8891c", "Tile infill": "#f2c94c"}
OTHER_COLOUR = "#9b59b6"
TRAVEL_COLOUR = "#8a8a8a"


def _path_data(start: np.ndarray, end: np.ndarray, top: float) -> str:
    """SVG path data of segments start -> end (xy mm), y flipped about ``top``."""
    return " ".join(
        f"M{a:.3f} {top - b:.3f}L{c:.3f} {top - d:.3f}"
        for a, b, c, d in np.column_stack([start[:, :2], end[:, :2]]).tolist()
    )


def render_svg(moves, layer: int | None = None, line_width_mm: float = 0.45, name: str = "G-code") -> str:
    """An SVG document of ``moves`` (from :func:`freeshell_fab.slicer.parse.read_gcode`): layer
    ``layer`` (0-based, as counted by ``;LAYER_CHANGE``) or all layers; widths in mm. Raises
    SliceError when the layer does not exist or nothing is extruded."""
    layers = int(moves.layer.max()) + 1 if len(moves.layer) else 0
    if layer is not None and not 0 <= layer < layers:
        raise SliceError(f"--layer {layer}: {name} has layers 0..{layers - 1}" if layers else f"--layer {layer}: {name} has no ;LAYER_CHANGE layers")
    keep = moves.layer >= 0 if layer is None else moves.layer == layer
    extrude = moves.extrusions() & keep
    if not extrude.any():
        raise SliceError(f"{name}: no extrusion moves to draw")
    travel = moves.travels() & keep & (moves.layer >= 0)
    points = np.vstack([moves.start[extrude, :2], moves.end[extrude, :2]])
    lo, hi = points.min(axis=0) - 2.0, points.max(axis=0) + 2.0
    top = lo[1] + hi[1]  # flip y inside the same box
    names = moves.type_names()
    groups = []
    if layer is not None:
        groups.append(
            f'<path stroke="{TRAVEL_COLOUR}" stroke-width="{line_width_mm / 6:.3f}" fill="none" '
            f'd="{_path_data(moves.start[travel], moves.end[travel], top)}"/>'
        )
    kinds = np.array(names)
    for kind in sorted(set(kinds[extrude])):
        mask = extrude & (kinds == kind)
        data = _path_data(moves.start[mask], moves.end[mask], top)
        groups.append(
            f'<path stroke="{COLOURS.get(kind, OTHER_COLOUR)}" stroke-width="{line_width_mm:.3f}" fill="none" '
            f'stroke-linecap="round" d="{data}"><title>{kind}</title></path>'
        )
    title = f"{name} layer {layer}" if layer is not None else f"{name}, all {layers} layers"
    w, h = hi - lo
    legend = "".join(
        f'<text x="{lo[0] + 1:.2f}" y="{lo[1] + 3 + 3 * i:.2f}" font-size="2.5" fill="{c}">{k}</text>'
        for i, (k, c) in enumerate((k, COLOURS.get(k, OTHER_COLOUR)) for k in sorted(set(kinds[extrude])))
    )
    return (
        f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="{lo[0]:.3f} {lo[1]:.3f} {w:.3f} {h:.3f}" '
        f'width="{w * 4:.0f}" height="{h * 4:.0f}">\n<title>{title}</title>\n'
        f'<rect x="{lo[0]:.3f}" y="{lo[1]:.3f}" width="{w:.3f}" height="{h:.3f}" fill="#1e1e22"/>\n'
        + "\n".join(groups) + "\n" + legend + "\n</svg>\n"
    )
