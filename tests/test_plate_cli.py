"""``freeshell-fab plate``: files written, metrics printed, and every user-facing error (exit 2)."""

from __future__ import annotations

import json

import pytest

from freeshell_fab.layout import load_layout, save_layout
from test_plate import cylinder_layout, sphere_cap_layout, with_tiles


@pytest.fixture(scope="module")
def cap_json(tmp_path_factory):
    path = tmp_path_factory.mktemp("layouts") / "cap.json"
    save_layout(sphere_cap_layout(), path)
    return path


def test_plate_writes_3mf_and_folded_preview_and_json(cli, cap_json, tmp_path):
    import trimesh

    out, folded = tmp_path / "plate.3mf", tmp_path / "folded.stl"
    result = cli("plate", cap_json, "--profile", "x1-pla", "-o", out, "--folded", folded, "--json")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert (summary["parts"], summary["joins"], len(summary["plates"])) == (1, 0, 1)  # one plate: N = 1 of the split schema
    metrics = summary["plates"][0]
    assert metrics["plate"] == 1 and metrics["parts"] == []
    assert metrics["tiles"] == 184 and metrics["valid"] and metrics["fits_bed"]
    assert metrics["flat_overlap_mm3"] < 1e-6 and metrics["clearance_violation_mm3"] < 1e-4
    scene = trimesh.load(out)
    assert set(scene.geometry) == {"tiles", "connectors"}
    assert scene.geometry["tiles"].volume == pytest.approx(metrics["tile_volume_mm3"], rel=1e-6)
    preview = trimesh.load(folded)
    assert len(preview.faces) == 8 * metrics["tiles"]
    # the folded cap: every vertex at most half the thickness off the 60 mm sphere (plus bevel corners)
    radii = (preview.vertices**2).sum(axis=1) ** 0.5
    assert radii.min() > 60 - 1.2 - 0.5 and radii.max() < 60 + 1.2 + 0.5


def test_plate_prints_a_table(cli, cap_json, tmp_path):
    result = cli("plate", cap_json, "-o", tmp_path / "plate.stl")
    assert result.exit_code == 0, result.output
    assert "tiles / connectors" in result.stdout and "184 / " in result.stdout
    assert "connector band / slot" in result.stdout and "0.96-1.44" in result.stdout
    assert (tmp_path / "plate.stl").stat().st_size > 0


@pytest.mark.parametrize(
    "args, message",
    [
        (("missing.json",), "missing.json: no such file"),
        (("missing.obj",), "missing.obj: no such file"),
    ],
)
def test_missing_input(cli, tmp_path, args, message):
    result = cli("plate", tmp_path / args[0], "-o", tmp_path / "plate.3mf")
    assert result.exit_code == 2
    assert message in result.stderr and "Traceback" not in result.output


def test_bad_layout_file(cli, tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "freeshell-layout/0"}')
    result = cli("plate", bad, "-o", tmp_path / "plate.3mf")
    assert result.exit_code == 2
    assert "bad.json: field 'format' is 'freeshell-layout/0'" in result.stderr


@pytest.mark.parametrize("option", ["-o", "--folded"])
def test_unknown_output_type(cli, cap_json, tmp_path, option):
    args = ["-o", tmp_path / "plate.3mf", "--folded", tmp_path / "folded.stl"]
    args[args.index(option) + 1] = tmp_path / "plate.obj"
    result = cli("plate", cap_json, *args)
    assert result.exit_code == 2
    assert "plate.obj: unknown output type '.obj'; use .3mf or .stl" in result.stderr
    assert not list(tmp_path.iterdir())


def test_plate_too_large_for_the_bed_is_split_over_plates(cli, tmp_path):
    import zipfile

    big = tmp_path / "big.json"
    save_layout(cylinder_layout(radius=200, angle_deg=180, nu=16, nv=6, length=300, spread=1.1), big)
    result = cli("plate", big, "--profile", "mk4-pla", "-o", tmp_path / "plate.3mf", "--layout-out", tmp_path / "split.json")
    assert result.exit_code == 0, result.output
    with zipfile.ZipFile(tmp_path / "plate.3mf") as archive:
        model = archive.read("3D/3dmodel.model").decode()
    items = model.count("<item ")
    assert items >= 3  # 687 x 327 mm on a 244 x 204 mm printable area
    split = load_layout(tmp_path / "split.json").split
    assert split is not None and sum(len(p) for p in split.parts) == 192


