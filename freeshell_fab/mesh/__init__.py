"""Mesh intake: load, validate, scale and uniformly remesh the target shell (units: mm).

The first pipeline stage. :func:`prepare_mesh` turns a mesh file into a :class:`PreparedMesh`: one
open, manifold, connected triangle mesh in mm whose edges are about the printable tile size
(the paper's models have 12-14 mm edges). Every problem with the input is a one-line
:class:`~freeshell_fab.errors.MeshError` naming the file and what is wrong.

:mod:`~freeshell_fab.mesh.intake` loads, validates, measures, scales and saves meshes;
:mod:`~freeshell_fab.mesh.remeshing` remeshes them uniformly (gpytoolbox's Botsch-Kobbelt
``remesh_botsch`` with the boundary resampled onto the input boundary).

Example
-------
>>> prepared = prepare_mesh("mask.obj", MeshOptions(size_mm=200, faces=250))
>>> prepared.stats.faces, prepared.stats.boundary_loops    # the mask's rim and two eyes
(248, 3)
>>> save_mesh("mask-250.obj", prepared.vertices, prepared.faces)
"""

from __future__ import annotations

import os

from freeshell_fab.mesh.intake import (
    DEFAULT_EDGE_MM,
    FORMATS,
    MeshOptions,
    MeshStats,
    PreparedMesh,
    boundary_edges,
    boundary_loops,
    boundary_segments,
    check_mesh,
    distance_to_polylines,
    edge_lengths,
    load_mesh,
    merge_vertices,
    mesh_stats,
    save_mesh,
    scale_mesh,
    surface_area,
)
from freeshell_fab.mesh.remeshing import edge_for_faces, remesh
from freeshell_fab.progress import ProgressCallback, no_progress

__all__ = [
    "DEFAULT_EDGE_MM", "FORMATS", "MeshOptions", "MeshStats", "PreparedMesh", "boundary_edges", "boundary_loops",
    "boundary_segments", "check_mesh", "distance_to_polylines", "edge_for_faces", "edge_lengths", "load_mesh",
    "merge_vertices", "mesh_stats", "prepare_mesh", "remesh", "save_mesh", "scale_mesh", "surface_area",
]


def prepare_mesh(path: str | os.PathLike, options: MeshOptions | None = None,
                 progress: ProgressCallback | None = None) -> PreparedMesh:
    """Load, validate, scale and (unless ``options.remesh`` is False) remesh a mesh file.

    Returns a :class:`PreparedMesh` in mm with its :class:`MeshStats`. Raises MeshError with a
    one-line message naming ``path`` for every unusable input.

    >>> prepared = prepare_mesh("mask.obj", MeshOptions(size_mm=200, faces=250))
    >>> prepared.stats.boundary_loops
    3
    """
    options = options or MeshOptions()
    report = progress or no_progress
    name = str(path)
    V, F = load_mesh(path)
    check_mesh(V, F, name)
    V = scale_mesh(V, options.size_mm, options.scale)
    # The first report comes after every validation (remesh checks its target first), so a bad
    # input fails before any progress is drawn.
    if options.remesh:
        V, F = remesh(V, F, options.edge_mm, options.faces, name=name,
                      progress=lambda fraction, message: report(0.1 + 0.9 * fraction, message))
    report(1.0, f"{len(F)} faces")
    return PreparedMesh(vertices=V, faces=F, source=name, stats=mesh_stats(V, F))

