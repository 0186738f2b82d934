"""Plate build time for the paper's four models, against a naive build measured in the same run.

For each model (``freeshell_fab.examples``, remeshed to the paper's face count and flattened), it
times ``build_plate`` (best of 3) and a naive build of the same solids: one boolean per tile and
cut (each tile's hull minus each of its slots, pockets and notches, plus its tabs), unioned one
tile at a time, the way a per-object CAD script does it. It prints both times and their ratio,
and the plate's checks (built with ``strict=False`` so a layout with overlapping tiles is
reported, not refused). A 250-tile developable strip is timed too (the issue's < 2 s target).

Run: ``.venv/bin/python bench/plate.py``
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import manifold3d  # noqa: E402

from freeshell_fab.examples import PAPER_FACES, make_example  # noqa: E402
from freeshell_fab.flatten import flatten  # noqa: E402
from freeshell_fab.layout import Layout, Linkage, TargetMesh  # noqa: E402
from freeshell_fab.mesh import remesh  # noqa: E402
from freeshell_fab.plate import build_plate  # noqa: E402
from freeshell_fab.plate.connectors import extrude_between, polygons_section  # noqa: E402
from freeshell_fab.profiles import resolve_profile  # noqa: E402


def naive_build(plate) -> float:
    """Rebuild ``plate.tiles`` tile by tile with one boolean per cut; returns its volume (mm^3)."""
    geom, conns, locks, band = plate.geometry, plate.connector_geometry, plate.interlocks, plate.band
    slots = [extrude_between(polygons_section(s[None]), *band.slot_mm) for s in conns.slots]
    strips = [extrude_between(polygons_section(s[None]), *band.connector_mm) for s in conns.strips]
    tabs = [extrude_between(polygons_section(t[None]), *locks.tab_mm) for t in locks.tabs]
    notches = [extrude_between(polygons_section(n[None]), *z) for n, z in zip(locks.notches, locks.notch_mm)]
    result = manifold3d.Manifold()
    for f, corners in enumerate(geom.flat_vertices):
        tile = manifold3d.Manifold.hull_points(corners)
        for k in np.flatnonzero(locks.faces[locks.tab_of, 0] == f):
            tile = tile + tabs[k]
        for k in np.flatnonzero((conns.faces == f).any(axis=1)):
            tile = tile - slots[k] - strips[k]
        for k in np.flatnonzero(locks.faces[locks.notch_of, 1] == f):
            tile = tile - notches[k]
        result = result + tile
    return result.volume()


def strip_layout(nu: int = 25, nv: int = 5, radius: float = 40.0) -> Layout:
    """A 2 nu nv-tile faceted cylinder strip, unrolled exactly and spread by 30%."""
    theta = np.linspace(0.0, np.radians(120.0), nu + 1)
    z = np.linspace(0.0, 60.0, nv + 1)
    T, Z = np.meshgrid(theta, z, indexing="ij")
    V = np.stack([radius * np.cos(T), radius * np.sin(T), Z], axis=-1).reshape(-1, 3)
    chord = 2 * radius * np.sin((theta[1] - theta[0]) / 2)
    U = np.stack([np.arange(nu + 1)[:, None].repeat(nv + 1, 1) * chord, Z], axis=-1).reshape(-1, 2)
    idx = np.arange((nu + 1) * (nv + 1)).reshape(nu + 1, nv + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    tiles = U[F]
    tiles = tiles + 0.3 * tiles.mean(axis=1)[:, None]
    import trimesh

    mesh = trimesh.Trimesh(V, F, process=False)
    links = [
        Linkage(faces=tuple(int(x) for x in fg), vertices=tuple(int(x) for x in ij), retained=k % 10 != 0)
        for k, (fg, ij) in enumerate(zip(mesh.face_adjacency, mesh.face_adjacency_edges))
    ]
    return Layout(target=TargetMesh(vertices=V.tolist(), faces=F.tolist()), tiles=tiles.tolist(), linkages=links)


def best_of(n: int, run):
    times, result = [], None
    for _ in range(n):
        start = time.perf_counter()
        result = run()
        times.append(time.perf_counter() - start)
    return min(times), result


def main() -> None:
    profile = resolve_profile("x1-pla")
    cases = []
    for name, faces in PAPER_FACES.items():
        V, F = make_example(name)
        V, F = remesh(V, F, faces=faces)
        cases.append((name, flatten(V, F, shrink_rate=profile.shrink_rate())))
    cases.append(("strip-250", strip_layout()))
    print(f"{'model':<12}{'tiles':>6}{'conn':>6}{'locks':>6}{'build s':>9}{'naive s':>9}{'ratio':>7}"
          f"{'tile mm3':>10}{'conn mm3':>10}{'overlap':>9}{'clear':>8}{'fold mm':>9}")
    for name, layout in cases:
        seconds, plate = best_of(3, lambda layout=layout: build_plate(layout, profile, strict=False))
        naive_seconds, naive_volume = best_of(1, lambda plate=plate: naive_build(plate))
        m = plate.metrics
        assert abs(naive_volume - m.tile_volume_mm3) < 1e-3 * m.tile_volume_mm3, (naive_volume, m.tile_volume_mm3)
        print(f"{name:<12}{m.tiles:>6}{m.connectors:>6}{m.interlocks:>6}{seconds:>9.3f}{naive_seconds:>9.3f}"
              f"{naive_seconds / seconds:>7.1f}{m.tile_volume_mm3:>10.0f}{m.connector_volume_mm3:>10.0f}"
              f"{m.flat_overlap_mm3:>9.2g}{m.clearance_violation_mm3:>8.2g}{m.folded_face_error_mm:>9.2g}")


if __name__ == "__main__":
    main()
