"""G-code: parse our own programs back and check the physics, the bed, the E axis, the header,
the Bambu archive and the CLI errors."""

from __future__ import annotations

import hashlib
import re
import struct
import zipfile
import zlib

import numpy as np
import pytest

from freeshell_fab.errors import SliceError
from freeshell_fab.slicer import parse_gcode, read_gcode, save_gcode, slice_plate, write_gcode
from freeshell_fab.slicer.flow import filament_area_mm2
from freeshell_fab.slicer.planner import MotionLimits, line_seconds
from test_slice import make_profile, synthetic_plate


@pytest.fixture(scope="module", params=["x1-pla", "mk4-pla", "mk4-absolute", "voron24-pla"])
def job(request):
    """(profile, toolpaths, program, moves) for the Bambu X1, the MK4, the MK4 in absolute E, and
    the Voron 2.4 (Klipper)."""
    name = request.param
    profile = make_profile("mk4-pla", relative_e=False) if name == "mk4-absolute" else make_profile(name)
    toolpaths = slice_plate(synthetic_plate(profile, tiles=8), profile)
    program = write_gcode(toolpaths, profile)
    return profile, toolpaths, program, parse_gcode(program.text)


def plate_moves(moves):
    """Moves after the start template (layers counted from the first ;LAYER_CHANGE)."""
    return moves.layer >= 0


def test_connector_moves_run_at_f6000_and_tiles_at_their_speed(job):
    profile, _, _, moves = job
    names = np.array(moves.type_names())
    extrude = moves.extrusions()
    connector = extrude & (names == "Connector")
    assert connector.any()
    assert set(moves.f[connector]) == {profile.process.connector_speed_mm_s * 60} == {6000.0}
    tile = extrude & np.isin(names, ["Tile perimeter", "Tile infill"]) & (moves.layer > 0)
    assert set(moves.f[tile]) == {profile.process.tile_speed_mm_s * 60}
    first = extrude & (moves.layer == 0)
    assert set(moves.f[first]) == {profile.process.first_layer_speed_mm_s * 60}


def test_layer_heights_fine_in_connector_layers_coarse_in_tile_layers(job):
    profile, toolpaths, program, moves = job
    names = np.array(moves.type_names())
    extrude = moves.extrusions()
    heights = [float(h) for h in re.findall(r"^;HEIGHT:([\d.]+)", program.text, re.M)]
    zs = [float(z) for z in re.findall(r"^;Z:([\d.]+)", program.text, re.M)]
    assert len(heights) == len(zs) == program.stats.layers == len(toolpaths.layers)
    for layer in range(program.stats.layers):
        mask = extrude & (moves.layer == layer)
        kinds = set(names[mask])
        z = set(np.round(moves.end[mask, 2], 4))
        assert z == {round(zs[layer], 4)}  # every extrusion of the layer at its nozzle height
        expected = (profile.process.connector_layer_height_mm if kinds == {"Connector"}
                    else profile.process.tile_layer_height_mm)
        assert heights[layer] == pytest.approx(expected)
    # the coarse stack and the fine stack each rise by their own layer height
    tile_z = sorted({round(z, 4) for z, layer in zip(zs, toolpaths.layers) if layer.kind == "tile"})
    fine_z = sorted({round(z, 4) for z, layer in zip(zs, toolpaths.layers) if layer.kind == "connector"})
    assert np.allclose(np.diff(tile_z), profile.process.tile_layer_height_mm)
    assert np.allclose(np.diff(fine_z), profile.process.connector_layer_height_mm)


def test_extruded_volume_within_5_percent_of_the_plate_solid(job):
    profile, toolpaths, program, moves = job
    fed = moves.e[moves.extrusions() & plate_moves(moves)].sum()
    volume = fed * filament_area_mm2(profile.printer.filament_diameter_mm)
    assert volume == pytest.approx(toolpaths.solid_volume_mm3, rel=0.05)
    assert program.stats.filament_mm == pytest.approx(fed, rel=1e-4)
    grams = volume / 1000 * profile.material.density_g_cm3
    assert program.stats.filament_g == pytest.approx(grams, rel=1e-3)


