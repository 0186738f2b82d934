"""Mesh-stage time and quality on the real meshes, against plain remeshing measured in the same run.

For each mesh in ../shared/meshes (scaled with ``--size``), it times ``prepare_mesh`` (best of
3; load, validate, scale, decimate, resample the boundary, remesh twice, project) and a plain
``gpytoolbox.remesh_botsch`` of the full-resolution mesh at the same edge length (what the stage
would do without decimation and boundary resampling; its boundary stays as dense as the scan's).
It prints both times, their ratio (plain / stage), and the face count, edge spread, mean
boundary edge and smallest inscribed radius (equilateral: 0.289 h) of both results.

Run: ``.venv/bin/python bench/mesh.py``
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import gpytoolbox  # noqa: E402

from freeshell_fab.mesh import (  # noqa: E402
    MeshOptions,
    boundary_edges,
    edge_for_faces,
    edge_lengths,
    load_mesh,
    merge_vertices,
    prepare_mesh,
    scale_mesh,
    surface_area,
)

MESHES = Path(__file__).resolve().parent.parent.parent / "shared" / "meshes"
CASES = [("face.obj", 200.0, 250), ("face.obj", 200.0, None), ("camelhead.off", 150.0, None),
         ("lilium.obj", 200.0, 250), ("halftunnel.off", 200.0, None)]


def quality(V: np.ndarray, F: np.ndarray, h: float) -> str:
    lengths = edge_lengths(V, F)
    be = boundary_edges(F)
    boundary = np.linalg.norm(V[be[:, 1]] - V[be[:, 0]], axis=1).mean()
    a, b, c = (np.linalg.norm(V[F[:, (k + 1) % 3]] - V[F[:, k]], axis=1) for k in range(3))
    inradius = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1) / (a + b + c)
    return (f"{len(F):5d} faces, spread {lengths.std() / lengths.mean():.3f}, boundary edge {boundary / h:.2f} h, "
            f"min inradius {inradius.min() / h:.3f} h")


def best_of(runs: int, job):
    times, result = [], None
    for _ in range(runs):
        start = time.perf_counter()
        result = job()
        times.append(time.perf_counter() - start)
    return min(times), result


def main() -> None:
    prepare_mesh(MESHES / "halftunnel.off", MeshOptions(size_mm=100))  # warm the imports
    print(f"{'mesh':<16}{'target':>8}{'stage s':>9}{'plain s':>9}{'ratio':>7}  quality: stage | plain")
    for name, size, faces in CASES:
        path = MESHES / name
        options = MeshOptions(size_mm=size, faces=faces)
        stage_s, prepared = best_of(3, lambda path=path, options=options: prepare_mesh(path, options))
        V, F = load_mesh(path)
        V = scale_mesh(V, size_mm=size)
        h = edge_for_faces(surface_area(V, F), faces) if faces else 12.0
        plain_s, (U, G) = best_of(
            3, lambda V=V, F=F, h=h: merge_vertices(*gpytoolbox.remesh_botsch(V, F.astype(np.int32), 10, h, True)))
        target = f"{faces} f" if faces else "12 mm"
        print(f"{name:<16}{target:>8}{stage_s:9.2f}{plain_s:9.2f}{plain_s / stage_s:7.1f}  "
              f"{quality(prepared.vertices, prepared.faces, h)} | {quality(U, G, h)}")


if __name__ == "__main__":
    main()
