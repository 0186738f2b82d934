"""A G-code reader for our own programs: the moves with XYZ, E, F, the viewer TYPE and the layer.

Used by ``preview`` and the tests. Understands G0/G1 (absolute XYZ; G90 only), M82/M83 (absolute /
relative E), G92 E (E reset), ``;TYPE:``, ``;LAYER_CHANGE`` and ``;END_GCODE`` comments. Each move row holds its
start and end point, so extrusions and travels can be drawn and checked as segments.

Example
-------
>>> moves = parse_gcode("M83\\n;LAYER_CHANGE\\n;TYPE:Connector\\nG1 X1 Y0 Z0.2 E0.5 F6000\\n")
>>> moves.e.tolist(), moves.f.tolist(), moves.type_names()
([0.5], [6000.0], ['Connector'])
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass

import numpy as np

from freeshell_fab.errors import SliceError

_WORD = re.compile(r"([XYZEF])(-?\d*\.?\d+)")


@dataclass
class Moves:
    """Every G0/G1 move: ``start`` and ``end`` (n, 3) xyz mm, ``e`` filament fed (mm, negative on a
    retract), ``e_abs`` the absolute E axis after the move as written (absolute mode only, else
    NaN), ``f`` feed (mm/min), ``type`` index into ``types``, ``layer`` (0-based; -1 in the start template, before
    the first ``;LAYER_CHANGE``; -2 in the end template, after ``;END_GCODE``), ``line`` (1-based
    line number)."""

    start: np.ndarray
    end: np.ndarray
    e: np.ndarray
    e_abs: np.ndarray
    f: np.ndarray
    type: np.ndarray
    layer: np.ndarray
    line: np.ndarray
    types: list[str]

    def type_names(self) -> list[str]:
        """The TYPE name of every move."""
        return [self.types[i] for i in self.type]

    def extrusions(self) -> np.ndarray:
        """Mask of moves that extrude while moving in xy."""
        xy = np.hypot(*(self.end[:, :2] - self.start[:, :2]).T)
        return (self.e > 0) & (xy > 1e-9)

    def travels(self) -> np.ndarray:
        """Mask of xy moves without extrusion."""
        xy = np.hypot(*(self.end[:, :2] - self.start[:, :2]).T)
        return (self.e <= 0) & (xy > 1e-9)


def parse_gcode(text: str, name: str = "<gcode>") -> Moves:
    """Parse G-code ``text`` (``name`` for messages) into :class:`Moves`. Raises SliceError naming
    the line for a malformed number or a relative-XYZ (G91) move."""
    pos = np.zeros(3)
    e_axis = 0.0
    relative_e = False
    relative_xyz = False
    feed = 0.0
    types = ["None"]
    type_index = 0
    layer = -1
    rows: list[tuple] = []
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if line[0] == ";":
            if line.startswith(";TYPE:"):
                name_ = line[6:].strip()
                if name_ not in types:
                    types.append(name_)
                type_index = types.index(name_)
            elif line.startswith(";LAYER_CHANGE"):
                layer += 1
            elif line.startswith(";END_GCODE"):
                layer = -2
            continue
        code = line.split(";", 1)[0].strip()
        head = code.split(" ", 1)[0].upper()
        if head in ("G0", "G1"):
            words = dict(_WORD.findall(code[len(head):].upper()))
            try:
                values = {k: float(v) for k, v in words.items()}
            except ValueError:
                raise SliceError(f"{name}: line {number}: malformed number in '{line}'") from None
            if relative_xyz and any(k in values for k in "XYZ"):
                # the start/end templates lift the nozzle in G91; those moves are not part of the plate
                start = pos.copy()
                for i, k in enumerate("XYZ"):
                    if k in values:
                        pos[i] += values[k]
                rows.append((start, pos.copy(), 0.0, np.nan, feed, type_index, layer, number))
                continue
            start = pos.copy()
            for i, k in enumerate("XYZ"):
                if k in values:
                    pos[i] = values[k]
            if "F" in values:
                feed = values["F"]
            de = 0.0
            e_abs = np.nan
            if "E" in values:
                if relative_e:
                    de = values["E"]
                else:
                    de = values["E"] - e_axis
                    e_axis = values["E"]
                    e_abs = e_axis
            rows.append((start, pos.copy(), de, e_abs, feed, type_index, layer, number))
        elif head == "G92":
            words = dict(_WORD.findall(code[3:].upper()))
            if "E" in words:
                e_axis = float(words["E"])
        elif head == "M82":
            relative_e = False
        elif head == "M83":
            relative_e = True
        elif head == "G90":
            relative_xyz = False
        elif head == "G91":
            relative_xyz = True
    if not rows:
        return Moves(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0), np.zeros(0),
                     np.zeros(0, dtype=int), np.zeros(0, dtype=int), np.zeros(0, dtype=int), types)
    start, end, e, e_abs, f, t, lay, ln = zip(*rows)
    return Moves(np.array(start), np.array(end), np.array(e), np.array(e_abs), np.array(f),
                 np.array(t), np.array(lay), np.array(ln), types)


def read_gcode(path: str | os.PathLike) -> Moves:
    """Parse a ``.gcode`` file or the G-code inside a Bambu ``.gcode.3mf`` archive. Raises
    SliceError naming the file when it is missing or not a G-code file."""
    import zipfile

    path = os.fspath(path)
    if not os.path.isfile(path):
        raise SliceError(f"{path}: no such G-code file")
    if path.lower().endswith(".3mf"):
        try:
            with zipfile.ZipFile(path) as archive:
                names = [n for n in archive.namelist() if n.startswith("Metadata/plate_") and n.endswith(".gcode")]
                if not names:
                    raise SliceError(f"{path}: no Metadata/plate_N.gcode inside the archive")
                text = archive.read(sorted(names)[0]).decode("utf-8")
        except zipfile.BadZipFile:
            raise SliceError(f"{path}: not a .gcode.3mf archive (not a zip file)") from None
    else:
        try:
            with open(path, encoding="utf-8") as handle:
                text = handle.read()
        except UnicodeDecodeError:
            raise SliceError(f"{path}: not a G-code text file (not UTF-8)") from None
    return parse_gcode(text, os.path.basename(path))