def test_no_move_leaves_the_bed(job):
    profile, _, _, moves = job
    p = profile.printer
    mask = plate_moves(moves)
    xy = moves.end[mask, :2]  # every start is the previous end (the first one is the start template's)
    assert xy[:, 0].min() >= p.bed_margin_mm and xy[:, 0].max() <= p.bed_x_mm - p.bed_margin_mm
    assert xy[:, 1].min() >= p.bed_margin_mm and xy[:, 1].max() <= p.bed_y_mm - p.bed_margin_mm
    assert moves.end[mask, 2].max() <= p.max_z_mm


def _samples(start: np.ndarray, end: np.ndarray, step_mm: float) -> np.ndarray:
    """Points every ``step_mm`` or closer along each segment start -> end ((n, 2) mm), ends included."""
    count = np.maximum(np.ceil(np.hypot(*(end - start).T) / step_mm).astype(int), 1) + 1
    t = np.concatenate([np.linspace(0.0, 1.0, c) for c in count])
    which = np.repeat(np.arange(len(start)), count)
    return start[which] + t[:, None] * (end[which] - start[which])


def travel_routes(moves):
    """The plate's travel routes after the first extrusion: runs of moves between two extrusions
    that contain an xy travel, as (first move, last move) index pairs."""
    extrude = np.flatnonzero(moves.extrusions() & plate_moves(moves))
    travel = moves.travels() & plate_moves(moves)
    routes = []
    for i, j in zip(extrude[:-1], extrude[1:]):
        if j > i + 1 and travel[i + 1: j].any():
            routes.append((i + 1, j - 1))
    return routes


def test_travels_never_extrude_long_ones_retract_and_hop_or_stay_over_printed_material(job):
    from scipy.spatial import cKDTree

    profile, toolpaths, program, moves = job
    p = profile.printer
    lines = program.text.splitlines()
    assert not any(line.startswith("G0") and "E" in line.split(";")[0] for line in lines)
    xy = np.hypot(*(moves.end[:, :2] - moves.start[:, :2]).T)
    travel = moves.travels() & plate_moves(moves)
    assert (moves.e[travel] == 0).all()
    extrude = moves.extrusions() & plate_moves(moves)
    print_z = np.round(moves.end[:, 2], 4)
    retracted_routes, combed = 0, []
    for first, last in travel_routes(moves):
        span = np.arange(first, last + 1)
        if xy[span].sum() <= p.retract_min_travel_mm:
            continue
        z = print_z[last + 1]  # the height of the extrusion the route leads to
        if np.isclose(moves.e[span], -p.retract_length_mm).any():
            # retracted: lifted by the z-hop on the way, and the filament back before extruding
            retracted_routes += 1
            assert moves.end[span, 2].max() >= z + p.z_hop_mm - 1e-6
            assert moves.e[span].sum() == pytest.approx(0.0, abs=1e-4)
        else:
            # combed: no retraction, no hop, every travel of it over this height's printed material
            assert (moves.e[span] >= 0).all() and (print_z[span] == z).all()
            combed += [k for k in span if travel[k]]
    # printed material at a height: every bead at that nozzle height, half a bead wide either side
    # of its centre line, plus 0.1 mm for the region's corners the round bead ends leave and the
    # sampling steps: a travel across a gap wider than 0.2 mm (a slot's clearance, the space
    # between tiles) is further than that from every bead
    reach = toolpaths.line_width_mm / 2 + 0.1
    for z in np.unique(print_z[combed]):
        beads = np.flatnonzero(extrude & (print_z == z))
        tree = cKDTree(_samples(moves.start[beads, :2], moves.end[beads, :2], 0.05))
        at_z = [k for k in combed if print_z[k] == z]
        points = _samples(moves.start[at_z, :2], moves.end[at_z, :2], 0.1)
        gap, _ = tree.query(points)
        assert gap.max() <= reach, f"a combed travel at z {z} passes {gap.max():.3f} mm from the nearest bead"
    assert retracted_routes > 5 and len(combed) > 10


