"""The flattening stage's result: ``layout.json`` (format ``freeshell-layout/1``, units mm).

``target`` is the remeshed, scaled mesh that was flattened; ``tiles[f][k]`` is the 2D position of
corner k of ``target.faces[f]``; there is one linkage per interior edge (i, j) shared by faces f, g,
``retained`` when a connector joins the two tiles, cut otherwise (the tiles get an interlock).
A layout too large for the printer's bed carries a ``split`` (:class:`Split`): the tiles of each
part, and the cut linkages that join one part to another (``joins``, numbered in the order to
snap the parts together after heating). A layout without ``split`` is one piece.

Example
-------
>>> layout = load_layout("layout.json")
>>> layout.tile_array().shape          # (faces, 3, 2), mm
(241, 3, 2)
>>> save_layout(layout, "copy.json")
"""

from __future__ import annotations

import json
import os
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from freeshell_fab.errors import LayoutError
from freeshell_fab.fileio import write_text_atomic

LAYOUT_FORMAT = "freeshell-layout/1"


class TargetMesh(BaseModel):
    """The 3D target (mm): vertices (n, 3) and faces (m, 3) as nested lists."""

    model_config = ConfigDict(extra="forbid")
    vertices: list[tuple[float, float, float]] = Field(min_length=3)
    faces: list[tuple[int, int, int]] = Field(min_length=1)


class Linkage(BaseModel):
    """Adjacent faces ``faces = [f, g]`` sharing the edge ``vertices = [i, j]``."""

    model_config = ConfigDict(extra="forbid")
    faces: tuple[int, int]
    vertices: tuple[int, int]
    retained: bool = True


class PartJoin(BaseModel):
    """A cut linkage between two parts: ``number`` (1..) is printed on both its tiles, ``linkage``
    is its index in ``Layout.linkages``, ``parts`` the two parts it joins (1-based)."""

    model_config = ConfigDict(extra="forbid")
    number: int = Field(ge=1)
    linkage: int = Field(ge=0)
    parts: tuple[int, int]


class SnapStep(BaseModel):
    """One step of the assembly: snap ``part`` (1-based) onto the assembled parts ``onto`` at the
    joins numbered ``joins``."""

    model_config = ConfigDict(extra="forbid")
    part: int = Field(ge=1)
    onto: list[int] = Field(min_length=1)
    joins: list[int] = Field(min_length=1)


class Split(BaseModel):
    """The layout split into parts that each fit ``area_mm`` (width, depth; mm, turned as needed).

    ``parts[p]``: the tile ids of part p + 1, each one connected piece; every tile in exactly one
    part; parts are numbered in the order they are assembled. ``joins``: every linkage between two
    parts, cut, numbered in snap order (1, 2, ...). ``snap_order``: the steps after heating: part 2
    onto part 1, part 3 onto the ones it joins, ..."""

    model_config = ConfigDict(extra="forbid")
    area_mm: tuple[float, float]
    parts: list[list[int]] = Field(min_length=2)
    joins: list[PartJoin] = Field(min_length=1)
    snap_order: list[SnapStep] = Field(min_length=1)


