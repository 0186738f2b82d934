"""Calibration prints: geometry from the solids, settings from the G-code, labels, files, errors."""

from __future__ import annotations

import math
import zipfile

import numpy as np
import pytest

from freeshell_fab.calibrate import (
    gap_for_rate,
    gap_rate_print,
    parse_gap_groups,
    parse_numbers,
    parse_rates,
    parse_tile_groups,
    save_calibration,
    shrink_print,
    tile_speed_print,
)
from freeshell_fab.calibrate.labels import LabelStyle, lines_section, text_section
from freeshell_fab.errors import PlateError, ProfileError
from freeshell_fab.profiles import resolve_profile
from freeshell_fab.slicer import parse_gcode

RATES = "0.10:0.16:0.02"


@pytest.fixture(scope="module")
def profile():
    return resolve_profile("x1-pla")


@pytest.fixture(scope="module")
def gap_print(profile):
    return gap_rate_print(profile, parse_rates(RATES), parse_gap_groups("G1,G2,G3"))


@pytest.fixture(scope="module")
def gap_files(gap_print, tmp_path_factory):
    folder = tmp_path_factory.mktemp("gap")
    program = save_calibration(gap_print, folder / "cal.gcode.3mf")
    save_calibration(gap_print, folder / "cal.3mf")
    return folder, program, parse_gcode(program.text)


def _inside(points: np.ndarray, bbox) -> np.ndarray:
    x0, y0, x1, y1 = bbox
    return (points[:, 0] >= x0 - 1e-6) & (points[:, 0] <= x1 + 1e-6) & (points[:, 1] >= y0 - 1e-6) & (points[:, 1] <= y1 + 1e-6)


def _connector_moves(moves):
    names = np.array(moves.type_names())
    return moves.extrusions() & (names == "Connector")


# ----------------------------------------------------------------------------- gap-rate units


def test_gap_rate_units_one_connector_and_two_tiles_each(gap_print):
    assert len(gap_print.units) == 4 * 3
    assert [u.group for u in gap_print.units] == ["G1"] * 4 + ["G2"] * 4 + ["G3"] * 4
    assert len(gap_print.connectors.decompose()) == 12
    # tile f carries the label tab, tile g stands alone: two solids per unit
    assert len(gap_print.tiles.decompose()) == 24


def test_gap_rate_measured_from_the_solids(gap_print, profile):
    """Per unit, the gap between the tiles along the connector over the connector's length is r."""
    import manifold3d

    edge = profile.process.edge_length_mm
    bottom = gap_print.tiles.slice(0.12)  # first layer: below the slots, bare tiles
    strips = gap_print.connectors.decompose()
    for unit in gap_print.units:
        x0, y0, x1, y1 = unit.bbox_mm
        mine = [s for s in strips if x0 <= (s.bounding_box()[0] + s.bounding_box()[3]) / 2 <= x1
                and y0 <= (s.bounding_box()[1] + s.bounding_box()[4]) / 2 <= y1]
        assert len(mine) == 1
        bx0, by0, _, bx1, by1, _ = mine[0].bounding_box()
        length = by1 - by0  # the connector runs centroid to centroid along y
        assert bx1 - bx0 == pytest.approx(profile.process.connector_width_mm, abs=1e-4)
        cx = (bx0 + bx1) / 2
        probe = manifold3d.CrossSection.square((0.02, y1 - y0)).translate((cx - 0.01, y0))
        pieces = sorted((p.bounds() for p in (bottom ^ probe).decompose()), key=lambda b: b[1])
        assert len(pieces) == 2  # tab + tile f, then tile g
        gap = pieces[1][1] - pieces[0][3]
        assert gap / length == pytest.approx(unit.value, abs=2e-4)
        assert gap == pytest.approx(gap_for_rate(edge, unit.value), abs=1e-3)
        assert length == pytest.approx(edge / math.sqrt(3) + gap, abs=1e-3)


def test_gap_rate_slot_clearance_per_group(gap_print, profile):
    """The slot around each connector is s wider on each side than the strip: s per group."""
    import manifold3d

    band = 1.2  # inside the connector band of the default process (0.96-1.44 mm)
    section = gap_print.tiles.slice(band)
    width = profile.process.connector_width_mm
    for unit in gap_print.units:
        x0, y0, x1, y1 = unit.bbox_mm
        cx = (x0 + x1) / 2
        # through tile g 1 mm above its base edge: the connector's free part, between gap and anchor
        row_y = y1 - profile.process.edge_length_mm * math.sqrt(3) / 2 + 1.0
        probe = manifold3d.CrossSection.square((x1 - x0, 0.02)).translate((x0, row_y))
        pieces = sorted((p.bounds() for p in (section ^ probe).decompose()), key=lambda b: b[0])
        holes = [pieces[i + 1][0] - pieces[i][2] for i in range(len(pieces) - 1)
                 if pieces[i][2] < cx < pieces[i + 1][0]]
        assert len(holes) == 1
        assert (holes[0] - width) / 2 == pytest.approx(unit.settings["clearance_mm"], abs=1e-3)


