"""The calibration prints of the paper's "Parameter Selection" section and Table 2.

- :func:`gap_rate_print`: flat-plate units, two congruent tiles and one connector each, one unit per
  gap rate r = a / b (a the gap, b the connector length = centroid distance), one row per parameter
  group (G1: connector layer 0.06 mm, slot clearance s = 0.36 mm; G2: 0.06, 0.30; G3: 0.08, 0.30).
  Each unit is a tiny :class:`~freeshell_fab.layout.Layout` fed through the product's
  :func:`~freeshell_fab.plate.build_plate` and :func:`~freeshell_fab.slicer.slice_plate`, so a unit
  prints exactly as a linkage of a real plate does.
- :func:`shrink_print`: the 20 mm test sheets of Table 2, connector layers (0.06 mm at 100 mm/s)
  with every bead along x, one sheet per bath temperature.
- :func:`tile_speed_print`: single tiles at a sweep of tile speeds, one row per tile layer height
  (the paper's G4-G8), to find the fastest setting whose tiles do not shrink.

Every piece carries a raised label tab (:mod:`.labels`). Units are mm, mm/s and degrees C.

Example
-------
>>> from freeshell_fab.calibrate.assemble import save_calibration
>>> profile = resolve_profile("x1-pla")
>>> cal = gap_rate_print(profile, parse_rates("0.08:0.20:0.02"), parse_gap_groups("G1,G2,G3"))
>>> len(cal.units), save_calibration(cal, "cal.gcode.3mf") is not None
(21, True)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydantic import ValidationError

from freeshell_fab.calibrate.assemble import (
    CalibrationPrint,
    CalibrationUnit,
    PlacedPlate,
    grid_origins,
    layer_tops,
    merge_toolpaths,
    piece_toolpaths,
)
from freeshell_fab.calibrate.labels import LabelStyle, check_text, label_tab
from freeshell_fab.errors import PlateError, ProfileError
from freeshell_fab.progress import ProgressCallback, no_progress

#: The paper's gap rates: Fig. "Parameter selection" (a) sweeps r around the 0.14 that closes.
PAPER_RATES = "0.08:0.20:0.02"
#: Table 2's bath temperatures, degrees C.
PAPER_TEMPERATURES = (70.0, 75.0, 80.0)
#: Tile layer heights of G4-G8, mm: increasing to the paper's G8 = 0.30 mm, each a multiple of the
#: 0.06 mm connector layer so the winner stacks with the connector band (the paper gives only G8's).
PAPER_TILE_GROUPS = {"G4": 0.06, "G5": 0.12, "G6": 0.18, "G7": 0.24, "G8": 0.30}
#: The largest layer height a nozzle prints well, as a share of its diameter (PrusaSlicer's default
#: maximum is the same 75 %).
MAX_LAYER_SHARE = 0.75
#: How far a label tab reaches over the apex of the tile it hangs from, mm (the joint).
TAB_OVERLAP_MM = 2.0
#: The bridge from a test sheet to its tab: width and length, mm.
BRIDGE_MM = (3.0, 1.5)
#: Raised height of label characters, in layers of the piece.
RELIEF_LAYERS = 3


@dataclass(frozen=True)
class GapGroup:
    """A gap-rate parameter set: ``name`` (its label), connector layer height and slot clearance s (mm)."""

    name: str
    connector_layer_mm: float
    clearance_mm: float


PAPER_GAP_GROUPS = {
    "G1": GapGroup("G1", 0.06, 0.36),
    "G2": GapGroup("G2", 0.06, 0.30),
    "G3": GapGroup("G3", 0.08, 0.30),
}


# ----------------------------------------------------------------------------- parsing


def _number(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ProfileError(f"{what}: {text.strip()!r} is not a number") from None
    if not math.isfinite(value):
        raise ProfileError(f"{what}: {text.strip()!r} is not a finite number")
    return value


def parse_numbers(text: str, what: str, limit: int = 60) -> np.ndarray:
    """Numbers from ``START:STOP:STEP`` (inclusive of STOP) or a comma list ``a,b,c``, sorted.

    Raises ProfileError (one line naming ``what`` and the bad part) on non-numbers, a step that is
    not positive, STOP below START, or more than ``limit`` values.

    >>> parse_numbers("0.08:0.20:0.02", "--rates").round(2).tolist()
    [0.08, 0.1, 0.12, 0.14, 0.16, 0.18, 0.2]
    """
    text = text.strip()
    if not text:
        raise ProfileError(f"{what}: empty; give START:STOP:STEP or a comma list, e.g. 0.08:0.20:0.02")
    if ":" in text:
        parts = text.split(":")
        if len(parts) != 3:
            raise ProfileError(f"{what} {text!r}: expected START:STOP:STEP, e.g. 0.08:0.20:0.02")
        start, stop, step = (_number(p, f"{what} {text!r}") for p in parts)
        if step <= 0:
            raise ProfileError(f"{what} {text!r}: STEP {step:g} must be positive")
        if stop < start:
            raise ProfileError(f"{what} {text!r}: STOP {stop:g} is below START {start:g}")
        count = int(math.floor((stop - start) / step + 1e-9)) + 1
        if count > limit:
            raise ProfileError(f"{what} {text!r}: {count} values; at most {limit} fit a calibration print")
        values = start + step * np.arange(count)
    else:
        values = np.array([_number(p, f"{what} {text!r}") for p in text.split(",") if p.strip()])
        if len(values) > limit:
            raise ProfileError(f"{what} {text!r}: {len(values)} values; at most {limit} fit a calibration print")
    values = np.unique(np.round(values, 9))
    return values


def parse_rates(text: str = PAPER_RATES) -> np.ndarray:
    """Gap rates r = a / b from ``--rates`` text (see :func:`parse_numbers`); each in (0, 0.5).

    >>> parse_rates("0.1,0.14").tolist()
    [0.1, 0.14]
    """
    rates = parse_numbers(text, "--rates")
    bad = rates[(rates <= 0) | (rates >= 0.5)]
    if len(bad):
        raise ProfileError(f"--rates {text!r}: gap rate {bad[0]:g} is outside 0 < r < 0.5 (r = gap / connector length)")
    return rates


def parse_gap_groups(text: str = "G1,G2,G3") -> list[GapGroup]:
    """Gap-rate parameter sets from ``--groups``: paper names (G1, G2, G3) and user sets
    ``NAME=LAYER/S`` (connector layer height and slot clearance, mm), comma separated.

    >>> [g.name for g in parse_gap_groups("G1,A=0.06/0.42")]
    ['G1', 'A']
    """
    groups: list[GapGroup] = []
    for item in (part.strip() for part in text.split(",")):
        if not item:
            continue
        if "=" in item:
            name, _, spec = item.partition("=")
            name = check_text(name.strip(), "--groups name")
            layer, sep, clearance = spec.partition("/")
            if not sep or not name:
                raise ProfileError(f"--groups {item!r}: a user set is NAME=LAYER/S, e.g. A=0.06/0.42 (mm)")
            groups.append(GapGroup(name, _number(layer, f"--groups {item!r}"), _number(clearance, f"--groups {item!r}")))
        elif item.upper() in PAPER_GAP_GROUPS:
            groups.append(PAPER_GAP_GROUPS[item.upper()])
        else:
            raise ProfileError(
                f"--groups {item!r}: unknown group; use G1, G2, G3 (the paper's) or NAME=LAYER/S, e.g. A=0.06/0.42"
            )
    names = [g.name for g in groups]
    if not groups:
        raise ProfileError("--groups: no group given; e.g. G1,G2,G3")
    if len(set(names)) != len(names):
        raise ProfileError(f"--groups {text!r}: group {next(n for n in names if names.count(n) > 1)!r} is given twice")
    return groups


def parse_tile_groups(text: str = "G4,G5,G6,G7,G8") -> dict[str, float]:
    """Tile layer heights (mm) by group name from ``--groups``: paper names G4-G8 or ``NAME=LAYER``.

    >>> parse_tile_groups("G8,X=0.24")
    {'G8': 0.3, 'X': 0.24}
    """
    groups: dict[str, float] = {}
    for item in (part.strip() for part in text.split(",")):
        if not item:
            continue
        if "=" in item:
            name, _, layer = item.partition("=")
            name = name.strip()  # shown in the table only: the tiles' labels give H and F
            if not name:
                raise ProfileError(f"--groups {item!r}: a user set is NAME=LAYER, e.g. X=0.24 (mm)")
            height = _number(layer, f"--groups {item!r}")
        elif item.upper() in PAPER_TILE_GROUPS:
            name, height = item.upper(), PAPER_TILE_GROUPS[item.upper()]
        else:
            raise ProfileError(f"--groups {item!r}: unknown group; use G4-G8 (the paper's) or NAME=LAYER, e.g. X=0.24")
        if not 0.04 <= height <= 0.4:
            raise ProfileError(f"--groups {item!r}: tile layer height {height:g} mm is outside 0.04-0.4 mm")
        if name in groups:
            raise ProfileError(f"--groups {text!r}: group {name!r} is given twice")
        groups[name] = height
    if not groups:
        raise ProfileError("--groups: no group given; e.g. G4,G5,G6,G7,G8")
    return groups


# ----------------------------------------------------------------------------- geometry helpers


def gap_for_rate(edge_mm: float, rate: float) -> float:
    """The gap a (mm) between two equilateral tiles of edge ``edge_mm`` whose connector (centroid
    to centroid, b = edge / sqrt(3) + a) has gap rate ``rate`` = a / b: a = E r / (sqrt(3) (1 - r)).

    >>> round(gap_for_rate(12.0, 0.14), 4)
    1.1278
    """
    return edge_mm * rate / (math.sqrt(3.0) * (1.0 - rate))


def with_process(profile, what: str, **updates):
    """``profile`` with process fields replaced (validated: layers must stack, ranges hold);
    a ProfileError names ``what`` (the group) on a bad combination.

    >>> grouped = with_process(resolve_profile("x1-pla"), "group G3", connector_layer_height_mm=0.08)
    >>> grouped.process.connector_layer_height_mm
    0.08
    """
    from freeshell_fab.profiles import ProcessProfile

    try:
        process = ProcessProfile.model_validate({**profile.process.model_dump(), **updates})
    except ValidationError as error:
        first = error.errors(include_url=False)[0]
        where = ".".join(str(p) for p in first["loc"])
        message = first["msg"].removeprefix("Value error, ")
        raise ProfileError(f"{what}: {'process.' + where + ': ' if where else ''}{message}") from None
    return profile.model_copy(update={"process": process})


def _label_value(value: float) -> str:
    """A short label number: 0.14 -> '0.14', 0.125 -> '0.125', 75.0 -> '75'."""
    text = f"{value:.3f}".rstrip("0").rstrip(".")
    return f"{value:.2f}" if 0 < abs(value) < 1 and len(text) < 4 else text


def _triangle(edge_mm: float) -> np.ndarray:
    """An equilateral triangle (3, 2) mm, apex down at (0, -h), its top edge on y = 0, CCW."""
    h = edge_mm * math.sqrt(3.0) / 2.0
    return np.array([[-edge_mm / 2.0, 0.0], [0.0, -h], [edge_mm / 2.0, 0.0]])


def _tile_edge(profile, edge_mm: float | None) -> float:
    """The tile edge (mm): ``edge_mm``, else the process's remeshing edge; within 3-60 mm like it."""
    edge = float(profile.process.edge_length_mm if edge_mm is None else edge_mm)
    if not 3.0 <= edge <= 60.0:
        raise PlateError(f"--tile-edge {edge:g} mm: tiles are 3-60 mm (process.edge_length_mm's range)")
    return edge