def test_absolute_e_never_decreases_except_on_retracts(job):
    profile, _, program, moves = job
    if profile.printer.relative_e:
        assert "M83" in program.text.split(";LAYER_CHANGE")[0]
        return
    assert "M82" in program.text.split(";LAYER_CHANGE")[0]
    mask = plate_moves(moves) & ~np.isnan(moves.e_abs)
    e_axis = moves.e_abs[mask]
    drops = np.flatnonzero(np.diff(e_axis) < -1e-9) + 1
    assert len(drops) > 0
    xy = np.hypot(*(moves.end[mask, :2] - moves.start[mask, :2]).T)
    for k in drops:
        assert xy[k] == 0.0  # a retract: E only
        assert e_axis[k - 1] - e_axis[k] == pytest.approx(profile.printer.retract_length_mm, abs=2e-5)


def test_header_progress_fan_and_temperatures(job):
    profile, _, program, _ = job
    text, stats = program.text, program.stats
    header = text.split(";START_GCODE")[0]
    assert f"; estimated printing time seconds = {stats.estimated_seconds:.0f}" in header
    assert f"; filament used [mm] = {stats.filament_mm:.2f}" in header
    assert f"; filament used [g] = {stats.filament_g:.2f}" in header
    percents = [int(p) for p in re.findall(r"^M73 P(\d+) R\d+", text, re.M)]
    assert percents == sorted(percents) and percents[-1] == 100 and len(percents) == stats.layers + 1
    start = text.split(";START_GCODE")[1].split(";END_START_GCODE")[0]
    temps = {"first_layer_nozzle_temp_c": profile.material.first_layer_nozzle_temp_c or profile.material.nozzle_temp_c,
             "first_layer_bed_temp_c": profile.material.first_layer_bed_temp_c or profile.material.bed_temp_c}
    template = profile.printer.start_gcode
    if "{first_layer_nozzle_temp_c" in template and profile.printer.flavor != "klipper":  # M104 S..; Klipper's below
        assert f"S{temps['first_layer_nozzle_temp_c']:.0f}" in start
    plate = text.split(";END_START_GCODE")[1].split(";END_GCODE")[0]
    for code in ("M104", "M109", "M140", "M190"):
        for value in re.findall(rf"^{code} S(\d+)", plate, re.M):
            lo, hi = profile.material.nozzle_temp_range_c if code in ("M104", "M109") else profile.material.bed_temp_range_c
            assert lo <= float(value) <= hi
    assert "{" not in text.split(";END_START_GCODE")[0].split(";START_GCODE")[1]  # every placeholder filled
    for name in ("Connector", "Tile perimeter", "Tile infill"):
        assert f";TYPE:{name}" in text
    if profile.printer.flavor == "bambu":
        assert "; HEADER_BLOCK_START" in header and "; CHANGE_LAYER" in text and "M106 P1 S" in text
    else:
        assert "; CHANGE_LAYER" not in text and re.search(r"^M106 S\d+", text, re.M)
    if profile.printer.flavor == "klipper":
        # the printer's own macro heats, and Klipper's print_stats counts the layers
        assert start.strip().splitlines()[0].startswith(
            f"PRINT_START BED={temps['first_layer_bed_temp_c']:.0f} EXTRUDER={temps['first_layer_nozzle_temp_c']:.0f}")
        assert re.findall(r"^SET_PRINT_STATS_INFO TOTAL_LAYER=(\d+)$", text, re.M) == [str(stats.layers)]
        layers = [int(n) for n in re.findall(r"^SET_PRINT_STATS_INFO CURRENT_LAYER=(\d+)$", text, re.M)]
        assert layers == list(range(1, stats.layers + 1)) and text.rstrip().endswith(profile.printer.end_gcode.strip())
    else:
        assert "SET_PRINT_STATS_INFO" not in text


