"""Splitting a layout too large for the bed into parts, and the multi-plate files it gives.

Everything is read back from the files the tools write (layout.json, plate.3mf, the G-code,
job.json) and measured afresh: the parts' tiles, their connectivity through retained linkages,
the shrink every retained connector needs, each part's footprint, every tile a body of its own
in the 3MF, every extrusion of every G-code inside the bed.
"""

from __future__ import annotations

import hashlib
import json
import re
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from freeshell_fab.job import JobReport

CORE = "{http://schemas.microsoft.com/3dmanufacturing/core/2015/02}"


def run_cli(*args):
    from freeshell_fab.cli import app

    return CliRunner().invoke(app, [str(a) for a in args], catch_exceptions=False)


def extrusion_points(text: str) -> np.ndarray:
    """Start and end xy (n, 2) mm of every extruding G0/G1 move, read independently of our parser:
    G90/G91, M82/M83 and G92 are followed; a move extrudes when E grows while x or y changes."""
    pos, e, absolute, e_absolute = np.zeros(3), 0.0, True, True
    points = []
    for raw in text.splitlines():
        line = raw.split(";", 1)[0].strip().upper()
        if not line:
            continue
        words = dict((w[0], w[1:]) for w in line.split() if len(w) > 1 or w in ("G", "M"))
        code = line.split()[0]
        if code == "G90":
            absolute = True
        elif code == "G91":
            absolute = False
        elif code == "M82":
            e_absolute = True
        elif code == "M83":
            e_absolute = False
        elif code == "G92" and "E" in words:
            e = float(words["E"])
        elif code in ("G0", "G1"):
            new = pos.copy()
            for k, axis in enumerate("XYZ"):
                if axis in words:
                    new[k] = float(words[axis]) if absolute else pos[k] + float(words[axis])
            fed = 0.0
            if "E" in words:
                value = float(words["E"])
                fed = value - e if (e_absolute and absolute) else value
                e = value if (e_absolute and absolute) else e + value
            if fed > 1e-9 and np.any(new[:2] != pos[:2]):
                points += [pos[:2].copy(), new[:2].copy()]
            pos = new
    return np.array(points).reshape(-1, 2)


def needed_shrink(layout) -> np.ndarray:
    """1 - |c_f - c_g| folded / flat, per linkage, from the layout's own coordinates."""
    faces, _, _ = layout.linkage_arrays()
    c2 = layout.tile_array().mean(axis=1)
    c3 = layout.vertex_array()[layout.face_array()].mean(axis=1)
    return 1 - np.linalg.norm(c3[faces[:, 0]] - c3[faces[:, 1]], axis=1) / np.linalg.norm(c2[faces[:, 0]] - c2[faces[:, 1]], axis=1)


