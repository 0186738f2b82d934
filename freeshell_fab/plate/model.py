"""The plate stage's result: the printable solids, the analytic data behind them, and the checks.

Example
-------
>>> plate = build_plate(load_layout("layout.json"), resolve_profile("x1-pla"))
>>> round(plate.metrics.tile_volume_mm3, -2), plate.connector_band_mm
(40700.0, (0.96, 1.44))
>>> round(plate.tile_section(1.2).area(), -1)       # exact layer outline for the slicer, mm^2
13770.0
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict

from freeshell_fab.plate.connectors import ConnectorGeometry, LayerBand, polygons_section
from freeshell_fab.plate.interlocks import Interlocks
from freeshell_fab.plate.tiles import TileGeometry


class PlateMetrics(BaseModel):
    """What was built and what was checked (mm, mm^3, degrees, seconds).

    ``max_bevel_deg``: the largest lean of a side face from vertical (half a dihedral angle);
    ``flat_overlap_mm3``: volume shared by tiles in the flat plate (0 when none intersect);
    ``clearance_violation_mm3``: tile volume within ``slot_clearance_mm`` of a connector outside
    its anchors (0 when the connectors are free); ``min_flat_gap_mm``: the narrowest gap between
    the flat tiles of a retained linkage (at their top or bottom face); ``narrow_gaps``: retained
    linkages narrower than ``NARROW_GAP_MM`` there (they may fuse while printing); ``folded_face_error_mm``: largest distance from
    a tile's side-face corner to its neighbour's matching side-face edge lines once folded;
    ``folded_penetration_mm``: deepest a tile reaches through a neighbour's side plane once folded
    (0: neighbours cannot interpenetrate); ``folded_overlap_mm3``: volume shared by all folded tiles,
    including slivers where tiles meeting only at a vertex cross; ``valid``: every solid is a manifold.
    """

    model_config = ConfigDict(extra="forbid")
    tiles: int
    connectors: int
    interlocks: int
    interlocks_shortened: int
    interlocks_skipped: int
    tile_volume_mm3: float
    connector_volume_mm3: float
    bbox_mm: list[float]
    size_mm: list[float]
    bed_mm: list[float]
    fits_bed: bool
    rotation_deg: float
    thickness_mm: float
    connector_band_mm: list[float]
    slot_mm: list[float]
    max_bevel_deg: float
    congruence_error_mm: float
    flat_overlap_mm3: float
    clearance_violation_mm3: float
    min_flat_gap_mm: float
    narrow_gaps: int
    folded_face_error_mm: float
    folded_penetration_mm: float
    folded_overlap_mm3: float
    valid: bool
    seconds: float


@dataclass
class Plate:
    """The flat plate in printer bed coordinates (mm), z in [0, thickness_mm].

    ``tiles``: all tiles with slots, anchor pockets, tabs and notches (``manifold3d.Manifold``);
    ``connectors``: all connector strips; ``connector_axes`` (K,2,2): xy of the two tile centroids
    each connector joins (its pull direction); ``connector_band_mm``: (z_bottom, z_top);
    ``geometry``: the analytic tiles (bed coordinates; see :class:`TileGeometry`);
    ``connector_geometry``, ``interlocks``, ``band``: the analytic connectors, interlocks and
    layer heights they were built from; ``metrics``: :class:`PlateMetrics`; ``index``: the plate's
    number (1..) and ``parts``: the parts of a split layout on it (1-based; empty for one piece).
    """

    tiles: Any
    connectors: Any
    connector_axes: np.ndarray
    connector_band_mm: tuple[float, float]
    thickness_mm: float
    metrics: PlateMetrics
    geometry: TileGeometry
    connector_geometry: ConnectorGeometry
    interlocks: Interlocks
    band: LayerBand
    index: int = 1
    parts: tuple[int, ...] = ()

    def tile_section(self, z_mm: float):
        """The exact tile outline at height ``z_mm`` (mm above the bed), a ``manifold3d.CrossSection``.

        Built analytically (triangles with bevelled edges, plus tabs, less slots, pockets and
        notches at that height): equal to slicing ``tiles`` there.
        Example: ``plate.tile_section(0.12).area()`` is the first layer's tile area in mm^2."""
        import manifold3d

        parts = [polygons_section(_ccw(self.geometry.section_triangles(z_mm)))]
        locks = self.interlocks
        if locks.tabs and locks.tab_mm[0] <= z_mm <= locks.tab_mm[1]:
            parts.append(polygons_section(np.array(locks.tabs)))
        section = manifold3d.CrossSection.batch_boolean(parts, manifold3d.OpType.Add)
        cuts = []
        conns = self.connector_geometry
        if len(conns.faces) and self.band.slot_mm[0] <= z_mm <= self.band.slot_mm[1]:
            cuts.append(polygons_section(conns.slots))
        if len(conns.faces) and self.band.connector_mm[0] <= z_mm <= self.band.connector_mm[1]:
            cuts.append(polygons_section(conns.strips))
        notches = [p for p, (lo, hi) in zip(locks.notches, locks.notch_mm) if lo <= z_mm <= hi]
        if notches:
            cuts.append(polygons_section(np.array(notches)))
        return manifold3d.CrossSection.batch_boolean([section, *cuts], manifold3d.OpType.Subtract) if cuts else section

    def connector_section(self):
        """The connectors' outline (the same at every height of the band), a ``CrossSection``."""
        return polygons_section(self.connector_geometry.strips)


def _ccw(triangles: np.ndarray) -> np.ndarray:
    d1, d2 = triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]
    clockwise = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0] < 0
    return np.where(clockwise[:, None, None], triangles[:, ::-1], triangles)