def test_estimated_time_within_a_factor_of_the_pure_feed_time(job):
    profile, _, program, moves = job
    seconds = line_seconds(program.text, MotionLimits.from_printer(profile.printer))
    assert seconds.sum() == pytest.approx(program.stats.estimated_seconds)  # the header's time is the lines' sum
    xy = np.hypot(*(moves.end[:, :2] - moves.start[:, :2]).T)
    mask = plate_moves(moves) & (xy > 0) & (moves.start[:, 2] == moves.end[:, 2])
    feed_seconds = (xy[mask] / (moves.f[mask] / 60)).sum()
    # the plate's XY moves: accelerations only add time, and its many short moves at most triple it
    planned = seconds[moves.line[mask] - 1].sum()
    assert feed_seconds < planned < 3 * feed_seconds


# ---------------------------------------------------------------------------- refusals


def test_paths_off_the_bed_are_refused():
    profile = make_profile("mk4-pla")
    plate = synthetic_plate(profile)
    plate.tiles, plate.connectors = plate.tiles.translate((130, 0, 0)), plate.connectors.translate((130, 0, 0))
    plate.connector_axes = plate.connector_axes + [130, 0]
    toolpaths = slice_plate(plate, profile)
    with pytest.raises(SliceError, match=r"outside the mk4 bed 3\.\.247 mm"):
        write_gcode(toolpaths, profile)


def test_temperatures_outside_the_material_range_are_refused():
    profile = make_profile("mk4-pla")
    toolpaths = slice_plate(synthetic_plate(profile), profile)
    hot = profile.model_copy(update={"material": profile.material.model_copy(update={"first_layer_nozzle_temp_c": 260.0})})
    with pytest.raises(SliceError, match=r"first_layer_nozzle_temp_c 260 is outside nozzle_temp_range_c"):
        write_gcode(toolpaths, hot)


def test_unknown_template_placeholder_is_refused():
    profile = make_profile("mk4-pla", start_gcode="M104 S{nozzle_temperature}\nG28\n")
    toolpaths = slice_plate(synthetic_plate(profile), profile)
    with pytest.raises(SliceError, match=r"printer 'mk4': start_gcode uses unknown placeholder \{nozzle_temperature\}"):
        write_gcode(toolpaths, profile)


# ---------------------------------------------------------------------------- files


@pytest.fixture(scope="module")
def bambu_job():
    profile = make_profile("x1-pla")
    program = write_gcode(slice_plate(synthetic_plate(profile), profile), profile)
    return profile, program


def test_gcode_3mf_archive_members_md5_and_thumbnail(bambu_job, tmp_path):
    profile, program = bambu_job
    out = tmp_path / "plate.gcode.3mf"
    save_gcode(program, out, profile)
    with zipfile.ZipFile(out) as archive:
        assert archive.testzip() is None
        names = set(archive.namelist())
        assert {"[Content_Types].xml", "_rels/.rels", "3D/3dmodel.model", "Metadata/plate_1.gcode",
                "Metadata/plate_1.gcode.md5", "Metadata/slice_info.config", "Metadata/plate_1.png"} <= names
        gcode = archive.read("Metadata/plate_1.gcode")
        md5 = archive.read("Metadata/plate_1.gcode.md5").decode().strip()
        info = archive.read("Metadata/slice_info.config").decode()
        png = archive.read("Metadata/plate_1.png")
    assert gcode.decode() == program.text
    assert md5 == hashlib.md5(gcode).hexdigest().upper() and md5 == md5.upper()
    assert f'key="prediction" value="{program.stats.estimated_seconds:.0f}"' in info
    assert f'key="printer_model_id" value="{profile.printer.bambu_model_id}"' in info
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = struct.unpack(">II", png[16:24])
    # decode the single IDAT: tiles (orange) and connectors (blue) both drawn
    idat_len = struct.unpack(">I", png[33:37])[0]
    raw = np.frombuffer(zlib.decompress(png[41:41 + idat_len]), np.uint8).reshape(height, width * 3 + 1)[:, 1:]
    pixels = raw.reshape(height, width, 3)
    assert (pixels == [236, 160, 48]).all(axis=2).sum() > 500
    assert (pixels == [64, 160, 255]).all(axis=2).sum() > 100
    assert read_gcode(out).e.sum() == pytest.approx(parse_gcode(program.text).e.sum())