def test_gap_rate_labels_are_raised_text(gap_print, profile):
    """Inside each tab the top layer holds exactly the label's strokes; the layer below is solid."""
    import manifold3d

    style = LabelStyle(stroke_mm=max(0.8, 2 * profile.process.line_width_mm - 0.1))
    thickness = profile.process.tile_thickness_mm
    top = gap_print.tiles.slice(thickness - 0.1)
    base = gap_print.tiles.slice(thickness - 3 * profile.process.tile_layer_height_mm - 0.1)
    for unit in gap_print.units:
        x0, y0, x1, y1 = unit.bbox_mm
        tab_w, tab_h = style.block_size(unit.label)
        box = manifold3d.CrossSection.square((tab_w - 0.2, tab_h - 0.2), center=True).translate(
            ((x0 + x1) / 2, y0 + tab_h / 2))
        label = lines_section(unit.label, style, ((x0 + x1) / 2, y0 + tab_h / 2))
        raised = top ^ box
        assert (label - raised).area() < 1e-3  # every stroke is raised
        # and nothing else is, but the tip of the tile the tab hangs from (2 mm of its apex)
        apex = 2.0 * (2 * 2.0 * math.tan(math.radians(30))) / 2
        assert (raised - label).area() < apex + 1e-3
        assert 0.05 * box.area() < label.area() < 0.6 * box.area()
        assert (base ^ box).area() == pytest.approx(box.area(), rel=1e-6)


def test_gap_rate_gcode_layers_per_group_and_connector_speed(gap_print, gap_files):
    _, program, moves = gap_files
    connector = _connector_moves(moves)
    assert connector.sum() > 0
    assert set(np.unique(moves.f[connector])) == {6000.0}  # 100 mm/s
    expected = {"G1": 0.06, "G2": 0.06, "G3": 0.08}
    for group, height in expected.items():
        boxes = [u.bbox_mm for u in gap_print.units if u.group == group]
        box = (min(b[0] for b in boxes), min(b[1] for b in boxes), max(b[2] for b in boxes), max(b[3] for b in boxes))
        mine = connector & _inside(moves.end[:, :2], box)
        z = np.unique(np.round(moves.end[mine, 2], 4))
        assert len(z) == round(0.48 / height)
        assert np.allclose(np.diff(z), height, atol=1e-4)
        assert z[0] == pytest.approx(0.96 + height, abs=1e-4)
    # every path of the job (not the start template's purge line) inside a unit
    ext = moves.extrusions() & (moves.layer >= 0)
    boxes = [u.bbox_mm for u in gap_print.units]
    inside_any = np.zeros(len(moves.end), dtype=bool)
    for box in boxes:
        inside_any |= _inside(moves.end[:, :2], box)
    assert inside_any[ext].all()
    assert "; calibration test = gap-rate, 12 units" in program.text
    # one print: the nozzle only ever rises from layer to layer
    heights = [float(line[3:]) for line in program.text.splitlines() if line.startswith(";Z:")]
    assert len(heights) == program.stats.layers and np.all(np.diff(heights) >= -1e-9)


def test_gap_rate_files(gap_files):
    import trimesh

    folder, program, _ = gap_files
    with zipfile.ZipFile(folder / "cal.gcode.3mf") as archive:
        assert archive.read("Metadata/plate_1.gcode").decode() == program.text
    scene = trimesh.load(folder / "cal.3mf")
    assert set(scene.geometry) == {"tiles", "connectors"}


# ----------------------------------------------------------------------------- shrink sheets


