"""Mesh intake: every format loads as one merged mesh, every bad input is one line and exit code 2,
and scaling gives physical sizes."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from freeshell_fab.errors import MeshError
from freeshell_fab.examples import ruled_grid
from freeshell_fab.mesh import (
    FORMATS,
    MeshOptions,
    check_mesh,
    load_mesh,
    merge_vertices,
    mesh_stats,
    prepare_mesh,
    save_mesh,
    scale_mesh,
    surface_area,
)


def small_sheet() -> tuple[np.ndarray, np.ndarray]:
    """A curved 4 x 3 strip of 24 triangles (units: mm), one boundary loop."""
    theta = np.linspace(0.0, 1.2, 5)
    rail = np.stack([30 * np.cos(theta), 30 * np.sin(theta), np.zeros_like(theta)], axis=1)
    return ruled_grid(rail, rail + [0.0, 0.0, 24.0], 3)


@pytest.mark.parametrize("suffix", FORMATS)
def test_each_format_loads_as_one_mesh_with_merged_vertices(tmp_path, suffix):
    V, F = small_sheet()
    path = tmp_path / f"sheet{suffix}"
    trimesh.Trimesh(V, F, process=False).export(path)
    V2, F2 = load_mesh(path)
    # STL stores three vertices per triangle: merging must give back the shared vertices.
    assert (len(V2), len(F2)) == (len(V), len(F))
    assert V2.dtype == np.float64 and F2.dtype == np.int64
    assert surface_area(V2, F2) == pytest.approx(surface_area(V, F), rel=1e-6)
    check_mesh(V2, F2, path.name)


def test_save_mesh_round_trips_every_format(tmp_path):
    V, F = small_sheet()
    for suffix in FORMATS:
        path = tmp_path / f"out{suffix}"
        save_mesh(path, V, F)
        V2, F2 = load_mesh(path)
        assert len(F2) == len(F) and surface_area(V2, F2) == pytest.approx(surface_area(V, F), rel=1e-6)
    assert not list(tmp_path.glob(".*.part"))  # no temporary files left behind


def test_merge_vertices_joins_split_copies_and_keeps_faces():
    V, F = small_sheet()
    split = V[F.reshape(-1)]  # every corner its own vertex, as in an STL
    V2, F2 = merge_vertices(split, np.arange(len(split)).reshape(-1, 3))
    assert len(V2) == len(V)
    assert np.allclose(V2[F2], V[F])


def test_two_objects_in_one_3mf_are_one_mesh_and_then_two_pieces(tmp_path, cli):
    V, F = small_sheet()
    scene = trimesh.Scene([trimesh.Trimesh(V, F), trimesh.Trimesh(V + [200.0, 0, 0], F)])
    path = tmp_path / "two.3mf"
    scene.export(path)
    V2, F2 = load_mesh(path)
    assert len(F2) == 2 * len(F)
    result = cli("mesh", path)
    assert result.exit_code == 2 and "2 separate pieces" in result.stderr


# ---------------------------------------------------------------------------------------------
# Every bad input: one line on stderr, exit code 2, no output file.

TRI = "v 0 0 0\nv 10 0 0\nv 0 10 0\n"
BAD_FILES = {
    "empty": ("empty.obj", "", "empty.obj: empty file"),
    "garbage_ply": ("junk.ply", "ply\nformat nonsense\n", "junk.ply: unreadable PLY file"),
    "garbage_3mf": ("junk.3mf", "not a zip archive", "junk.3mf: unreadable 3MF file"),
    "garbage_off": ("junk.off", "OFF\n3 1 0\n0 0\n", "junk.off: unreadable OFF file"),
    "no_faces": ("points.obj", TRI, "points.obj: no triangles in the file"),
    "unsupported": ("mesh.xyz", TRI, "mesh.xyz: unsupported mesh format '.xyz'"),
    "nan": ("nan.obj", "v nan 0 0\nv 10 0 0\nv 0 10 0\nf 1 2 3\n", "nan.obj: 1 vertices have NaN or infinite coordinates (first: vertex 0)"),
    "inf": ("inf.obj", "v 0 0 0\nv inf 0 0\nv 0 10 0\nf 1 2 3\n", "inf.obj: 1 vertices have NaN or infinite coordinates (first: vertex 1)"),
    "repeated_index": ("rep.obj", TRI + "v 10 10 0\nf 1 2 3\nf 2 2 4\n", "rep.obj: 1 degenerate faces with zero area (first: face 1)"),
    "zero_area": ("flat.obj", TRI + "v 20 0 0\nf 1 2 3\nf 2 1 4\n", "flat.obj: 1 degenerate faces with zero area (first: face 1)"),
    "nonmanifold_edge": ("fin.obj", TRI + "v 0 -10 0\nv 0 0 10\nf 1 2 3\nf 2 1 4\nf 1 2 5\n",
                         "fin.obj: 1 non-manifold edges shared by more than two faces (first: vertices 0-1)"),
    "orientation": ("flip.obj", TRI + "v 10 10 0\nf 1 2 3\nf 2 3 4\n", "flip.obj: faces are not consistently oriented"),
    "bowtie": ("bowtie.obj", TRI + "v -10 0 0\nv 0 -10 0\nf 1 2 3\nf 1 4 5\n",
               "bowtie.obj: 1 non-manifold vertices where separate fans of faces meet (first: vertex 0)"),
    "pieces": ("two.obj", TRI + "v 50 0 0\nv 60 0 0\nv 50 10 0\nf 1 2 3\nf 4 5 6\n",
               "two.obj: 2 separate pieces (largest has 1 of 2 faces)"),
    "closed": ("tetra.obj", TRI + "v 0 0 10\nf 1 3 2\nf 1 2 4\nf 2 3 4\nf 3 1 4\n",
               "tetra.obj: closed surface without a boundary"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_mesh_file_is_one_line_exit_2_and_writes_nothing(cli, tmp_path, case):
    name, text, message = BAD_FILES[case]
    path = tmp_path / name
    path.write_text(text)
    out = tmp_path / "out.obj"
    result = cli("mesh", path, "-o", out)
    assert result.exit_code == 2
    assert result.stderr.startswith("error: ") and message in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]  # no temporary file either


def test_missing_file_and_directory(cli, tmp_path):
    result = cli("mesh", tmp_path / "nope.obj", "-o", tmp_path / "out.obj")
    assert result.exit_code == 2 and "nope.obj: no such file" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    result = cli("mesh", tmp_path)
    assert result.exit_code == 2 and "not a file" in result.stderr
    assert not (tmp_path / "out.obj").exists()


@pytest.fixture()
def sheet_obj(tmp_path):
    path = tmp_path / "sheet.obj"
    save_mesh(path, *small_sheet())
    return path


@pytest.mark.parametrize(
    "args, message",
    [
        (["--size", "100", "--scale", "2"], "give either --size or --scale, not both"),
        (["--edge", "5", "--faces", "100"], "give either --edge or --faces, not both"),
        (["--size", "-3"], "--size (size_mm) must be a positive number, got -3.0"),
        (["--scale", "0"], "--scale (scale) must be a positive number, got 0.0"),
        (["--edge", "nan"], "--edge (edge_mm) must be a positive number, got nan"),
        (["--faces", "3"], "--faces (faces) must be at least 8, got 3"),
        (["--no-remesh", "--edge", "10"], "--no-remesh keeps the mesh as it is: drop --edge/--faces"),
        (["--edge", "0.01"], "sheet.obj: edge 0.01 mm is too small"),
        (["--edge", "500"], "sheet.obj: edge 500 mm is too long"),
        (["-o", "{dir}/out.xyz"], "out.xyz: cannot write mesh format '.xyz'"),
    ],
)
def test_bad_options_are_one_line_exit_2(cli, sheet_obj, args, message):
    out = sheet_obj.parent / "out.obj"
    result = cli("mesh", sheet_obj, *[a.format(dir=sheet_obj.parent) for a in args], *([] if "-o" in args else ["-o", out]))
    assert result.exit_code == 2
    assert result.stderr.startswith("error: ") and message in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert sorted(p.name for p in sheet_obj.parent.iterdir()) == ["sheet.obj"]


def test_mesh_options_validate_in_python_too():
    with pytest.raises(MeshError, match="not both"):
        MeshOptions(size_mm=1, scale=2)
    assert MeshOptions().edge_mm is None and MeshOptions().remesh


# ---------------------------------------------------------------------------------------------
# Scaling


def test_size_sets_the_longest_bbox_side_and_scale_multiplies(tmp_path):
    V, F = small_sheet()
    longest = np.ptp(V, axis=0).max()
    sized = scale_mesh(V, size_mm=200.0)
    assert np.ptp(sized, axis=0).max() == pytest.approx(200.0)
    # Uniform: shape kept, every length multiplied by the same factor.
    assert np.allclose(sized, V * 200.0 / longest)
    assert np.allclose(scale_mesh(V, scale=2.5), V * 2.5)
    assert np.array_equal(scale_mesh(V), V)

    path = tmp_path / "sheet.obj"
    save_mesh(path, V, F)
    prepared = prepare_mesh(path, MeshOptions(scale=10.0, remesh=False))
    assert prepared.stats.area_mm2 == pytest.approx(100.0 * surface_area(V, F), rel=1e-9)
    assert prepared.stats.faces == len(F) and prepared.source == str(path)
    prepared = prepare_mesh(path, MeshOptions(size_mm=50.0, remesh=False))
    assert max(prepared.stats.bbox_mm) == pytest.approx(50.0)


def test_stats_report_faces_edges_loops_area():
    V, F = small_sheet()
    stats = mesh_stats(V, F)
    assert stats.faces == 24 and stats.vertices == 20 and stats.boundary_loops == 1
    assert stats.min_edge_mm <= stats.mean_edge_mm <= stats.max_edge_mm
    assert stats.area_mm2 == pytest.approx(surface_area(V, F))
    # The strip's rulings are 8 mm pieces; arcs are 30 * 0.3 mm chords; diagonals are longer.
    assert stats.min_edge_mm == pytest.approx(min(8.0, 2 * 30 * np.sin(0.15)))


def test_mesh_command_json_and_no_remesh(cli, sheet_obj):
    out = sheet_obj.parent / "copy.ply"
    result = cli("mesh", sheet_obj, "--no-remesh", "--scale", "2", "-o", out, "--json")
    assert result.exit_code == 0, result.stderr
    data = json.loads(result.stdout)
    assert data["stats"]["faces"] == 24 and data["output"] == str(out)
    V, F = load_mesh(out)
    assert surface_area(V, F) == pytest.approx(4 * surface_area(*small_sheet()), rel=1e-6)


def test_mesh_command_prints_a_table(cli, sheet_obj):
    result = cli("mesh", sheet_obj, "--no-remesh")
    assert result.exit_code == 0
    assert "edge spread" in result.stdout and "boundary loops" in result.stdout