def test_plain_gcode_file_and_wrong_extensions(bambu_job, tmp_path):
    profile, program = bambu_job
    save_gcode(program, tmp_path / "plate.gcode", profile)
    assert (tmp_path / "plate.gcode").read_text() == program.text
    with pytest.raises(SliceError, match="unknown output type"):
        save_gcode(program, tmp_path / "plate.txt", profile)
    mk4 = make_profile("mk4-pla")
    with pytest.raises(SliceError, match="is marlin, write a .gcode file instead"):
        save_gcode(program, tmp_path / "plate.gcode.3mf", mk4)
    assert not list(tmp_path.glob("*.3mf*"))  # nothing half-written left behind


# ---------------------------------------------------------------------------- CLI


def test_preview_cli_draws_connectors_and_tiles(bambu_job, tmp_path, cli):
    profile, program = bambu_job
    gcode = tmp_path / "plate.gcode"
    save_gcode(program, gcode, profile)
    result = cli("preview", gcode, "-o", tmp_path / "all.svg")
    assert result.exit_code == 0, result.output
    svg = (tmp_path / "all.svg").read_text()
    assert svg.startswith("<svg") and "#2f8cff" in svg and "#e8891c" in svg and "#f2c94c" in svg
    layers = program.text.split(";LAYER_CHANGE")[1:]
    connector_layer = next(i for i, text in enumerate(layers) if ";TYPE:Connector" in text)
    result = cli("preview", gcode, "-o", tmp_path / "one.svg", "--layer", connector_layer)
    assert result.exit_code == 0
    one = (tmp_path / "one.svg").read_text()
    assert "#2f8cff" in one and "#e8891c" not in one and "#8a8a8a" in one


def test_preview_cli_errors(bambu_job, tmp_path, cli):
    profile, program = bambu_job
    gcode = tmp_path / "plate.gcode"
    save_gcode(program, gcode, profile)
    result = cli("preview", gcode, "-o", tmp_path / "p.svg", "--layer", 99)
    assert result.exit_code == 2 and f"--layer 99: plate.gcode has layers 0..{program.stats.layers - 1}" in result.stderr
    result = cli("preview", tmp_path / "missing.gcode", "-o", tmp_path / "p.svg")
    assert result.exit_code == 2 and "missing.gcode: no such G-code file" in result.stderr
    (tmp_path / "bad.gcode.3mf").write_text("not a zip")
    result = cli("preview", tmp_path / "bad.gcode.3mf", "-o", tmp_path / "p.svg")
    assert result.exit_code == 2 and "not a .gcode.3mf archive" in result.stderr
    result = cli("preview", gcode, "-o", tmp_path / "p.png")
    assert result.exit_code == 2 and "name it .svg" in result.stderr
    assert "Traceback" not in result.output


def test_slice_cli_errors(tmp_path, cli):
    result = cli("slice", tmp_path / "missing.obj", "-o", tmp_path / "p.gcode")
    assert result.exit_code == 2 and "missing.obj: no such file" in result.stderr
    result = cli("slice", tmp_path / "missing.json", "-o", tmp_path / "p.gcode")
    assert result.exit_code == 2 and "missing.json: no such file" in result.stderr
    (tmp_path / "a.obj").write_text("v 0 0 0\n")
    result = cli("slice", tmp_path / "a.obj", "--profile", "mk4-pla", "-o", tmp_path / "p.gcode.3mf")
    assert result.exit_code == 2 and "a .gcode.3mf archive is for Bambu printers; printer 'mk4' is marlin" in result.stderr
    result = cli("slice", tmp_path / "a.obj", "--flavor", "marlin", "-o", tmp_path / "p.gcode.3mf")
    assert result.exit_code == 2 and "is marlin" in result.stderr
    result = cli("slice", tmp_path / "a.obj", "-o", tmp_path / "p.stl")
    assert result.exit_code == 2 and "unknown output type; use .gcode or .gcode.3mf" in result.stderr
    (tmp_path / "bad.json").write_text("{}")
    result = cli("slice", tmp_path / "bad.json", "-o", tmp_path / "p.gcode")
    assert result.exit_code == 2 and "bad.json" in result.stderr
    assert not list(tmp_path.glob("p.*"))


