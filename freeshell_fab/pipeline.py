"""The stages every command runs, in one place: mesh -> layout -> plates -> G-code.

``flatten``, ``plate``, ``slice`` and ``print`` (:func:`~freeshell_fab.job.run.run_job`) all call
these functions, so each stage command gets what the whole job gets: the profile's remeshing edge
(or the nearest edge whose tiles connectors can join), the split into parts when the layout does
not fit the bed, and one plate as the case N = 1 of several plates. Each stage returns a typed
result; the callers save it, report it and draw progress.

==========================  ================================  ==================
stage                       function                          result
==========================  ================================  ==================
mesh                        :func:`prepare_target`            :class:`Target`
flatten (or ``layout.json``)  :func:`source_layout`           ``Layout``
fit the bed, build plates   :func:`plate_layout`              :class:`PlateSet`
slice, write G-code         :func:`slice_plates`              [:class:`SlicedPlate`]
==========================  ================================  ==================

The module has no UI: progress goes through a :data:`~freeshell_fab.progress.ProgressCallback`
(or a :data:`~freeshell_fab.progress.ProgressFactory` for several stages).

Example
-------
>>> profile = resolve_profile("mk4-pla")
>>> target = prepare_target("mask.obj", MeshOptions(), profile)
>>> plates = plate_layout(flatten_mesh(target.prepared, profile), profile)
>>> [sliced.program.stats.lines > 0 for sliced in slice_plates(plates.plates, profile)]
[True]
"""

from __future__ import annotations

import dataclasses
import os
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

from freeshell_fab.progress import ProgressCallback, ProgressFactory, no_progress

if TYPE_CHECKING:
    from freeshell_fab.layout import Layout
    from freeshell_fab.mesh import MeshOptions, PreparedMesh
    from freeshell_fab.plate import Plate
    from freeshell_fab.profiles import Profile
    from freeshell_fab.slicer import GcodeProgram, Toolpaths

#: edge lengths tried, as factors of the profile's, nearest first
EDGE_FACTORS = (1.0, 11 / 12, 13 / 12, 10 / 12, 14 / 12, 9 / 12, 15 / 12)


# --- mesh ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Target:
    """The mesh stage's result: the ``prepared`` target (mm), the ``options`` it was remeshed
    with (``edge_mm`` the edge used) and, when the edge was the profile's to choose,
    ``groups_by_edge_mm``: the joinable tile groups at each edge length tried ({} otherwise)."""

    prepared: "PreparedMesh"
    options: "MeshOptions"
    groups_by_edge_mm: dict[str, int] = field(default_factory=dict)

    def metrics(self) -> dict[str, Any]:
        """The mesh's statistics, and the edge search when there was one (``job.json``'s mesh stage)."""
        metrics = self.prepared.stats.model_dump()
        if self.groups_by_edge_mm:
            metrics.update(edge_mm=self.options.edge_mm, joinable_groups_by_edge_mm=self.groups_by_edge_mm)
        return metrics


def target_options(options: "MeshOptions", profile: "Profile") -> "MeshOptions":
    """``options`` with the profile's remeshing edge (``process.edge_length_mm``, mm) when the user
    asked for neither an edge nor a face count, else ``options`` as they are."""
    if edge_is_profiles(options):
        return dataclasses.replace(options, edge_mm=profile.process.edge_length_mm)
    return options


def edge_is_profiles(options: "MeshOptions") -> bool:
    """Whether the remeshing edge is left to the profile (remeshing, no ``--edge``, no ``--faces``)."""
    return options.remesh and options.edge_mm is None and options.faces is None


def prepare_target(mesh_path: str | os.PathLike, options: "MeshOptions", profile: "Profile",
                   progress: ProgressCallback | None = None) -> Target:
    """Load, scale and remesh the target shell ``mesh_path`` (OBJ, STL, PLY, OFF, 3MF).

    When the edge is the profile's (:func:`edge_is_profiles`), the nearest of :data:`EDGE_FACTORS`
    x ``process.edge_length_mm`` whose folds connectors within the material's rate can join (one
    joinable group, see :func:`~freeshell_fab.flatten.targets.joinable_groups`); the profile's
    edge when none is joinable (the flatten's shrink check or the plate's overlap check then says
    why). On the example mask at PLA's 0.14 and 2.4 mm tiles 12 mm edges (349 faces) leave 4
    groups (a one-tile strip between an eye hole and the edge folds too sharply) and 11 mm (416
    faces) leave 1. Raises MeshError for a mesh that cannot be used.
    """
    from freeshell_fab.mesh import prepare_mesh

    report = progress or no_progress
    if not edge_is_profiles(options):
        return Target(prepare_mesh(mesh_path, options, progress=report), options)
    from freeshell_fab.flatten.targets import joinable_groups
    from freeshell_fab.flatten.tiles import build_tile_graph

    wanted = target_options(options, profile).edge_mm
    tried, first = {}, None
    for factor in EDGE_FACTORS:
        trial = dataclasses.replace(options, edge_mm=wanted * factor)
        prepared = prepare_mesh(mesh_path, trial, progress=report)
        groups = joinable_groups(build_tile_graph(prepared.vertices, prepared.faces), profile.shrink_rate(),
                                 profile.process.tile_thickness_mm)[0]
        tried[f"{trial.edge_mm:.1f}"] = groups
        first = first or (prepared, trial)
        if groups == 1:
            break
    else:
        prepared, trial = first
    if trial.edge_mm != wanted:
        report(1.0, f"{len(prepared.faces)} faces at {trial.edge_mm:.1f} mm edges ({wanted:g} mm left "
                    f"{tried[f'{wanted:.1f}']} tile groups no connector can join)")
    return Target(prepared, trial, tried)


