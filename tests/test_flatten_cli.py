"""The ``flatten`` command: outputs, JSON, SVG, and every user-facing error (exit code 2)."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import pytest

from freeshell_fab.flatten import flatten
from freeshell_fab.layout import save_layout
from test_flatten import cylinder_strip, sphere_cap


@pytest.fixture(scope="module")
def layout_file(tmp_path_factory):
    V, F = cylinder_strip(n_around=6, n_along=3)
    path = tmp_path_factory.mktemp("flat") / "strip.layout.json"
    save_layout(flatten(V, F), path)
    return path


@pytest.fixture()
def strip_obj(tmp_path):
    import trimesh

    V, F = cylinder_strip(n_around=6, n_along=3)
    path = tmp_path / "strip.obj"
    trimesh.Trimesh(V, F, process=False).export(path)
    return path


def test_layout_input_prints_metrics_and_draws_svg(cli, layout_file, tmp_path):
    svg = tmp_path / "strip.svg"
    result = cli("flatten", layout_file, "--svg", svg, "--json")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["metrics"]["cut"] == 0 and report["metrics"]["connected"] is True
    root = ET.parse(svg).getroot()
    ns = "{http://www.w3.org/2000/svg}"
    assert len(root.findall(f".//{ns}polygon")) == report["metrics"]["faces"]
    # one coloured line per connector, plus none dashed (nothing is cut)
    coloured = [e for e in root.iter(f"{ns}line") if e.get("stroke")]
    assert len(coloured) == report["metrics"]["retained"]
    table = cli("flatten", layout_file)
    assert table.exit_code == 0 and "required shrink max" in table.stdout


def test_svg_dashes_cut_linkages(tmp_path):
    from freeshell_fab.flatten.svg import layout_svg

    V, F = sphere_cap(rings=3)
    layout = flatten(V, F)
    root = ET.fromstring(layout_svg(layout))
    ns = "{http://www.w3.org/2000/svg}"
    dashed = [g for g in root.iter(f"{ns}g") if g.get("stroke-dasharray")]
    assert len(dashed) == 1 and len(dashed[0].findall(f"{ns}line")) == 2 * layout.metrics["cut"]


def test_layout_with_linkages_beyond_the_rate_exits_2(cli, tmp_path):
    V, F = sphere_cap(rings=3)
    layout = flatten(V, F, shrink_rate=0.01)  # bevel clearance alone needs more than 1 %
    assert layout.metrics["shrink_violations"] > 0
    path = tmp_path / "bad.layout.json"
    save_layout(layout, path)
    result = cli("flatten", path)
    assert result.exit_code == 2
    assert f"error: {layout.metrics['shrink_violations']} retained linkages need a shrink outside" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "args, message",
    [
        (["missing.obj", "-o", "x.json"], "missing.obj: no such file"),
        (["missing.json"], "missing.json: no such file"),
        (["{obj}"], "needs --output/-o"),
        (["{obj}", "-o", "layout.txt"], "name it *.json"),
        (["{obj}", "-o", "x.json", "--svg", "x.png"], "needs a .svg file name"),
        (["{obj}", "-o", "x.json", "--shrink-rate", "1.5"], "--shrink-rate 1.5 is outside"),
        (["{obj}", "-o", "x.json", "--cutting-rate", "-0.2"], "--cutting-rate -0.2 is outside"),
        (["{obj}", "-o", "x.json", "--time-limit", "0"], "--time-limit 0 is not above 0"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(cli, strip_obj, tmp_path, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    result = cli("flatten", *[a.format(obj=strip_obj) for a in args])
    assert result.exit_code == 2
    assert result.stderr.startswith("error: ") and message in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x.json").exists()


def test_invalid_layout_file_is_reported(cli, tmp_path):
    path = tmp_path / "broken.json"
    path.write_text('{"format": "freeshell-layout/1", "units": "mm"}')
    result = cli("flatten", path)
    assert result.exit_code == 2 and "broken.json: field" in result.stderr


def test_mesh_input_writes_layout_and_svg(cli, strip_obj, tmp_path):
    out, svg = tmp_path / "strip.layout.json", tmp_path / "strip.svg"
    result = cli("flatten", strip_obj, "--no-remesh", "--profile", "x1-pla", "-o", out, "--svg", svg, "--json")
    assert result.exit_code == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["params"]["shrink_rate"] == pytest.approx(0.14)
    assert report["metrics"]["cut"] == 0 and report["metrics"]["faces"] == 36
    assert out.is_file() and svg.is_file()
    higher = cli("flatten", strip_obj, "--no-remesh", "-o", out, "--shrink-rate", "0.2", "--cutting-rate", "0.3", "--json")
    assert json.loads(higher.stdout)["params"]["shrink_rate"] == 0.2
    assert json.loads(higher.stdout)["params"]["cutting_rate"] == 0.3


def test_unknown_profile_is_reported(cli, strip_obj, tmp_path):
    result = cli("flatten", strip_obj, "-o", tmp_path / "x.json", "--profile", "no-such-preset")
    assert result.exit_code == 2 and "no-such-preset" in result.stderr


def test_a_shell_too_tightly_curved_for_its_tiles_is_written_and_explained(cli, shared_meshes, tmp_path):
    out = tmp_path / "tunnel.json"
    result = cli("flatten", shared_meshes / "halftunnel.off", "--size", "150", "-o", out, "--json")
    assert result.exit_code == 2
    line = result.stderr.strip().splitlines()[-1]
    assert line.startswith("error: ") and "groups no connector within the rate can join" in line and "--size" in line
    metrics = json.loads(result.stdout)["metrics"]
    assert metrics["joinable_groups"] > 10 and metrics["trials"] == 1 and out.is_file()


def test_json_reports_start_up_mesh_and_flattening_seconds_apart(cli, strip_obj, tmp_path):
    result = cli("flatten", strip_obj, "--no-remesh", "-o", tmp_path / "strip.layout.json", "--json")
    assert result.exit_code == 0, result.stderr
    report = json.loads(result.stdout)
    # in-process, the start-up is this test process's age: at least the imports it has done
    assert report["startup_seconds"] > 0 and report["mesh_seconds"] >= 0
    metrics = report["metrics"]
    assert 0 < metrics["seconds"] < 60 and metrics["time_limit_s"] == 120 and metrics["unfinished"] == []


def test_time_limit_writes_the_best_layout_so_far_and_says_what_it_left(cli, tmp_path):
    import trimesh

    V, F = sphere_cap(rings=6)
    mesh, out = tmp_path / "cap.obj", tmp_path / "cap.layout.json"
    trimesh.Trimesh(V, F, process=False).export(mesh)
    result = cli("flatten", mesh, "--no-remesh", "-o", out, "--time-limit", "1e-9", "--json")
    metrics = json.loads(result.stdout)["metrics"]
    assert out.is_file() and metrics["time_limit_s"] == 1e-9 and metrics["trials"] == 1
    assert "note: stopped at the 1e-09 s time limit (trial 1/8: contraction after iteration 0 of 8" in result.stderr
    # the layout is written as it is: valid or not, the exit code and message say which
    if result.exit_code:
        assert result.exit_code == 2 and "or a longer --time-limit" in result.stderr.strip().splitlines()[-1]