def test_slice_cli_from_a_layout_and_from_a_mesh_with_keep(tmp_path, cli):
    import json

    import trimesh

    from freeshell_fab.flatten import flatten
    from freeshell_fab.layout import save_layout
    from test_slice_real import hemisphere_mesh

    V, F = hemisphere_mesh(30.0)
    profile = make_profile("x1-pla")
    layout = flatten(V, F, shrink_rate=profile.shrink_rate(), cutting_rate=profile.process.cutting_rate)
    save_layout(layout, tmp_path / "layout.json")
    out = tmp_path / "dome.gcode.3mf"
    result = cli("slice", tmp_path / "layout.json", "-o", out, "--keep", "--json")
    assert result.exit_code == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["flavor"] == "bambu" and summary["outputs"] == [str(out)] and (summary["parts"], summary["joins"]) == (1, 0)
    (plate,) = summary["plates"]  # one plate: N = 1 of the schema a split slice prints
    assert plate["member"] == "Metadata/plate_1.gcode" and plate["connector_layers"] == 8 and plate["tile_layers"] == 10
    assert plate["extruded_mm3"] == pytest.approx(plate["solid_volume_mm3"], rel=0.05)
    assert summary["estimated_seconds"] == plate["estimated_seconds"] > 0
    assert (tmp_path / "dome.plate.3mf").is_file() and (tmp_path / "dome.layout.json").is_file()
    with zipfile.ZipFile(out) as archive:
        gcode = archive.read("Metadata/plate_1.gcode")
        assert archive.read("Metadata/plate_1.gcode.md5").decode() == hashlib.md5(gcode).hexdigest().upper()

    trimesh.Trimesh(V, F).export(tmp_path / "dome.obj")
    result = cli("slice", tmp_path / "dome.obj", "--no-remesh", "--profile", "mk4-pla", "-o", tmp_path / "dome.gcode", "--keep")
    assert result.exit_code == 0, result.stderr
    moves = read_gcode(tmp_path / "dome.gcode")
    assert set(np.array(moves.type_names())[moves.extrusions()]) >= {"Connector", "Tile perimeter", "Tile infill"}
    assert (tmp_path / "dome.target.obj").is_file()
    assert "M73 P100" in (tmp_path / "dome.gcode").read_text()


def test_a_split_slice_prints_the_one_plate_schema_per_plate(tmp_path, cli):
    import json

    from freeshell_fab.layout import save_layout
    from test_plate import cylinder_layout, sphere_cap_layout

    save_layout(sphere_cap_layout(), tmp_path / "cap.json")
    one = json.loads(cli("slice", tmp_path / "cap.json", "--profile", "mk4-pla", "-o", tmp_path / "one.gcode", "--json").stdout)
    # about 330 x 330 mm: parts on several of the MK4's 250 x 210 mm beds
    save_layout(cylinder_layout(radius=100, angle_deg=180, nu=12, nv=6, length=300, spread=1.1), tmp_path / "big.json")
    result = cli("slice", tmp_path / "big.json", "--profile", "mk4-pla", "-o", tmp_path / "big.gcode", "--json")
    assert result.exit_code == 0, result.stderr
    split = json.loads(result.stdout)
    assert split.keys() == one.keys() and split["parts"] > 1 and len(split["plates"]) > 1
    assert all(plate.keys() == one["plates"][0].keys() and plate["member"] is None for plate in split["plates"])
    # a file per plate, each written, and the totals are the plates' sums
    assert split["outputs"] == [str(tmp_path / f"big{k}.gcode") for k in range(1, len(split["plates"]) + 1)]
    assert all((tmp_path / f"big{k}.gcode").stat().st_size > 0 for k in range(1, len(split["plates"]) + 1))
    n = len(split["plates"]) + 1  # each figure rounded on its own: off by half a last digit each at most
    assert split["estimated_seconds"] == pytest.approx(sum(p["estimated_seconds"] for p in split["plates"]), abs=0.05 * n)
    assert split["filament_g"] == pytest.approx(sum(p["filament_g"] for p in split["plates"]), abs=0.005 * n)