def part_components(layout, tiles) -> int:
    """Connected pieces of ``tiles`` joined by retained linkages (what holds a printed part together)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    faces, _, kept = layout.linkage_arrays()
    inside = np.zeros(len(layout.tiles), dtype=bool)
    inside[tiles] = True
    edges = faces[kept & inside[faces[:, 0]] & inside[faces[:, 1]]]
    n = len(layout.tiles)
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    labels = connected_components(graph, directed=False)[1]
    return len(np.unique(labels[tiles]))


def fits(points: np.ndarray, short: float, long: float) -> bool:
    """Whether ``points`` fit a short x long box at some rotation (1-degree sweep)."""
    for degrees in np.arange(0, 180, 1.0):
        a = np.radians(degrees)
        rotated = points @ np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        size = np.sort(rotated.max(axis=0) - rotated.min(axis=0))
        if size[0] <= short and size[1] <= long:
            return True
    return False


def plate_meshes(path: Path) -> dict[str, dict[str, "object"]]:
    """The plates of a multi-plate plate.3mf read from its XML: build item name -> component
    object name -> trimesh mesh (in bed coordinates, the item's offset not applied)."""
    import trimesh

    with zipfile.ZipFile(path) as archive:
        root = ET.fromstring(archive.read("3D/3dmodel.model"))
    objects = {o.get("id"): o for o in root.iter(f"{CORE}object")}

    def mesh_of(obj):
        mesh = obj.find(f"{CORE}mesh")
        v = np.array([[float(x.get(a)) for a in "xyz"] for x in mesh.iter(f"{CORE}vertex")])
        f = np.array([[int(t.get(a)) for a in ("v1", "v2", "v3")] for t in mesh.iter(f"{CORE}triangle")])
        return trimesh.Trimesh(v, f, process=False)

    plates = {}
    for item in root.find(f"{CORE}build").iter(f"{CORE}item"):
        obj = objects[item.get("objectid")]
        parts = {objects[c.get("objectid")].get("name"): mesh_of(objects[c.get("objectid")])
                 for c in obj.iter(f"{CORE}component")}
        plates[obj.get("name")] = parts
    return plates


# --- the example mask on the Ender 3 with every default ------------------------------------------


@pytest.fixture(scope="module")
def ender3_job(tmp_path_factory):
    """``print mask.obj --profile ender3-pla --dry-run`` on the example mask, every other default."""
    folder = tmp_path_factory.mktemp("ender3")
    mask = folder / "mask.obj"
    assert run_cli("example", "mask", "-o", mask).exit_code == 0
    out = folder / "mask-job"
    result = run_cli("print", mask, "--profile", "ender3-pla", "--dry-run", "--out", out)
    return result, out


def test_mask_on_the_ender3_is_split_and_every_plate_prints_inside_the_bed(ender3_job):
    result, out = ender3_job
    assert result.exit_code == 0, result.output
    report = JobReport.model_validate_json((out / "job.json").read_text())
    assert report.status == "dry-run" and len(report.plates) >= 2
    assert not (out / "plate.gcode").exists()  # the one-plate name is not used for a split job
    for plate in report.plates:
        assert plate.file == f"plate{plate.plate}.gcode"
        xy = extrusion_points((out / plate.file).read_text())
        assert len(xy) > 1000
        # the Ender 3's 220 x 220 mm bed: every extrusion on it
        assert xy.min() >= 0.0 and xy.max() <= 220.0, (plate.file, xy.min(axis=0), xy.max(axis=0))


def test_mask_parts_hold_every_tile_once_each_connected_within_the_rate(ender3_job):
    from freeshell_fab.layout import load_layout
    from freeshell_fab.profiles import resolve_profile

    _, out = ender3_job
    layout = load_layout(out / "layout.json")
    split = layout.split
    assert split is not None and len(split.parts) >= 2
    every = np.concatenate([np.asarray(p) for p in split.parts])
    assert np.array_equal(np.sort(every), np.arange(len(layout.tiles)))  # each tile exactly once
    for tiles in split.parts:
        assert part_components(layout, tiles) == 1  # one connected piece through its connectors
        assert len(tiles) >= 6  # no slivers
    faces, _, kept = layout.linkage_arrays()
    profile = resolve_profile("ender3-pla")
    rate = profile.material.shrink_rate_at(profile.process.bath_temperature_c)
    shrink = needed_shrink(layout)[kept]
    assert shrink.min() >= 0.0 and shrink.max() <= rate, (shrink.min(), shrink.max(), rate)
    # the joins are exactly the linkages between parts, all cut
    part = np.empty(len(layout.tiles), dtype=int)
    for index, tiles in enumerate(split.parts):
        part[tiles] = index
    between = np.flatnonzero(part[faces[:, 0]] != part[faces[:, 1]])
    assert sorted(j.linkage for j in split.joins) == between.tolist()
    assert not kept[between].any()


def test_mask_plates_do_not_overlap_and_fit(ender3_job):
    from freeshell_fab.layout import load_layout

    _, out = ender3_job
    layout = load_layout(out / "layout.json")
    report = JobReport.model_validate_json((out / "job.json").read_text())
    plates = plate_meshes(out / "plate.3mf")
    assert list(plates) == [f"plate{p.plate}" for p in report.plates]  # one build item per plate
    for plate in report.plates:
        meshes = plates[f"plate{plate.plate}"]
        assert set(meshes) == {f"plate{plate.plate}-tiles", f"plate{plate.plate}-connectors"}
        tiles = meshes[f"plate{plate.plate}-tiles"]
        # every tile a body of its own: overlapping or fused tiles would merge into one
        expected = sum(len(layout.split.parts[k - 1]) for k in plate.parts)
        assert len(tiles.split(only_watertight=False)) == expected
        lo, hi = tiles.bounds
        assert lo[0] >= 5 - 1e-6 and lo[1] >= 5 - 1e-6 and hi[0] <= 215 + 1e-6 and hi[1] <= 215 + 1e-6
        assert lo[2] >= -1e-6 and hi[2] <= 2.4 + 1e-6


def test_mask_layout_svg_numbers_every_join_on_both_sides_and_gives_the_snap_order(ender3_job):
    from freeshell_fab.layout import load_layout

    _, out = ender3_job
    layout = load_layout(out / "layout.json")
    svg = (out / "layout.svg").read_text()
    numbers = re.findall(r'class="join-number"[^>]*>(\d+)<', svg)
    assert sorted(numbers, key=int) == sorted([str(j.number) for j in layout.split.joins] * 2, key=int)
    assert svg.count('class="part"') == len(layout.split.parts)
    steps = layout.split.snap_order
    assert [s.part for s in steps] == list(range(2, len(layout.split.parts) + 1))
    assert all(max(s.onto) < s.part for s in steps)
    assert sorted(k for s in steps for k in s.joins) == list(range(1, len(layout.split.joins) + 1))
    for k, step in enumerate(steps, 1):
        assert re.search(rf'class="snap-step"[^>]*>{k}\. Snap part {step.part} onto', svg)
    html = (out / "report.html").read_text()
    parts = html[html.index('id="parts"'):]
    assert "Snap order" in parts and all(f"plate{p}.gcode" in parts for p in range(1, len(steps) + 2))


# --- smaller parts on request, interlocks on every join ------------------------------------------


@pytest.fixture(scope="module")
def mask_layout(ender3_job):
    """The example mask flattened as the job did (its target.obj, Ender 3 profile), in one piece."""
    from freeshell_fab.flatten import flatten_mesh
    from freeshell_fab.mesh import MeshOptions, prepare_mesh
    from freeshell_fab.profiles import resolve_profile

    _, out = ender3_job
    prepared = prepare_mesh(out / "target.obj", MeshOptions(remesh=False))
    layout = flatten_mesh(prepared, resolve_profile("ender3-pla"))
    assert layout.split is None and layout.metrics["connected"]
    return layout


@pytest.mark.parametrize("max_plate", [(180.0, 180.0), (120.0, 120.0)])
def test_smaller_plates_give_fitting_connected_parts_with_interlocked_joins(mask_layout, max_plate):
    from freeshell_fab.plate import build_plates
    from freeshell_fab.plate.interlocks import FULL, SHORTENED
    from freeshell_fab.plate.split import SLACK_MM, fit_layout
    from freeshell_fab.profiles import resolve_profile

    profile = resolve_profile("mk4-pla")
    layout = fit_layout(mask_layout, profile, max_plate)
    split = layout.split
    assert split is not None
    every = np.sort(np.concatenate([np.asarray(p) for p in split.parts]))
    assert np.array_equal(every, np.arange(len(layout.tiles)))
    X = layout.tile_array()
    short, long = sorted(max_plate)
    for tiles in split.parts:
        assert part_components(layout, tiles) == 1
        # the mid-plane tiles with room for the bevels and tabs fit the requested size
        assert fits(X[tiles].reshape(-1, 2), short - 2 * SLACK_MM, long - 2 * SLACK_MM)
    # retained linkages only lose connectors: the needed shrink stays inside the rate
    kept = layout.linkage_arrays()[2]
    assert kept.sum() < mask_layout.linkage_arrays()[2].sum()
    assert needed_shrink(layout)[kept].max() <= profile.material.shrink_rate_at(profile.process.bath_temperature_c)
    plates = build_plates(layout, profile)
    assert sum(p.metrics.tiles for p in plates) == len(layout.tiles)
    # every join has its snap interlock: the tab on the male tile's plate, the notch on the female's
    faces = layout.linkage_arrays()[0]
    placed_tabs, placed_notches = set(), set()
    for plate in plates:
        ids = np.concatenate([np.asarray(split.parts[k - 1]) for k in plate.parts])
        ids = np.sort(ids)
        locks = plate.interlocks
        ok = np.isin(locks.status, (FULL, SHORTENED))
        for row in np.flatnonzero(ok):
            f, g = locks.faces[row]
            if f >= 0 and row in locks.tab_of:
                placed_tabs.add(int(ids[f]))
            if g >= 0 and row in locks.notch_of:
                placed_notches.add(int(ids[g]))
    for join in split.joins:
        f, g = faces[join.linkage]
        assert f in placed_tabs and g in placed_notches, f"join {join.number}: tiles {f}, {g}"


def test_a_layout_that_fits_takes_the_one_plate_path_unchanged(mask_layout, tmp_path):
    from freeshell_fab.layout import save_layout
    from freeshell_fab.plate.split import fit_layout
    from freeshell_fab.profiles import resolve_profile

    big = resolve_profile("cr10-s5-pla")
    assert fit_layout(mask_layout, big) is mask_layout
    save_layout(mask_layout, tmp_path / "layout.json")
    assert "split" not in json.loads((tmp_path / "layout.json").read_text())  # the file as it always was
    # too large only for the requested plate size: then it is split
    assert fit_layout(mask_layout, big, (150.0, 150.0)).split is not None


def test_split_layout_round_trips_and_a_broken_split_is_refused(mask_layout, tmp_path):
    from freeshell_fab.errors import LayoutError
    from freeshell_fab.layout import load_layout, save_layout
    from freeshell_fab.plate.split import fit_layout
    from freeshell_fab.profiles import resolve_profile

    layout = fit_layout(mask_layout, resolve_profile("ender3-pla"))
    save_layout(layout, tmp_path / "split.json")
    again = load_layout(tmp_path / "split.json")
    assert again.split == layout.split
    data = json.loads((tmp_path / "split.json").read_text())
    data["split"]["parts"][1].append(data["split"]["parts"][0][0])  # a tile in two parts
    (tmp_path / "bad.json").write_text(json.dumps(data))
    with pytest.raises(LayoutError, match="split"):
        load_layout(tmp_path / "bad.json")


# --- the face scan on the X1: one multi-plate .gcode.3mf ------------------------------------------


@pytest.fixture(scope="module")
def face_x1_job(tmp_path_factory, shared_meshes):
    out = tmp_path_factory.mktemp("face") / "face-job"
    result = run_cli("print", shared_meshes / "face.obj", "--size", 200, "--faces", 250, "--profile", "x1-pla", "--out", out)
    return result, out


def test_face_on_the_x1_is_one_multi_plate_archive_whose_plates_fit_the_bed(face_x1_job):
    result, out = face_x1_job
    assert result.exit_code == 0, result.output
    report = JobReport.model_validate_json((out / "job.json").read_text())
    assert report.status == "offline" and len(report.plates) >= 2
    archive = zipfile.ZipFile(out / "plate.gcode.3mf")
    names = archive.namelist()
    for k in range(1, len(report.plates) + 1):
        gcode = archive.read(f"Metadata/plate_{k}.gcode")
        assert archive.read(f"Metadata/plate_{k}.gcode.md5").decode() == hashlib.md5(gcode).hexdigest().upper()
        assert archive.read(f"Metadata/plate_{k}.png")[:8] == b"\x89PNG\r\n\x1a\n"
        xy = extrusion_points(gcode.decode())
        assert len(xy) > 1000
        assert xy.min() >= 0.0 and xy.max() <= 256.0, (k, xy.min(axis=0), xy.max(axis=0))
    assert f"Metadata/plate_{len(report.plates) + 1}.gcode" not in names
    # slice_info.config: one <plate> per plate, index k, its own prediction and weight
    info = ET.fromstring(archive.read("Metadata/slice_info.config"))
    plates = info.findall("plate")
    assert len(plates) == len(report.plates)
    for k, (element, plate) in enumerate(zip(plates, report.plates), 1):
        meta = {m.get("key"): m.get("value") for m in element.findall("metadata")}
        assert meta["index"] == str(k) and meta["printer_model_id"]
        assert float(meta["prediction"]) == pytest.approx(plate.estimated_seconds, abs=1)
        assert float(meta["weight"]) == pytest.approx(plate.filament_g, abs=0.01)
        assert plate.member == f"Metadata/plate_{k}.gcode" and plate.file == "plate.gcode.3mf"
    settings = ET.fromstring(archive.read("Metadata/model_settings.config"))
    files = [m.get("value") for p in settings.findall("plate") for m in p.findall("metadata") if m.get("key") == "gcode_file"]
    assert files == [f"Metadata/plate_{k}.gcode" for k in range(1, len(report.plates) + 1)]


def test_face_parts_each_fit_the_x1_and_the_3mf_has_a_build_item_per_plate(face_x1_job):
    from freeshell_fab.layout import load_layout

    _, out = face_x1_job
    layout = load_layout(out / "layout.json")
    report = JobReport.model_validate_json((out / "job.json").read_text())
    X = layout.tile_array()
    for tiles in layout.split.parts:
        assert part_components(layout, tiles) == 1
        assert fits(X[tiles].reshape(-1, 2), 250, 250)  # 256 mm less the 3 mm margins
    plates = plate_meshes(out / "plate.3mf")
    assert len(plates) == len(report.plates)
    for name, meshes in plates.items():
        lo, hi = meshes[f"{name}-tiles"].bounds
        assert lo[0] >= 3 - 1e-6 and lo[1] >= 3 - 1e-6 and hi[0] <= 253 + 1e-6 and hi[1] <= 253 + 1e-6


def test_bad_max_plate_is_one_line(tmp_path):
    result = run_cli("plate", tmp_path / "none.json", "-o", tmp_path / "p.3mf", "--max-plate", "big")
    assert result.exit_code == 2
    assert result.stderr.strip().splitlines()[-1].startswith("error: --max-plate 'big'")


def test_mask_parts_do_not_wrap_around_the_eye_holes(ender3_job):
    """Each part holds all of an eye hole's rim or at most 60 % of it: no part curls around a hole."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from freeshell_fab.layout import load_layout

    _, out = ender3_job
    layout = load_layout(out / "layout.json")
    F, V = layout.face_array(), layout.vertex_array()
    edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    owner = np.tile(np.arange(len(F)), 3)
    _, inverse, counts = np.unique(edges, axis=0, return_inverse=True, return_counts=True)
    rim = counts[inverse.ravel()] == 1
    edges, owner = edges[rim], owner[rim]
    n = len(V)
    loop_of = connected_components(coo_matrix((np.ones(len(edges)), tuple(edges.T)), shape=(n, n)), directed=False)[1]
    loops = loop_of[edges[:, 0]]
    lengths = {k: np.linalg.norm(V[edges[loops == k, 0]] - V[edges[loops == k, 1]], axis=1).sum() for k in np.unique(loops)}
    holes = sorted(lengths, key=lengths.get)[:-1]  # the longest loop is the mask's outer edge
    assert len(holes) == 2  # the eyes
    for tiles in layout.split.parts:
        for hole in holes:
            held = np.isin(owner[loops == hole], tiles).mean()
            assert held == 1.0 or held <= 0.6, held
