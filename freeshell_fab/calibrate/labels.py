"""Raised labels for calibration prints: a small stroke font thickened into printable solids.

The font draws the digits, ``. - : /``, space and the capital letters A-Z. Each glyph is a few polylines on a 2 x 4 grid (x right, y up, baseline at y = 0). A text's strokes
become hair-thin rectangles, each offset outward with round joins by half the stroke width
(manifold3d ``CrossSection.offset``, Clipper2) and united, so every stroke prints as a round-ended bar
at least two perimeters wide. ``label_tab`` puts lines of text on a thin base plate (a tab) whose
characters rise to the top of the plate, to be printed with the tiles.

Example
-------
>>> outline = text_section("0.14", height_mm=3.2, stroke_mm=0.8)
>>> round(outline.bounds()[3] - outline.bounds()[1], 2)     # glyph height plus the stroke, mm
4.0
>>> tab = label_tab(["G1", "0.14"], thickness_mm=2.4, relief_mm=0.72)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from freeshell_fab.crosssection import cross_section, round_offset
from freeshell_fab.errors import PlateError

#: Glyph strokes on a 2-wide, 4-high grid; a glyph's advance is its width plus the letter gap.
GLYPHS: dict[str, tuple[tuple[tuple[float, float], ...], ...]] = {
    "0": (((0, 0), (2, 0), (2, 4), (0, 4), (0, 0)), ((0, 0.6), (2, 3.4))),
    "1": (((0.3, 3.2), (1.1, 4), (1.1, 0)), ((0.3, 0), (1.9, 0))),
    "2": (((0, 4), (2, 4), (2, 2), (0, 2), (0, 0), (2, 0)),),
    "3": (((0, 4), (2, 4), (2, 0), (0, 0)), ((0.6, 2), (2, 2))),
    "4": (((0, 4), (0, 1.6), (2, 1.6)), ((1.5, 2.8), (1.5, 0))),
    "5": (((2, 4), (0, 4), (0, 2.2), (2, 2.2), (2, 0), (0, 0)),),
    "6": (((2, 4), (0, 4), (0, 0), (2, 0), (2, 2), (0, 2)),),
    "7": (((0, 4), (2, 4), (0.7, 0)),),
    "8": (((0, 0), (2, 0), (2, 4), (0, 4), (0, 0)), ((0, 2), (2, 2))),
    "9": (((2, 2), (0, 2), (0, 4), (2, 4), (2, 0), (0, 0)),),
    ".": (((0.25, 0), (0.35, 0)),),
    "-": (((0.2, 2), (1.8, 2)),),
    ":": (((0.3, 0.8), (0.4, 0.8)), ((0.3, 3.0), (0.4, 3.0))),
    "/": (((0, 0), (2, 4)),),
    "A": (((0, 0), (0, 3), (1, 4), (2, 3), (2, 0)), ((0, 1.8), (2, 1.8))),
    "B": (((0, 2), (0, 4), (1.5, 4), (2, 3.5), (2, 2.5), (1.5, 2), (0, 2), (0, 0), (1.5, 0), (2, 0.5), (2, 1.5), (1.5, 2)),),
    "C": (((2, 4), (0, 4), (0, 0), (2, 0)),),
    "D": (((0, 0), (0, 4), (1.2, 4), (2, 3.2), (2, 0.8), (1.2, 0), (0, 0)),),
    "E": (((2, 4), (0, 4), (0, 0), (2, 0)), ((0, 2), (1.5, 2))),
    "F": (((2, 4), (0, 4), (0, 0)), ((0, 2), (1.5, 2))),
    "G": (((2, 3.2), (2, 4), (0, 4), (0, 0), (2, 0), (2, 1.8), (1.1, 1.8)),),
    "H": (((0, 0), (0, 4)), ((2, 0), (2, 4)), ((0, 2), (2, 2))),
    "I": (((1, 0), (1, 4)), ((0.4, 4), (1.6, 4)), ((0.4, 0), (1.6, 0))),
    "J": (((2, 4), (2, 0.6), (1.4, 0), (0.6, 0), (0, 0.6)),),
    "K": (((0, 0), (0, 4)), ((2, 4), (0, 1.6)), ((0.8, 2.3), (2, 0))),
    "L": (((0, 4), (0, 0), (2, 0)),),
    "M": (((0, 0), (0, 4), (1, 2.2), (2, 4), (2, 0)),),
    "N": (((0, 0), (0, 4), (2, 0), (2, 4)),),
    "O": (((0, 0), (2, 0), (2, 4), (0, 4), (0, 0)),),
    "P": (((0, 0), (0, 4), (2, 4), (2, 2), (0, 2)),),
    "Q": (((0, 0), (2, 0), (2, 4), (0, 4), (0, 0)), ((1.2, 1.0), (2.0, 0.0))),
    "R": (((0, 0), (0, 4), (2, 4), (2, 2), (0, 2)), ((0.8, 2), (2, 0))),
    "S": (((2, 4), (0.6, 4), (0, 3.4), (0, 2.6), (0.6, 2), (1.4, 2), (2, 1.4), (2, 0.6), (1.4, 0), (0, 0)),),
    "T": (((0, 4), (2, 4)), ((1, 4), (1, 0))),
    "U": (((0, 4), (0, 0), (2, 0), (2, 4)),),
    "V": (((0, 4), (1, 0), (2, 4)),),
    "W": (((0, 4), (0.4, 0), (1, 2), (1.6, 0), (2, 4)),),
    "X": (((0, 0), (2, 4)), ((0, 4), (2, 0))),
    "Y": (((0, 4), (1, 2), (2, 4)), ((1, 2), (1, 0))),
    "Z": (((0, 4), (2, 4), (0, 0), (2, 0)),),
    " ": (),
}
#: Glyph widths in grid units (2 unless narrower).
_WIDTHS = {".": 0.6, ":": 0.7, " ": 1.0, "1": 1.9, "I": 2.0}
_CLEAR_MM = 0.5  # free space between the strokes of neighbouring glyphs, so letters stay apart
_HAIR_MM = 0.01  # half-width of the thin rectangles a stroke starts as


def check_text(text: str, what: str = "label") -> str:
    """``text`` upper-cased, or PlateError naming the first character the font cannot draw.

    >>> check_text("g1")
    'G1'
    """
    upper = text.upper()
    missing = [c for c in upper if c not in GLYPHS]
    if missing:
        drawable = "".join(sorted(GLYPHS)).strip()
        raise PlateError(f"{what} {text!r}: the label font has no character {missing[0]!r} (it draws: {drawable})")
    return upper


def text_strokes(text: str, height_mm: float, stroke_mm: float = 0.8) -> tuple[list[np.ndarray], float]:
    """The stroke centre lines of ``text`` as polylines ((n, 2) arrays, mm), baseline at y = 0 and
    the first glyph at x = 0, and the text's width between the outer centre lines (mm). Glyphs are
    ``height_mm`` tall; neighbours are spaced so ``stroke_mm`` wide strokes keep 0.5 mm apart.

    >>> strokes, width = text_strokes("11", 4.0, 0.8)
    >>> len(strokes), round(width, 2)
    (4, 5.1)
    """
    unit = height_mm / 4.0
    gap = (stroke_mm + _CLEAR_MM) / unit
    strokes: list[np.ndarray] = []
    x = 0.0
    for index, char in enumerate(check_text(text)):
        if index:
            x += gap
        strokes += [(np.asarray(line, dtype=float) + [x, 0.0]) * unit for line in GLYPHS[char]]
        x += _WIDTHS.get(char, 2.0)
    return strokes, x * unit


def _strokes_section(strokes: list[np.ndarray], stroke_mm: float):
    """Every stroke segment as a round-ended bar ``stroke_mm`` wide, united into one CrossSection (mm).

    Each segment starts as a hair-thin rectangle, convex, so its round offset is an exact capsule;
    offsetting the united hairs instead leaves slivers at sharp corners on manifold3d 4 (the 7).
    """
    import manifold3d

    if not strokes:
        return cross_section([])
    a = np.concatenate([s[:-1] for s in strokes])
    b = np.concatenate([s[1:] for s in strokes])
    d = b - a
    length = np.hypot(d[:, 0], d[:, 1])
    # zero-length segments are dots: give them a direction so their rectangle has an area
    d = np.where(length[:, None] > 1e-9, d / np.maximum(length, 1e-9)[:, None], [1.0, 0.0])
    n = np.stack([-d[:, 1], d[:, 0]], axis=1) * _HAIR_MM
    ends = d * _HAIR_MM
    quads = np.stack([a - ends - n, b + ends - n, b + ends + n, a - ends + n], axis=1)
    bars = [round_offset(cross_section([q]), stroke_mm / 2.0 - _HAIR_MM, 16) for q in quads]
    return manifold3d.CrossSection.batch_boolean(bars, manifold3d.OpType.Add)


def text_section(text: str, height_mm: float = 3.2, stroke_mm: float = 0.8, origin_mm=(0.0, 0.0)):
    """The outline of ``text`` (a ``manifold3d.CrossSection``, mm): glyphs ``height_mm`` tall
    (baseline to cap line), strokes ``stroke_mm`` wide with round ends, the baseline's left end
    at ``origin_mm`` (the strokes reach ``stroke_mm / 2`` beyond it).

    >>> text_section("8").area() > 0
    True
    """
    strokes, _ = text_strokes(text, height_mm, stroke_mm)
    return _strokes_section(strokes, stroke_mm).translate(tuple(float(v) for v in origin_mm))


@dataclass(frozen=True)
class LabelStyle:
    """Sizes of a label tab (mm): glyph height, stroke width, line gap and the tab's margin."""

    height_mm: float = 3.2
    stroke_mm: float = 0.8
    line_gap_mm: float = 1.4
    margin_mm: float = 1.2

    def block_size(self, lines: list[str]) -> tuple[float, float]:
        """(width, height) in mm of the tab that holds ``lines``."""
        width = max(text_strokes(line, self.height_mm, self.stroke_mm)[1] for line in lines)
        height = len(lines) * self.height_mm + (len(lines) - 1) * self.line_gap_mm
        pad = 2 * self.margin_mm + self.stroke_mm
        return width + pad, height + pad