def test_shrink_sheets_lines_along_x(profile):
    cal = shrink_print(profile, [70.0, 75.0, 80.0])
    assert [u.value for u in cal.units] == [70.0, 75.0, 80.0]
    assert [u.label for u in cal.units] == [["70C"], ["75C"], ["80C"]]
    sheets = cal.connectors.decompose()
    assert len(sheets) == 3
    for sheet in sheets:
        x0, y0, z0, x1, y1, z1 = sheet.bounding_box()
        assert (x1 - x0, y1 - y0, z1 - z0) == pytest.approx((20.0, 20.0, 0.48))
    moves = parse_gcode(_program_text(cal))
    connector = _connector_moves(moves)
    d = moves.end[connector] - moves.start[connector]
    assert np.allclose(d[:, 1], 0.0, atol=1e-6) and np.all(np.abs(d[:, 0]) > 10)  # beads along x only
    assert set(np.unique(moves.f[connector])) == {6000.0}
    z = np.unique(np.round(moves.end[connector, 2], 4))
    assert np.allclose(np.diff(np.concatenate([[0.0], z])), 0.06, atol=1e-4) and len(z) == 8
    # the printed beads span the sheet's 20 mm exactly: bead ends at the edges
    xs = np.concatenate([moves.start[connector, 0], moves.end[connector, 0]])
    for sheet in sheets:
        x0, _, _, x1, _, _ = sheet.bounding_box()
        mine = xs[(xs > x0 - 1) & (xs < x1 + 1)]
        w = profile.process.line_width_mm
        assert mine.min() == pytest.approx(x0 + w / 2, abs=1e-3) and mine.max() == pytest.approx(x1 - w / 2, abs=1e-3)
    # each sheet's first bead row lies half a bead inside its lower edge, touching its tab's bridge
    ys = moves.start[connector, 1]
    for sheet in sheets:
        x0, y0, _, x1, y1, _ = sheet.bounding_box()
        mine = ys[(ys > y0 - 1) & (ys < y1 + 1)]
        assert mine.min() == pytest.approx(y0 + profile.process.line_width_mm / 2, abs=1e-3)
    bridges = cal.tiles.slice(0.1)
    assert all((bridges ^ _box(sheet, 0.0, -0.01)).area() > 0 for sheet in sheets)
    # each sheet's label tab: raised text on the tab top
    tab_top = cal.tiles.slice(cal.tiles.bounding_box()[5] - 0.05)
    assert len(tab_top.decompose()) == 3 * 3  # three separate glyphs per label


def _box(solid, dx: float, dy: float):
    """A 0.02 mm high strip just below the solid's lower edge (shifted by dx, dy), full width."""
    import manifold3d

    x0, y0, _, x1, _, _ = solid.bounding_box()
    return manifold3d.CrossSection.square((x1 - x0, 0.02)).translate((x0 + dx, y0 + dy - 0.02))


def _program_text(cal) -> str:
    from freeshell_fab.calibrate.assemble import gcode_program

    return gcode_program(cal).text


# ----------------------------------------------------------------------------- tile-speed tiles


def test_tile_speed_settings_in_gcode(profile):
    groups = parse_tile_groups("G5,G8")
    cal = tile_speed_print(profile, np.array([60.0, 120.0]), groups)
    assert [(u.group, u.value) for u in cal.units] == [("G5", 60.0), ("G5", 120.0), ("G8", 60.0), ("G8", 120.0)]
    assert [u.label for u in cal.units] == [["H.12", "F60"], ["H.12", "F120"], ["H.30", "F60"], ["H.30", "F120"]]
    assert len(cal.tiles.decompose()) == 4
    moves = parse_gcode(_program_text(cal))
    ext = moves.extrusions()
    for unit in cal.units:
        mine = ext & _inside(moves.end[:, :2], unit.bbox_mm)
        z = np.unique(np.round(moves.end[mine, 2], 4))
        layer = unit.settings["tile_layer_mm"]
        assert np.allclose(np.diff(np.concatenate([[0.0], z])), layer, atol=1e-4)
        above_first = mine & (moves.end[:, 2] > layer + 1e-6)
        assert set(np.unique(moves.f[above_first])) == {unit.value * 60}
        first = mine & (moves.end[:, 2] <= layer + 1e-6)
        assert set(np.unique(moves.f[first])) == {profile.process.first_layer_speed_mm_s * 60}
        assert z[-1] == pytest.approx(unit.settings["thickness_mm"], abs=1e-4)


# ----------------------------------------------------------------------------- parsing and errors


def test_parse_rates_and_groups():
    assert parse_rates("0.08:0.20:0.02") == pytest.approx([0.08, 0.10, 0.12, 0.14, 0.16, 0.18, 0.20])
    assert parse_rates("0.14,0.1") == pytest.approx([0.10, 0.14])
    groups = parse_gap_groups("G3,A=0.06/0.42")
    assert [(g.name, g.connector_layer_mm, g.clearance_mm) for g in groups] == [("G3", 0.08, 0.30), ("A", 0.06, 0.42)]
    assert parse_numbers("40:160:20", "--speeds").tolist() == [40, 60, 80, 100, 120, 140, 160]


@pytest.mark.parametrize(
    "rates, message",
    [
        ("0.2:0.1:0.02", "STOP 0.1 is below START 0.2"),
        ("0.1:0.2:0", "STEP 0 must be positive"),
        ("0.1:x:0.02", "'x' is not a number"),
        ("0.1:0.2", "expected START:STOP:STEP"),
        ("0.1,0.6", "gap rate 0.6 is outside 0 < r < 0.5"),
        ("0.001:0.4:0.001", "values; at most 60"),
    ],
)
def test_bad_rates_refused_through_cli(cli, tmp_path, rates, message):
    result = cli("calibrate", "gap-rate", "--rates", rates, "-o", tmp_path / "cal.gcode")
    assert result.exit_code == 2
    assert message in result.stderr and result.stderr.startswith("error: --rates")
    assert len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "cal.gcode").exists()