def test_plate_that_no_split_can_fit_is_refused(cli, tmp_path):
    big = tmp_path / "big.json"
    save_layout(cylinder_layout(radius=200, angle_deg=180, nu=16, nv=6, length=300, spread=1.1), big)
    # a single 39 x 50 mm tile and its tab room is larger than 40 x 40 mm
    result = cli("plate", big, "--profile", "mk4-pla", "--max-plate", "40x40", "-o", tmp_path / "plate.3mf")
    assert result.exit_code == 2
    assert "mm too large for printer 'mk4'" in result.stderr and "printable area" in result.stderr
    assert not (tmp_path / "plate.3mf").exists()


def test_tile_too_thin_for_the_slot(cli, cap_json, tmp_path):
    result = cli("plate", cap_json, "-o", tmp_path / "p.3mf", "--set", "process.tile_thickness_mm=1.2")
    assert result.exit_code == 2
    assert "process.tile_thickness_mm 1.2 is too thin for a 0.48 mm connector" in result.stderr


def test_mirrored_tile_through_the_cli(cli, tmp_path):
    layout = cylinder_layout()
    tiles = layout.tile_array()
    tiles[3] = tiles[3] * [-1.0, 1.0] + [2 * tiles[3, :, 0].mean(), 0]
    path = tmp_path / "mirrored.json"
    save_layout(with_tiles(layout, tiles), path)
    result = cli("plate", path, "-o", tmp_path / "plate.3mf")
    assert result.exit_code == 2
    assert "mirrored tile(s) (first: tile 3)" in result.stderr


def test_split_plates_print_the_one_plate_schema_per_plate(cli, cap_json, tmp_path):
    one = json.loads(cli("plate", cap_json, "--profile", "x1-pla", "-o", tmp_path / "one.3mf", "--json").stdout)
    result = cli("plate", cap_json, "--profile", "x1-pla", "--max-plate", "60x60", "-o", tmp_path / "parts.3mf", "--json")
    assert result.exit_code == 0, result.output
    split = json.loads(result.stdout)
    assert split.keys() == one.keys() and split["parts"] > 1 and split["joins"] > 0
    assert all(plate.keys() == one["plates"][0].keys() for plate in split["plates"])
    # every part on exactly one plate, every tile in exactly one part
    parts = sorted(part for plate in split["plates"] for part in plate["parts"])
    assert parts == list(range(1, split["parts"] + 1))
    assert sum(plate["tiles"] for plate in split["plates"]) == one["plates"][0]["tiles"] == 184


def test_overlapping_tiles_are_refused_unless_forced(cli, tmp_path):
    path = tmp_path / "touching.json"
    save_layout(cylinder_layout(spread=1.0), path)
    result = cli("plate", path, "-o", tmp_path / "plate.3mf")
    assert result.exit_code == 2
    assert "overlap by 0.32 mm in the flat plate" in result.stderr and "process.tile_thickness_mm" in result.stderr
    assert not (tmp_path / "plate.3mf").exists()
    forced = cli("plate", path, "-o", tmp_path / "plate.3mf", "--force", "--json")
    assert forced.exit_code == 0
    metrics = json.loads(forced.stdout)["plates"][0]
    assert metrics["flat_overlap_mm3"] > 0.01 and metrics["min_flat_gap_mm"] < -0.3


def test_forced_plate_too_large_reports_it(cli, tmp_path):
    big = tmp_path / "big.json"
    save_layout(cylinder_layout(radius=200, angle_deg=180, nu=16, nv=6, length=300, spread=1.1), big)
    result = cli("plate", big, "--profile", "mk4-pla", "-o", tmp_path / "plate.stl", "--force", "--json")
    assert result.exit_code == 0
    assert json.loads(result.stdout)["plates"][0]["fits_bed"] is False