# --- layout ----------------------------------------------------------------------------------


def is_layout_file(source: str | os.PathLike) -> bool:
    """Whether a stage command's input is a ``layout.json`` (else a mesh)."""
    return Path(source).suffix.lower() == ".json"


def source_layout(source: str | os.PathLike, options: "MeshOptions", profile: "Profile",
                  progress_factory: ProgressFactory | None = None,
                  target_path: str | os.PathLike | None = None, **flatten_options) -> "Layout":
    """The layout of a stage command's input: a ``layout.json`` loaded as it is, or a mesh prepared
    (:func:`prepare_target`, stage "Mesh") and flattened (stage "Flattening") with ``profile``.

    ``target_path``: also write the prepared target there (OBJ, mm). ``flatten_options`` go to
    :func:`~freeshell_fab.flatten.flatten_mesh` (``shrink_rate``, ``cutting_rate``,
    ``time_limit_s``). Raises LayoutError / MeshError (one line) for a missing or bad input.
    """
    from freeshell_fab.errors import LayoutError, MeshError

    if not Path(source).is_file():
        raise (LayoutError if is_layout_file(source) else MeshError)(f"{source}: no such file")
    if is_layout_file(source):
        from freeshell_fab.layout import load_layout

        return load_layout(source)
    from freeshell_fab.flatten import flatten_mesh

    factory = progress_factory or (lambda title: nullcontext(no_progress))
    with factory("Mesh") as report:
        target = prepare_target(source, options, profile, report)
        report(1.0, f"{target.prepared.stats.faces} faces")
    if target_path is not None:
        from freeshell_fab.mesh import save_mesh

        save_mesh(target_path, target.prepared.vertices, target.prepared.faces)
    with factory("Flattening") as report:
        return flatten_mesh(target.prepared, profile, progress=report, **flatten_options)


# --- plates ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class PlateSet:
    """The plate stage's result: the ``layout`` as fitted (split into parts when it did not fit
    the bed) and its ``plates`` in printing order (one for a layout in one piece)."""

    layout: "Layout"
    plates: list["Plate"]

    @property
    def parts(self) -> int:
        """How many parts the layout was cut into (1: one piece)."""
        return 1 if self.layout.split is None else len(self.layout.split.parts)

    @property
    def joins(self) -> int:
        """How many cut linkages join the parts after heating (0: one piece)."""
        return 0 if self.layout.split is None else len(self.layout.split.joins)

    def summary(self) -> dict[str, Any]:
        """One schema for any number of plates (``plate --json``): ``parts``, ``joins`` and per plate
        its number, its parts and its :class:`~freeshell_fab.plate.PlateMetrics`."""
        return {"parts": self.parts, "joins": self.joins,
                "plates": [{"plate": p.index, "parts": list(p.parts), **p.metrics.model_dump(mode="json")}
                           for p in self.plates]}


def plate_layout(layout: "Layout", profile: "Profile", max_plate_mm: tuple[float, float] | None = None,
                 progress: ProgressCallback | None = None, strict: bool = True,
                 on_split: Callable[["Layout"], None] | None = None) -> PlateSet:
    """Fit ``layout`` to the printer's bed (and to ``max_plate_mm``, width x depth mm), splitting it
    into parts when it is larger (:func:`~freeshell_fab.plate.split.fit_layout`), then build its
    plates (:func:`~freeshell_fab.plate.build_plates`).

    ``strict=False`` (``plate --force``) builds the layout as it is, on one plate, even when tiles
    overlap or it does not fit. ``on_split`` is called with a split layout before its plates are
    built (the job saves it first). Raises PlateError when a part fits no plate.
    """
    from freeshell_fab.plate import build_plates
    from freeshell_fab.plate.split import fit_layout

    report = progress or no_progress
    if strict:
        layout = fit_layout(layout, profile, max_plate_mm)
    if layout.split is not None:
        if on_split is not None:
            on_split(layout)
        report(0.05, f"split into {len(layout.split.parts)} parts ({len(layout.split.joins)} joins) to fit the bed")
    return PlateSet(layout, build_plates(layout, profile, progress=report, strict=strict))


# --- slicing ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class SlicedPlate:
    """One plate sliced: its ``plate``, ``toolpaths`` and G-code ``program``."""

    plate: "Plate"
    toolpaths: "Toolpaths"
    program: "GcodeProgram"

    def metrics(self) -> dict[str, Any]:
        """The program's statistics with the layer counts, the solid volume (mm^3) and the slicing time (s)."""
        layers = self.toolpaths.layers
        return {**self.program.stats.model_dump(mode="json"),
                "tile_layers": sum(layer.kind == "tile" for layer in layers),
                "connector_layers": sum(layer.kind == "connector" for layer in layers),
                "solid_volume_mm3": self.toolpaths.solid_volume_mm3,
                "slicing_seconds": self.toolpaths.seconds}


def slice_plates(plates: list["Plate"], profile: "Profile", progress: ProgressCallback | None = None) -> list[SlicedPlate]:
    """Slice every plate and write its G-code (:func:`~freeshell_fab.slicer.slice_plate`,
    :func:`~freeshell_fab.slicer.write_gcode`); ``progress`` runs once over all of them.
    Raises SliceError (a path off the bed, a temperature out of range, a bad template)."""
    from freeshell_fab.slicer import slice_plate, write_gcode

    report = progress or no_progress
    sliced = []
    for plate in plates:
        share = len(sliced) / len(plates)
        toolpaths = slice_plate(plate, profile, progress=lambda f, text="", share=share: report(share + f / len(plates), text))
        sliced.append(SlicedPlate(plate, toolpaths, write_gcode(toolpaths, profile)))
    return sliced
