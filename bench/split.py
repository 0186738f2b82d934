"""Splitting a layout into bed-sized parts: parts, cut linkages and CPU time, against a grid split.

Cases: the example mask as ``print`` makes it (11 mm edges, 416 tiles) on the Ender 3 (210 x 210 mm
printable), on a Prusa MINI-size area (``--max-plate 180x180``) and for a small pot (120 x 120 mm);
the face scan at 200 mm, ~250 faces on the X1 (250 x 250 mm). For each it runs
:func:`~freeshell_fab.plate.split.split_layout` (CPU time, best of 3) and, as the baseline measured
in the same run, the obvious split: the layout turned to its best rotation and cut by a grid of
cells the part size, every connected piece of a cell one part. It prints the parts, the
retained linkages cut, slivers (parts under 6 tiles) and parts that do not fit, and the ratios.

Run: ``.venv/bin/python bench/split.py``
"""

from __future__ import annotations

import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from machine import cpu_model  # noqa: E402
from scipy.sparse import coo_matrix  # noqa: E402
from scipy.sparse.csgraph import connected_components  # noqa: E402

from freeshell_fab.examples import make_example  # noqa: E402
from freeshell_fab.flatten import flatten_mesh  # noqa: E402
from freeshell_fab.mesh import MeshOptions, prepare_mesh, save_mesh  # noqa: E402
from freeshell_fab.plate.split import SLACK_MM, footprint_points, overflow_mm, part_area, split_layout  # noqa: E402
from freeshell_fab.profiles import resolve_profile  # noqa: E402

SHARED = Path(__file__).resolve().parent.parent.parent / "shared" / "meshes"


def grid_split(layout, points, area) -> tuple[int, int, int, int]:
    """(parts, retained linkages cut, parts under 6 tiles, parts that do not fit) of a grid split."""
    _, angle = overflow_mm(points.reshape(-1, 2), area, SLACK_MM)
    a = np.radians(angle)
    c = layout.tile_array().mean(axis=1) @ np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    cell = np.array([area.long, area.short]) - 2 * SLACK_MM
    if np.ptp(c[:, 0]) < np.ptp(c[:, 1]):
        cell = cell[::-1]
    index = np.floor((c - c.min(axis=0)) / cell).astype(int)
    label = index[:, 0] * 1000 + index[:, 1]
    faces, _, kept = layout.linkage_arrays()
    same = kept & (label[faces[:, 0]] == label[faces[:, 1]])
    n = len(c)
    graph = coo_matrix((np.ones(same.sum()), (faces[same, 0], faces[same, 1])), shape=(n, n))
    count, piece = connected_components(graph, directed=False)
    sizes = np.bincount(piece)
    cut = int((kept & (piece[faces[:, 0]] != piece[faces[:, 1]])).sum())
    misfit = sum(overflow_mm(points[piece == p].reshape(-1, 2), area, SLACK_MM)[0] > 0 for p in range(count))
    return count, cut, int((sizes < 6).sum()), int(misfit)


def main() -> None:
    print(f"CPU: {cpu_model()} ({platform.python_version()}); times are process CPU seconds")
    work = Path("/tmp/freeshell-bench-split")
    work.mkdir(exist_ok=True)
    mask = work / "mask.obj"
    V, F = make_example("mask")
    save_mesh(mask, V, F)
    cases = [
        ("mask", mask, MeshOptions(edge_mm=11.0), "ender3-pla", None),
        ("mask", mask, MeshOptions(edge_mm=11.0), "mk4-pla", (180.0, 180.0)),
        ("mask", mask, MeshOptions(edge_mm=11.0), "mk4-pla", (120.0, 120.0)),
        ("face", SHARED / "face.obj", MeshOptions(size_mm=200.0, faces=250), "x1-pla", None),
    ]
    layouts: dict = {}
    header = f"{'case':34s} {'tiles':>5s} {'parts':>9s} {'cut':>9s} {'slivers':>9s} {'misfit':>8s} {'cpu s':>6s}"
    print(header)
    print(f"{'':34s} {'':>5s} {'ours/grid':>9s} {'ours/grid':>9s} {'ours/grid':>9s} {'grid':>8s}")
    for name, path, options, preset, max_plate in cases:
        profile = resolve_profile(preset)
        key = (name, preset.split("-")[0] if name == "face" else "mask")
        if key not in layouts:
            layouts[key] = flatten_mesh(prepare_mesh(path, options), profile)
        layout = layouts[key]
        area = part_area(profile.printer, max_plate)
        points = footprint_points(layout, profile.process.tile_thickness_mm)
        times = []
        for _ in range(3):
            start = time.process_time()
            split = split_layout(layout, area, points=points)
            times.append(time.process_time() - start)
        kept_before = int(layout.linkage_arrays()[2].sum())
        ours_cut = kept_before - int(split.linkage_arrays()[2].sum())
        ours_parts = len(split.split.parts)
        ours_slivers = sum(len(p) < 6 for p in split.split.parts)
        grid = grid_split(layout, points, area)
        label = f"{name} {preset} {'x'.join(f'{v:g}' for v in max_plate) if max_plate else 'bed'}"
        print(f"{label:34s} {len(layout.tiles):5d} {ours_parts:4d}/{grid[0]:<4d} {ours_cut:4d}/{grid[1]:<4d} "
              f"{ours_slivers:4d}/{grid[2]:<4d} {grid[3]:8d} {min(times):6.2f}"
              f"   parts x{ours_parts / grid[0]:.2f}, cuts x{ours_cut / max(grid[1], 1):.2f}")


if __name__ == "__main__":
    main()