def test_prusa_project_is_one_object_with_two_parts_and_fine_band_layers(cli, cap_json, tmp_path):
    import xml.etree.ElementTree as ET
    import zipfile

    import trimesh

    project = tmp_path / "plate.prusa.3mf"
    result = cli("plate", cap_json, "-o", tmp_path / "plate.3mf", "--prusa", project, "--json")
    assert result.exit_code == 0, result.output
    metrics = json.loads(result.stdout)["plates"][0]
    with zipfile.ZipFile(project) as archive:
        config = ET.fromstring(archive.read("Metadata/Slic3r_PE_model.config"))
        ranges = ET.fromstring(archive.read("Metadata/Prusa_Slicer_layer_config_ranges.xml"))
        model = archive.read("3D/3dmodel.model").decode()
    assert 'slic3rpe:Version3mf">1<' in model and model.count("<object ") == 1
    volumes = config.findall("./object/volume")
    names = [v.find("metadata[@key='name']").get("value") for v in volumes]
    assert names == ["tiles", "connectors"]
    mesh = trimesh.load(project, force="mesh")
    bounds = [(int(v.get("firstid")), int(v.get("lastid"))) for v in volumes]
    assert bounds[0][0] == 0 and bounds[1][0] == bounds[0][1] + 1 and bounds[1][1] == len(mesh.faces) - 1
    # the triangle ranges are the two solids: their volumes are the plate's
    tiles = trimesh.Trimesh(mesh.vertices, mesh.faces[: bounds[0][1] + 1])
    connectors = trimesh.Trimesh(mesh.vertices, mesh.faces[bounds[1][0]:])
    assert tiles.volume == pytest.approx(metrics["tile_volume_mm3"], rel=1e-5)
    assert connectors.volume == pytest.approx(metrics["connector_volume_mm3"], rel=1e-5)
    band = ranges.find("./object/range")
    assert (float(band.get("min_z")), float(band.get("max_z"))) == (0.96, 1.44)
    assert band.find("option[@opt_key='layer_height']").text == "0.06"


def test_prusa_project_must_be_3mf(cli, cap_json, tmp_path):
    result = cli("plate", cap_json, "-o", tmp_path / "plate.3mf", "--prusa", tmp_path / "plate.stl")
    assert result.exit_code == 2
    assert "plate.stl: a PrusaSlicer project is a .3mf file" in result.stderr


def test_plate_from_a_mesh_runs_mesh_and_flatten_first(cli, tmp_path):
    import trimesh

    from freeshell_fab.examples import make_example

    mesh_path = tmp_path / "hemisphere.obj"
    trimesh.Trimesh(*make_example("hemisphere"), process=False).export(mesh_path)
    out = tmp_path / "plate.3mf"
    result = cli("plate", mesh_path, "--faces", "143", "--profile", "mk4-pla", "-o", out, "--json")
    assert result.exit_code == 0, result.output
    metrics = json.loads(result.stdout)["plates"][0]
    assert 120 < metrics["tiles"] < 170 and metrics["valid"] and metrics["fits_bed"]
    assert metrics["bed_mm"] == [250.0, 210.0] and out.stat().st_size > 0


def test_a_plate_too_large_for_the_bed_names_a_printer_it_fits(cli, tmp_path):
    big = tmp_path / "big.json"
    # about 330 x 330 mm: too large for the MK4, not for the CR-10 S5's 490 x 490 mm; and in
    # parts no larger than 40 x 40 mm it cannot be made at all (its tiles are larger)
    save_layout(cylinder_layout(radius=100, angle_deg=180, nu=12, nv=6, length=300, spread=1.1), big)
    result = cli("plate", big, "--profile", "mk4-pla", "--max-plate", "40x40", "-o", tmp_path / "plate.3mf")
    assert result.exit_code == 2
    assert "too large for printer 'mk4'" in result.stderr and "such as printer 'cr10-s5'" in result.stderr
    assert "'x1'" not in result.stderr and not (tmp_path / "plate.3mf").exists()
