"""Thermoshrinkable connectors, their slots in the tiles, and the layer band they print in.

**The band.** One connector per retained linkage: a strip of ``connector_width_mm`` from the
centroid of tile f to the centroid of tile g, ``connector_thickness_mm`` thick, at mid-thickness.
Its bottom ``z0`` is the tile-layer boundary (``first_layer_height_mm + k * tile_layer_height_mm``)
nearest to ``(t - c) / 2``, so that the band starts and ends on coarse layer boundaries: with the
defaults t = 2.4, c = 0.48 = 2 x 0.24 = 8 x 0.06 the band is z 0.96-1.44 mm, and 4 fine 0.06 mm
connector layers print for every 0.24 mm tile layer, both stacks meeting at 0.96, 1.20 and 1.44.

**The slots.** Inside the tiles, the strip runs in a slot that leaves ``slot_clearance_mm`` (s) on
both sides and above and below it, so the strip shrinks freely; only the ``anchor_length_mm`` next
to each centroid is embedded in the tile (the anchor: the tile has a pocket exactly the strip's
shape there, so the two touch and fuse while printing). The slot's z-extent ``[z0 - s, z1 + s]`` is
rounded outward to coarse layer boundaries so every tile layer is either solid or holed over its
whole height: with the defaults the slot is z 0.48-1.92 (0.48 mm of clearance below and above).

**What prints over what.** Layers 0-0.48 are solid tile (the slot floor). From 0.48 the tile
layers have a notch-shaped hole where the slot is. The connector's first fine layer (z 0.96) is a
bridge from anchor to anchor, over the slot floor and the gap between the tiles; its concentric
lines run along the strip, that is along the span, and are held at both ends by the anchors. The
tile layer starting at the slot ceiling (1.92) bridges across the slot's width (w + 2 s, 2.9 mm
with the defaults), between solid tile on both sides.

Example
-------
>>> band = connector_band(resolve_profile("x1-pla").process)
>>> band.connector_mm, band.slot_mm
((0.96, 1.44), (0.48, 1.92))
>>> layout = load_layout("layout.json")
>>> link_faces, _, retained = layout.linkage_arrays()
>>> conns = connector_geometry(layout.tile_array().mean(axis=1), link_faces[retained], width_mm=2.2,
...                            anchor_length_mm=1.5, clearance_mm=0.36)
>>> conns.strips.shape                    # (K, 4, 2) mm, counter-clockwise, one per retained linkage
(315, 4, 2)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from freeshell_fab.crosssection import cross_section
from freeshell_fab.errors import PlateError

_EPS = 1e-9
#: Shortest anchor (mm): centroids closer than 4 x this cannot carry a connector.
MIN_ANCHOR_MM = 0.5


@dataclass(frozen=True)
class LayerBand:
    """Heights above the bed (mm): the connector band ``(z0, z1)`` and the slot ``(z0', z1')``."""

    connector_mm: tuple[float, float]
    slot_mm: tuple[float, float]


@dataclass(frozen=True)
class ConnectorGeometry:
    """Connector strips in bed coordinates (mm).

    ``axes`` (K,2,2): the two tile centroids each strip joins (its pull direction); ``faces`` (K,2):
    those tiles; ``strips`` (K,4,2): the full strip rectangles; ``free`` (K,4,2): the strips less
    their anchors; ``slots`` (K,4,2): the free parts widened by the clearance on both sides. All
    rectangles are counter-clockwise. ``anchors_mm`` (K,): each strip's anchor length at both ends,
    ``anchor_length_mm`` or a quarter of the strip when that is shorter.
    """

    faces: np.ndarray
    axes: np.ndarray
    strips: np.ndarray
    free: np.ndarray
    slots: np.ndarray
    width_mm: float
    anchors_mm: np.ndarray
    clearance_mm: float

    @property
    def lengths_mm(self) -> np.ndarray:
        """Centroid-to-centroid length of each strip, (K,) mm."""
        return np.linalg.norm(self.axes[:, 1] - self.axes[:, 0], axis=1)


def layer_grid(z_mm: float, first_layer_mm: float, layer_mm: float, up: bool) -> float:
    """The tile-layer boundary (0, or first + k * layer, mm) at or below/above ``z_mm``.

    Example: ``layer_grid(0.6, 0.24, 0.24, up=False)`` is 0.48."""
    if z_mm < first_layer_mm - _EPS:
        return first_layer_mm if up and z_mm > _EPS else 0.0
    k = (z_mm - first_layer_mm) / layer_mm
    k = math.ceil(k - 1e-6) if up else math.floor(k + 1e-6)
    return first_layer_mm + k * layer_mm


def connector_band(process) -> LayerBand:
    """The connector band and slot heights (mm above the bed) for a ProcessProfile.

    Raises PlateError when the tile is too thin to hold the slot with a solid layer above and
    below it. Example: ``connector_band(profile.process).connector_mm`` is (0.96, 1.44) by default."""
    t = process.tile_thickness_mm
    c = process.connector_thickness_mm
    h = process.tile_layer_height_mm
    first = process.first_layer_height_mm
    s = process.slot_clearance_mm
    k = max(round(((t - c) / 2.0 - first) / h), 0)
    z0 = round(first + k * h, 6)
    z1 = round(z0 + c, 6)
    floor = layer_grid(z0 - s, first, h, up=False)
    ceiling = layer_grid(z1 + s, first, h, up=True)
    if floor < first - _EPS or ceiling > t - h + _EPS:
        need = 2 * (s + h) + c + first
        raise PlateError(
            f"process.tile_thickness_mm {t:g} is too thin for a {c:g} mm connector in a slot with "
            f"{s:g} mm clearance and a solid layer above and below it (needs about {need:.2f} mm)"
        )
    return LayerBand(connector_mm=(z0, z1), slot_mm=(round(floor, 6), round(ceiling, 6)))


def rectangles(start: np.ndarray, end: np.ndarray, half_width: float | np.ndarray) -> np.ndarray:
    """Counter-clockwise rectangles (K,4,2) around the segments ``start``-``end`` (K,2), mm.

    Example: ``rectangles(np.zeros((1, 2)), np.array([[10.0, 0]]), 1.1)`` is a 10 x 2.2 box."""
    axis = end - start
    axis = axis / np.linalg.norm(axis, axis=1, keepdims=True)
    side = np.stack([-axis[:, 1], axis[:, 0]], axis=1) * np.reshape(half_width, (-1, 1))
    return np.stack([start - side, end - side, end + side, start + side], axis=1)


def connector_geometry(
    centroids: np.ndarray,
    faces: np.ndarray,
    width_mm: float,
    anchor_length_mm: float,
    clearance_mm: float,
) -> ConnectorGeometry:
    """Strips, free parts and slots of the connectors joining tiles ``faces`` (K,2).

    ``centroids`` (m,2): flat tile centroids in bed coordinates, mm. Each anchor is
    ``anchor_length_mm`` long, or a quarter of its strip when that is shorter. Raises PlateError
    when two centroids are closer than ``4 * MIN_ANCHOR_MM``. Example: see the module docstring."""
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 2)
    a, b = centroids[faces[:, 0]], centroids[faces[:, 1]]
    length = np.linalg.norm(b - a, axis=1)
    # short connectors (small or thin tiles) keep at least half their length free
    anchors = np.minimum(anchor_length_mm, length / 4.0)
    short = anchors < MIN_ANCHOR_MM
    if np.any(short):
        i = int(np.argmax(short))
        raise PlateError(
            f"tiles {faces[i, 0]} and {faces[i, 1]}: their centroids are {length[i]:.2f} mm apart, too close "
            f"for a connector with {MIN_ANCHOR_MM:g} mm anchors; remesh to a longer edge (--edge)"
        )
    axis = (b - a) / length[:, None]
    free_a, free_b = a + anchors[:, None] * axis, b - anchors[:, None] * axis
    half = width_mm / 2.0
    return ConnectorGeometry(
        faces=faces,
        axes=np.stack([a, b], axis=1),
        strips=rectangles(a, b, half),
        free=rectangles(free_a, free_b, half),
        slots=rectangles(free_a, free_b, half + clearance_mm),
        width_mm=float(width_mm),
        anchors_mm=anchors,
        clearance_mm=float(clearance_mm),
    )


def polygons_section(polygons: np.ndarray):
    """The union of polygons (K,n,2) mm as one ``manifold3d.CrossSection`` (counter-clockwise input)."""
    return cross_section(list(polygons), "positive")


def extrude_between(section, z_low: float, z_high: float):
    """A cross-section extruded from ``z_low`` to ``z_high`` (mm), as a ``manifold3d.Manifold``."""
    import manifold3d

    return manifold3d.Manifold.extrude(section, z_high - z_low).translate((0.0, 0.0, z_low))