def _style(profile) -> LabelStyle:
    """Label strokes two line widths wide, so each prints as a closed perimeter loop."""
    return LabelStyle(stroke_mm=max(0.8, 2 * profile.process.line_width_mm - 0.1))


# ----------------------------------------------------------------------------- gap-rate units


def _gap_unit_frame(edge_mm: float, gap_mm: float, tab_size: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Footprint (width, height) and lower-left corner (mm) of a gap-rate unit in its own frame:
    shared edge on y = 0 centred at x = 0, tile f below, tile g above at gap ``gap_mm``, the tab
    hanging from f's apex."""
    h = edge_mm * math.sqrt(3.0) / 2.0
    width = max(edge_mm, tab_size[0])
    bottom = -h + TAB_OVERLAP_MM - tab_size[1]
    return np.array([width, h + gap_mm - bottom]), np.array([-width / 2.0, bottom])


def gap_units_layout(edge_mm: float, gaps_mm: np.ndarray, centres_mm: np.ndarray):
    """The Layout of gap-rate units: unit k is two equilateral tiles (edge ``edge_mm``) sharing an
    edge along x centred at ``centres_mm[k]`` (bed mm), tile g moved ``gaps_mm[k]`` away from f along
    the connector, one retained linkage each; the target is the flat, closed pair.

    >>> layout = gap_units_layout(12.0, np.array([1.0]), np.array([[100.0, 100.0]]))
    >>> layout.tile_array().shape, len(layout.linkages)
    ((2, 3, 2), 1)
    """
    from freeshell_fab.layout import Layout

    h = edge_mm * math.sqrt(3.0) / 2.0
    base = np.array([[-edge_mm / 2.0, 0.0], [edge_mm / 2.0, 0.0], [0.0, -h], [0.0, h]])
    centres = np.asarray(centres_mm, dtype=float).reshape(-1, 2)
    k = len(centres)
    verts2d = (base[None] + centres[:, None]).reshape(-1, 2)
    first = 4 * np.arange(k)[:, None]
    faces_f = first + np.array([0, 2, 1])  # CCW, below the shared edge
    faces_g = first + np.array([1, 3, 0])  # CCW, above it
    faces = np.stack([faces_f, faces_g], axis=1).reshape(-1, 3)
    tiles = verts2d[faces].copy()
    tiles[1::2, :, 1] += np.asarray(gaps_mm, dtype=float)[:, None]
    vertices = np.column_stack([verts2d, np.zeros(len(verts2d))])
    linkages = [{"faces": (2 * i, 2 * i + 1), "vertices": (4 * i, 4 * i + 1)} for i in range(k)]
    return Layout(
        target={"vertices": vertices.tolist(), "faces": faces.tolist()},
        tiles=tiles.tolist(),
        linkages=linkages,
        params={"edge_mm": edge_mm, "gaps_mm": np.asarray(gaps_mm).tolist()},
    )


def _place_plate(plate, layout) -> PlacedPlate:
    """The plate's solids moved back to the layout's own (bed) coordinates: build_plate centres a
    plate on the bed, a calibration grid places each group itself."""
    if abs(plate.metrics.rotation_deg) > 1e-9:
        raise PlateError(f"calibration group was rotated by {plate.metrics.rotation_deg:g} degrees to fit the bed")
    tiles = layout.tile_array()
    faces, _, kept = layout.linkage_arrays()
    wanted = tiles[faces[kept][0, 0]].mean(axis=0)
    shift = wanted - np.asarray(plate.connector_axes)[0, 0]
    return PlacedPlate(
        tiles=plate.tiles.translate((float(shift[0]), float(shift[1]), 0.0)),
        connectors=plate.connectors.translate((float(shift[0]), float(shift[1]), 0.0)),
        connector_axes=np.asarray(plate.connector_axes) + shift,
        connector_band_mm=tuple(plate.connector_band_mm),
        thickness_mm=plate.thickness_mm,
    )


def gap_rate_print(profile, rates, groups: list[GapGroup], edge_mm: float | None = None,
                   progress: ProgressCallback | None = None) -> CalibrationPrint:
    """The gap-rate calibration print: one unit per rate in ``rates`` (r = a / b) and group, a row
    per group, on ``profile``'s bed. ``edge_mm`` is the tile edge (default
    ``process.edge_length_mm``, the product's). Each group prints with the profile's process but
    its own connector layer height and slot clearance.

    Output: a :class:`CalibrationPrint` whose units carry the rate, the gap a and the connector
    length b (mm). Raises PlateError when the grid does not fit the bed, ProfileError when a group's
    settings do not stack with the process's layers. ``progress`` hears of each group as it is built.

    >>> cal = gap_rate_print(resolve_profile("x1-pla"), parse_rates("0.1,0.14"), parse_gap_groups("G1"))
    >>> [u.settings["gap_mm"] for u in cal.units]
    [0.7698, 1.1278]
    """
    import manifold3d

    from freeshell_fab.plate import build_plate
    from freeshell_fab.slicer import slice_plate

    edge = _tile_edge(profile, edge_mm)
    rates = np.asarray(rates, dtype=float)
    style = _style(profile)
    specs = []
    for group in groups:
        gprof = with_process(
            profile, f"group {group.name}",
            connector_layer_height_mm=group.connector_layer_mm, slot_clearance_mm=group.clearance_mm,
        )
        for rate in rates:
            gap = gap_for_rate(edge, float(rate))
            lines = [group.name, _label_value(float(rate))]
            size, corner = _gap_unit_frame(edge, gap, style.block_size(lines))
            specs.append((group, gprof, float(rate), gap, lines, size, corner))
    origins = grid_origins([s[5] for s in specs], [s[0].name for s in specs], profile.printer, "gap-rate units")

    h = edge * math.sqrt(3.0) / 2.0
    toolpaths, tiles_all, connectors_all, units = [], [], [], []
    report = progress or no_progress
    for index, group in enumerate(groups):
        report(index / len(groups), f"group {group.name}")
        rows = [(spec, origin) for spec, origin in zip(specs, origins) if spec[0] is group]
        gprof = rows[0][0][1]
        process = gprof.process
        centres = np.array([origin - spec[6] for spec, origin in rows])  # shared-edge centres, bed mm
        gaps = np.array([spec[3] for spec, _ in rows])
        layout = gap_units_layout(edge, gaps, centres)
        placed = _place_plate(build_plate(layout, gprof), layout)
        relief = RELIEF_LAYERS * process.tile_layer_height_mm
        tabs = []
        for (spec, origin), centre in zip(rows, centres):
            tab_w, tab_h = style.block_size(spec[4])
            tab_centre = centre + (0.0, -h + TAB_OVERLAP_MM - tab_h / 2.0)
            tabs.append(label_tab(spec[4], process.tile_thickness_mm, relief, style, tab_centre)[0])
            b = edge / math.sqrt(3.0) + spec[3]
            units.append(CalibrationUnit(
                label=spec[4], group=group.name, value=spec[2],
                settings={"gap_mm": round(spec[3], 4), "connector_mm": round(b, 4),
                          "connector_layer_mm": group.connector_layer_mm, "clearance_mm": group.clearance_mm,
                          "connector_speed_mm_s": process.connector_speed_mm_s},
                bbox_mm=(float(origin[0]), float(origin[1]), float(origin[0] + spec[5][0]), float(origin[1] + spec[5][1])),
            ))
        tiles = manifold3d.Manifold.batch_boolean([placed.tiles, *tabs], manifold3d.OpType.Add)
        placed = PlacedPlate(tiles, placed.connectors, placed.connector_axes, placed.connector_band_mm, placed.thickness_mm)
        toolpaths.append(slice_plate(placed, gprof))
        tiles_all.append(tiles)
        connectors_all.append(placed.connectors)

    temperature = profile.process.bath_temperature_c
    measures = f"-m RATE:GAP per unit (e.g. -m {_label_value(rates[0])}:0 -m {_label_value(rates[-1])}:0.4)"
    instructions = [
        f"Heat: lay the print in a water bath at {temperature:g} C (process.bath_temperature_c) for at least "
        f"1 minute, until the connectors stop pulling (the paper heats its units for more than 1 minute).",
        "Measure: for every unit, the gap a' left between its two tiles, in mm (the mean of both ends of "
        "the gap; 0 when the tiles touch along the whole edge). Labels: group on top, gap rate r = a/b below.",
        f"Record: freeshell-fab calibrate record --material {profile.material.name} --test gap-rate "
        f"--temperature {temperature:g} {measures} with the units of the group printed with your process "
        "(G1 for the shipped one); the rate and spread that best explain which units closed and which stayed "
        "open become the material's shrink_rate and shrink_spread at that temperature, and the next job "
        "designs its margins and predicts with them.",
        "For the spread, more units tell more: print the test again, or heat copies at other temperatures (e.g. "
        "75 and 80 C) and record each unit as -m TEMP:RATE:GAP.",
    ]
    return CalibrationPrint(
        test="gap-rate",
        tiles=manifold3d.Manifold.batch_boolean(tiles_all, manifold3d.OpType.Add),
        connectors=manifold3d.Manifold.batch_boolean(connectors_all, manifold3d.OpType.Add),
        toolpaths=merge_toolpaths(toolpaths),
        units=units,
        profile=profile,
        instructions=instructions,
    )


# ----------------------------------------------------------------------------- shrink sheets


def shrink_print(profile, temperatures=PAPER_TEMPERATURES, sheet_mm: float = 20.0,
                 progress: ProgressCallback | None = None) -> CalibrationPrint:
    """Table 2's shrink test sheets: one ``sheet_mm`` square sheet per bath temperature in
    ``temperatures`` (degrees C), ``process.connector_thickness_mm`` thick, printed as connectors are
    (``connector_layer_height_mm`` layers at ``connector_speed_mm_s``) with every bead along x, so the
    shrink along the pull direction is what the sheet's x length loses. Each sheet hangs by a short
    bridge at the middle of its lower edge (which the x shrink does not move) from a rigid tab
    labelled with its temperature. ``progress`` hears of each sheet.

    >>> [u.label for u in shrink_print(resolve_profile("mk4-pla"), [75, 80]).units]
    [['75C'], ['80C']]
    """
    import manifold3d

    process = profile.process
    temps = [float(t) for t in temperatures]
    bad = [t for t in temps if not 0.0 < t < 100.0]
    if bad:
        raise ProfileError(f"--temperatures: {bad[0]:g} C is not a water bath temperature (0-100 C)")
    if not 5.0 <= sheet_mm <= 100.0:
        raise PlateError(f"--sheet {sheet_mm:g} mm: a test sheet is 5-100 mm (Table 2 uses 20 mm)")
    style = _style(profile)
    tab_tops = layer_tops(process.first_layer_height_mm + 3 * process.tile_layer_height_mm,
                          process.tile_layer_height_mm, process.first_layer_height_mm)
    tab_t = float(tab_tops[-1])
    relief = 2 * process.tile_layer_height_mm
    specs = []
    for temp in temps:
        lines = [f"{_label_value(temp)}C"]
        tab_w, tab_h = style.block_size(lines)
        specs.append((temp, lines, (tab_w, tab_h), np.array([max(sheet_mm, tab_w), sheet_mm + BRIDGE_MM[1] + tab_h])))
    origins = grid_origins([s[3] for s in specs], [0] * len(specs), profile.printer, "shrink sheets")
    sheet_tops = layer_tops(process.connector_thickness_mm, process.connector_layer_height_mm)
    toolpaths, sheets, tabs, units = [], [], [], []
    report = progress or no_progress
    for index, ((temp, lines, (_, tab_h), size), origin) in enumerate(zip(specs, origins)):
        report(index / len(specs), f"sheet {lines[0]}")
        cx = origin[0] + size[0] / 2.0
        sheet_y = origin[1] + tab_h + BRIDGE_MM[1]
        sheet = manifold3d.Manifold.cube((sheet_mm, sheet_mm, float(sheet_tops[-1]))).translate(
            (cx - sheet_mm / 2.0, sheet_y, 0.0))
        tab, _ = label_tab(lines, tab_t, relief, style, (cx, origin[1] + tab_h / 2.0))
        # the bridge reaches from inside the tab to the sheet's edge: it touches the sheet, the
        # first sheet bead fuses to it, and no volume is printed twice
        bridge = manifold3d.Manifold.cube((BRIDGE_MM[0], BRIDGE_MM[1] + 0.5, tab_t - relief)).translate(
            (cx - BRIDGE_MM[0] / 2.0, sheet_y - BRIDGE_MM[1] - 0.5, 0.0))
        tab = tab + bridge
        toolpaths.append(piece_toolpaths(sheet, sheet_tops, profile, "connector", process.connector_speed_mm_s))
        toolpaths.append(piece_toolpaths(tab, tab_tops, profile, "tile", process.tile_speed_mm_s, process.first_layer_speed_mm_s))
        sheets.append(sheet)
        tabs.append(tab)
        units.append(CalibrationUnit(
            label=lines, group="sheet", value=temp,
            settings={"sheet_mm": sheet_mm, "thickness_mm": float(sheet_tops[-1]),
                      "connector_layer_mm": process.connector_layer_height_mm,
                      "connector_speed_mm_s": process.connector_speed_mm_s},
            bbox_mm=(float(origin[0]), float(origin[1]), float(origin[0] + size[0]), float(origin[1] + size[1])),
        ))
    example = " ".join(f"-m {_label_value(t)}:L0:L1" for t in temps[:3])
    instructions = [
        f"Measure first: each sheet's length along x (the bead direction, parallel to the tab's edge), "
        f"in mm, before heating (nominal {sheet_mm:g} mm).",
        "Heat: each sheet in water at the temperature on its tab (" + ", ".join(f"{t:g} C" for t in temps)
        + ") for at least 1 minute, until it stops shrinking; let it cool flat.",
        "Measure again: the same length after heating; shrink rate = 1 - after / before.",
        f"Record: freeshell-fab calibrate record --material {profile.material.name} --test shrink {example} "
        "(TEMP:BEFORE:AFTER per sheet, mm).",
    ]
    return CalibrationPrint(
        test="shrink",
        tiles=manifold3d.Manifold.batch_boolean(tabs, manifold3d.OpType.Add),
        connectors=manifold3d.Manifold.batch_boolean(sheets, manifold3d.OpType.Add),
        toolpaths=merge_toolpaths(toolpaths),
        units=units,
        profile=profile,
        instructions=instructions,
    )


# ----------------------------------------------------------------------------- tile-speed tiles


def max_layer_height_mm(profile) -> float:
    """The thickest layer the printer's nozzle prints well (mm): 75 % of its diameter."""
    return MAX_LAYER_SHARE * float(profile.printer.nozzle_diameter_mm)


def tile_speed_print(profile, speeds, groups: dict[str, float], edge_mm: float | None = None,
                     progress: ProgressCallback | None = None) -> CalibrationPrint:
    """The tile-speed calibration print: one equilateral tile (edge ``edge_mm``, default
    ``process.edge_length_mm``) per tile speed in ``speeds`` (mm/s) and tile layer height in
    ``groups`` (name -> mm), a row per group. A tile is ``process.tile_thickness_mm`` thick (rounded
    to whole layers), every layer at its group's height and speed (the first at
    ``first_layer_speed_mm_s``, for adhesion), with the product's perimeters and infill. The label
    tab hangs from the apex, so the edge opposite it is free to measure. ``progress`` hears of each tile.

    >>> cal = tile_speed_print(resolve_profile("x1-pla"), [80, 120], parse_tile_groups("G8"))
    >>> [u.label for u in cal.units]
    [['H.30', 'F80'], ['H.30', 'F120']]
    """
    import manifold3d

    process, printer = profile.process, profile.printer
    edge = _tile_edge(profile, edge_mm)
    speeds = np.asarray(speeds, dtype=float)
    fast = speeds[speeds > printer.max_print_speed_mm_s]
    if len(fast):
        raise ProfileError(f"--speeds: {fast[0]:g} mm/s is above printer '{printer.name}' max_print_speed_mm_s "
                           f"{printer.max_print_speed_mm_s:g}")
    slow = speeds[speeds < 5.0]
    if len(slow):
        raise ProfileError(f"--speeds: {slow[0]:g} mm/s is below 5 mm/s")
    thick = {name: layer for name, layer in groups.items() if layer > max_layer_height_mm(profile) + 1e-9}
    if thick:
        name, layer = next(iter(thick.items()))
        raise ProfileError(f"--groups: {name} ({layer:g} mm layers) is above {max_layer_height_mm(profile):g} mm, "
                           f"75 % of printer '{printer.name}' nozzle_diameter_mm {printer.nozzle_diameter_mm:g}")
    style = _style(profile)
    h = edge * math.sqrt(3.0) / 2.0
    specs = []
    for name, layer in groups.items():
        for speed in speeds:
            lines = [f"H{_label_value(layer).lstrip('0')}", f"F{_label_value(float(speed))}"]
            tab_w, tab_h = style.block_size(lines)
            size = np.array([max(edge, tab_w), h + tab_h - TAB_OVERLAP_MM])
            specs.append((name, layer, float(speed), lines, (tab_w, tab_h), size))
    origins = grid_origins([s[5] for s in specs], [s[0] for s in specs], printer, "tile-speed tiles")
    toolpaths, solids, units = [], [], []
    report = progress or no_progress
    for index, ((name, layer, speed, lines, (_, tab_h), size), origin) in enumerate(zip(specs, origins)):
        report(index / len(specs), " ".join(lines))
        tops = layer_tops(max(round(process.tile_thickness_mm / layer), RELIEF_LAYERS + 1) * layer, layer)
        thickness = float(tops[-1])
        top_edge = origin + (size[0] / 2.0, size[1])
        triangle = _triangle(edge) + top_edge
        tile = manifold3d.CrossSection([triangle]).extrude(thickness)
        relief = max(RELIEF_LAYERS, math.ceil(0.6 / layer - 1e-9)) * layer
        tab, _ = label_tab(lines, thickness, relief, style, top_edge + (0.0, -h + TAB_OVERLAP_MM - tab_h / 2.0))
        solid = tile + tab
        toolpaths.append(piece_toolpaths(solid, tops, profile, "tile", speed, process.first_layer_speed_mm_s))
        solids.append(solid)
        units.append(CalibrationUnit(
            label=lines, group=name, value=speed,
            settings={"tile_layer_mm": layer, "tile_speed_mm_s": speed, "edge_mm": edge, "thickness_mm": thickness},
            bbox_mm=(float(origin[0]), float(origin[1]), float(origin[0] + size[0]), float(origin[1] + size[1])),
        ))
    temperature = process.bath_temperature_c
    instructions = [
        f"Measure first: each tile's edge opposite its tab (nominal {edge:g} mm), in mm.",
        f"Heat: all tiles in water at {temperature:g} C (process.bath_temperature_c) for at least 1 minute.",
        "Measure again: the same edge after heating; a tile that kept its length does not shrink at that "
        "setting (labels: H = tile layer height in mm, F = tile speed in mm/s).",
        f"Record: freeshell-fab calibrate record --material {profile.material.name} --test tile-speed "
        f"--printer {profile.printer.name} -m SPEED:LAYER:AFTER ... (or SPEED:LAYER:BEFORE:AFTER); the fastest "
        "setting that did not shrink becomes the preset's tile speed and layer height.",
    ]
    return CalibrationPrint(
        test="tile-speed",
        tiles=manifold3d.Manifold.batch_boolean(solids, manifold3d.OpType.Add),
        connectors=manifold3d.Manifold(),
        toolpaths=merge_toolpaths(toolpaths),
        units=units,
        profile=profile,
        instructions=instructions,
    )