def test_grid_that_does_not_fit_is_refused(cli, tmp_path):
    result = cli("calibrate", "gap-rate", "--profile", "mk4-pla", "--rates", "0.02:0.40:0.01", "-o", tmp_path / "c.gcode")
    assert result.exit_code == 2
    assert "error: gap-rate units: 117 pieces need" in result.stderr and "printer 'mk4'" in result.stderr
    assert not (tmp_path / "c.gcode").exists()


@pytest.mark.parametrize(
    "args, message",
    [
        (["gap-rate", "--groups", "G9"], "--groups 'G9': unknown group"),
        (["gap-rate", "--groups", "A=0.07/0.4"], "error: group A: tile_layer_height_mm 0.24 must be a multiple of connector_layer_height_mm 0.07"),
        (["gap-rate", "--groups", "G_1=0.06/0.4"], "the label font has no character '_'"),
        (["tile-speed", "--speeds", "40,900"], "900 mm/s is above printer 'x1' max_print_speed_mm_s 500"),
        (["shrink", "--temperatures", "75,120"], "120 C is not a water bath temperature"),
        (["shrink", "--sheet", "2"], "--sheet 2 mm: a test sheet is 5-100 mm"),
        (["gap-rate", "--tile-edge", "-4"], "--tile-edge -4 mm: tiles are 3-60 mm"),
        (["tile-speed", "--groups", "G9"], "--groups 'G9': unknown group; use G4-G8"),
    ],
)
def test_bad_settings_refused(cli, tmp_path, args, message):
    result = cli("calibrate", *args, "-o", tmp_path / "c.gcode")
    assert result.exit_code == 2
    assert message in result.stderr, result.stderr


def test_output_types(cli, tmp_path):
    bad = cli("calibrate", "shrink", "-o", tmp_path / "c.txt")
    assert bad.exit_code == 2 and "unknown output type" in bad.stderr
    marlin = cli("calibrate", "shrink", "--profile", "mk4-pla", "-o", tmp_path / "c.gcode.3mf")
    assert marlin.exit_code == 2 and "is for Bambu printers" in marlin.stderr
    good = cli("calibrate", "shrink", "--profile", "mk4-pla", "--temperatures", "75", "-o", tmp_path / "s.gcode")
    assert good.exit_code == 0, good.stderr
    assert "Heat: each sheet in water at the temperature on its tab (75 C) for at least 1 minute" in good.stdout
    assert "Measure again" in good.stdout and (tmp_path / "s.gcode").read_text().startswith("; generated by freeshell-fab")


def test_tile_speed_cli(cli, tmp_path):
    result = cli("calibrate", "tile-speed", "--speeds", "80,160", "--groups", "G7,G8", "-o", tmp_path / "t.gcode.3mf")
    assert result.exit_code == 0, result.stderr
    assert "Heat: all tiles in water at 75 C (process.bath_temperature_c) for at least 1 minute" in result.stdout
    assert "Measure first: each tile's edge opposite its tab (nominal 12 mm)" in result.stdout
    with zipfile.ZipFile(tmp_path / "t.gcode.3mf") as archive:
        text = archive.read("Metadata/plate_1.gcode").decode()
    assert text.count("; unit H") == 4 and "group G8, value 160" in text


def test_cli_prints_instructions_and_json(cli, tmp_path):
    import json

    result = cli("calibrate", "gap-rate", "--rates", "0.12,0.14", "--groups", "G1", "-o", tmp_path / "c.3mf", "--json")
    assert result.exit_code == 0, result.stderr
    data = json.loads(result.stdout)
    assert [u["label"] for u in data["units"]] == ["G1 0.12", "G1 0.14"]
    assert any(line.startswith("Heat: lay the print in a water bath at 75 C") for line in data["instructions"])
    assert any("gap a' left between its two tiles" in line for line in data["instructions"])
    assert (tmp_path / "c.3mf").stat().st_size > 0


def test_label_font_refuses_unknown_characters():
    with pytest.raises(PlateError, match="no character '#'"):
        text_section("#1")
    # every letter and digit is drawable, and each glyph is one or more separate printable parts
    alphabet = "ABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789"
    assert all(text_section(c).area() > 0 for c in alphabet)
    assert len(text_section("IJ").decompose()) == 2
    assert text_section("0.14").area() > 0


def test_with_process_rejects_settings_that_do_not_stack(profile):
    from freeshell_fab.calibrate.units import with_process

    with pytest.raises(ProfileError, match="group X"):
        with_process(profile, "group X", connector_layer_height_mm=0.05)