def lines_section(lines: list[str], style: LabelStyle = LabelStyle(), centre_mm=(0.0, 0.0)):
    """The outline of several centred text lines, first line on top, centred on ``centre_mm``.

    >>> lines_section(["G1", "0.14"], LabelStyle(), (50.0, 50.0)).bounds()[1] < 50.0
    True
    """
    import manifold3d

    pitch = style.height_mm + style.line_gap_mm
    total = len(lines) * style.height_mm + (len(lines) - 1) * style.line_gap_mm
    parts = []
    for row, line in enumerate(lines):
        width = text_strokes(line, style.height_mm, style.stroke_mm)[1]
        baseline = total / 2.0 - style.height_mm - row * pitch
        origin = (centre_mm[0] - width / 2.0, centre_mm[1] + baseline)
        parts.append(text_section(line, style.height_mm, style.stroke_mm, origin))
    return manifold3d.CrossSection.batch_boolean(parts, manifold3d.OpType.Add)


def label_tab(
    lines: list[str],
    thickness_mm: float,
    relief_mm: float,
    style: LabelStyle = LabelStyle(),
    centre_mm=(0.0, 0.0),
):
    """A label tab: a rectangular base ``thickness_mm - relief_mm`` thick with ``lines`` of raised
    text rising ``relief_mm`` above it to ``thickness_mm`` (mm), centred on ``centre_mm``.
    Returns ``(solid, base outline)``: a ``manifold3d.Manifold`` with z in [0, thickness_mm] and
    the tab's footprint (``CrossSection``).

    >>> solid, footprint = label_tab(["75C"], thickness_mm=1.2, relief_mm=0.48)
    >>> round(solid.bounding_box()[5], 2)
    1.2
    """
    import manifold3d

    if not 0.0 < relief_mm < thickness_mm:
        raise PlateError(f"label relief {relief_mm:g} mm must be between 0 and the tab thickness {thickness_mm:g} mm")
    width, height = style.block_size(lines)
    footprint = manifold3d.CrossSection.square((width, height), center=True).translate(
        (float(centre_mm[0]), float(centre_mm[1]))
    )
    base = footprint.extrude(thickness_mm - relief_mm)
    # the characters reach into the base slightly so the union fuses them (touching faces do not merge)
    text = lines_section(lines, style, centre_mm).extrude(relief_mm + 0.01).translate((0.0, 0.0, thickness_mm - relief_mm - 0.01))
    return base + text, footprint