class Layout(BaseModel):
    """A flattened layout: target mesh, 2D tile corners, linkages, parameters and metrics, and
    (when it was split to fit the printer) its parts."""

    model_config = ConfigDict(extra="forbid")
    format: Literal["freeshell-layout/1"] = LAYOUT_FORMAT
    units: Literal["mm"] = "mm"
    target: TargetMesh
    tiles: list[tuple[tuple[float, float], tuple[float, float], tuple[float, float]]]
    linkages: list[Linkage]
    params: dict[str, Any] = Field(default_factory=dict)
    metrics: dict[str, Any] = Field(default_factory=dict)
    split: Split | None = None

    @model_validator(mode="after")
    def _consistent(self) -> "Layout":
        n_vertices, n_faces = len(self.target.vertices), len(self.target.faces)
        if len(self.tiles) != n_faces:
            raise ValueError(f"tiles has {len(self.tiles)} entries but target has {n_faces} faces")
        faces = np.asarray(self.target.faces)
        if faces.min() < 0 or faces.max() >= n_vertices:
            raise ValueError(f"target.faces refers to vertices outside 0..{n_vertices - 1}")
        for index, link in enumerate(self.linkages):
            f, g = link.faces
            if not (0 <= f < n_faces and 0 <= g < n_faces) or f == g:
                raise ValueError(f"linkages[{index}].faces {list(link.faces)} is not a pair of distinct faces")
            shared = set(self.target.faces[f]) & set(self.target.faces[g])
            if set(link.vertices) != shared:
                raise ValueError(f"linkages[{index}].vertices {list(link.vertices)} is not the edge faces {f} and {g} share")
        if self.split is not None:
            _check_split(self.split, n_faces, self.linkages)
        return self

    def part_array(self) -> np.ndarray:
        """The part (0-based) of every tile, (m,) int64; all 0 for a layout in one piece."""
        part = np.zeros(len(self.tiles), dtype=np.int64)
        if self.split is not None:
            for index, tiles in enumerate(self.split.parts):
                part[tiles] = index
        return part

    # numpy views, for the stages that compute on the layout
    def vertex_array(self) -> np.ndarray:
        """Target vertices, (n, 3) float64, mm."""
        return np.asarray(self.target.vertices, dtype=float)

    def face_array(self) -> np.ndarray:
        """Target faces, (m, 3) int64."""
        return np.asarray(self.target.faces, dtype=np.int64)

    def tile_array(self) -> np.ndarray:
        """2D tile corners, (m, 3, 2) float64, mm."""
        return np.asarray(self.tiles, dtype=float).reshape(-1, 3, 2)

    def linkage_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(faces (L, 2) int64, edge vertices (L, 2) int64, retained (L,) bool)."""
        if not self.linkages:
            empty = np.zeros((0, 2), dtype=np.int64)
            return empty, empty.copy(), np.zeros(0, dtype=bool)
        faces = np.array([link.faces for link in self.linkages], dtype=np.int64)
        verts = np.array([link.vertices for link in self.linkages], dtype=np.int64)
        kept = np.array([link.retained for link in self.linkages], dtype=bool)
        return faces, verts, kept

    def linkage_shrink(self) -> np.ndarray:
        """The shrink each linkage's connector needs, 1 - |c_f - c_g|_3D / |c_f - c_g|_2D over the
        tile centroids: (L,) fractions, in ``linkages`` order."""
        link_faces, _, _ = self.linkage_arrays()
        c2 = self.tile_array().mean(axis=1)
        c3 = self.vertex_array()[self.face_array()].mean(axis=1)
        flat = np.linalg.norm(c2[link_faces[:, 0]] - c2[link_faces[:, 1]], axis=1)
        return 1.0 - np.linalg.norm(c3[link_faces[:, 0]] - c3[link_faces[:, 1]], axis=1) / np.maximum(flat, 1e-12)


def _check_split(split: Split, n_faces: int, linkages: list[Linkage]) -> None:
    """Every tile in exactly one part; joins are exactly the cut linkages between parts."""
    part = np.full(n_faces, -1, dtype=np.int64)
    for index, tiles in enumerate(split.parts):
        tiles = np.asarray(tiles, dtype=np.int64)
        if len(tiles) == 0 or tiles.min() < 0 or tiles.max() >= n_faces:
            raise ValueError(f"split.parts[{index}] is empty or names tiles outside 0..{n_faces - 1}")
        if np.any(part[tiles] >= 0) or len(np.unique(tiles)) != len(tiles):
            raise ValueError(f"split.parts[{index}] repeats a tile of another part")
        part[tiles] = index
    if np.any(part < 0):
        raise ValueError(f"split.parts leaves tile {int(np.argmax(part < 0))} in no part")
    between = [i for i, link in enumerate(linkages) if part[link.faces[0]] != part[link.faces[1]]]
    joined = sorted(join.linkage for join in split.joins)
    if joined != between:
        raise ValueError("split.joins must list every linkage between two parts once")
    for join in split.joins:
        link = linkages[join.linkage]
        if link.retained:
            raise ValueError(f"split.joins: linkage {join.linkage} joins two parts but is retained")
        if sorted(join.parts) != sorted(int(part[f]) + 1 for f in link.faces):
            raise ValueError(f"split.joins: linkage {join.linkage} does not join parts {list(join.parts)}")
    if sorted(j.number for j in split.joins) != list(range(1, len(split.joins) + 1)):
        raise ValueError("split.joins must be numbered 1, 2, ... once each")
    if sorted(k for step in split.snap_order for k in step.joins) != list(range(1, len(split.joins) + 1)):
        raise ValueError("split.snap_order must use every join once")


def load_layout(path: str | os.PathLike) -> Layout:
    """Read and validate ``layout.json``; a bad file raises LayoutError naming the file and field."""
    try:
        with open(path, encoding="utf-8") as handle:
            data = json.load(handle)
    except FileNotFoundError:
        raise LayoutError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as error:
        raise LayoutError(f"{path}: cannot read ({error})") from None
    except json.JSONDecodeError as error:
        raise LayoutError(f"{path}: not valid JSON (line {error.lineno}: {error.msg})") from None
    if not isinstance(data, dict) or data.get("format") != LAYOUT_FORMAT:
        found = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise LayoutError(f"{path}: field 'format' is {found!r}; expected {LAYOUT_FORMAT!r}")
    try:
        return Layout.model_validate(data)
    except ValidationError as error:
        first = error.errors()[0]
        where = ".".join(str(part) for part in first["loc"]) or "layout"
        raise LayoutError(f"{path}: field '{where}': {first['msg']}") from None


def save_layout(layout: Layout, path: str | os.PathLike) -> None:
    """Write ``layout`` as JSON, atomically (a layout in one piece has no ``split`` key)."""
    write_text_atomic(path, layout.model_dump_json(indent=1, exclude={"split"} if layout.split is None else None))
