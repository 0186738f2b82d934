"""The layer plan: coarse tile layers and fine connector layers, merged by print height.

Tiles print at the coarse ``process.tile_layer_height_mm`` (the first layer at
``first_layer_height_mm``), connectors at the fine ``connector_layer_height_mm`` (0.06 mm) inside the
connector band. The two stacks share their heights at every coarse boundary of the band, so in the
band a coarse tile layer prints after every k fine connector layers, and below and above the band
only tile layers print.

Example
-------
>>> plan = plan_layers(2.4, (0.96, 1.44), tile_mm=0.24, fine_mm=0.06, first_mm=0.24)
>>> [(round(l.z_mm, 2), l.kind) for l in plan[4:9]]
[(1.02, 'connector'), (1.08, 'connector'), (1.14, 'connector'), (1.2, 'connector'), (1.2, 'tile')]
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from freeshell_fab.errors import SliceError

LayerKind = Literal["tile", "connector"]


@dataclass(frozen=True)
class PlannedLayer:
    """One layer to print: ``kind``, its top ``z_mm`` (the nozzle height) and ``height_mm`` (mm)."""

    kind: LayerKind
    z_mm: float
    height_mm: float

    @property
    def mid_mm(self) -> float:
        """The slicing height (mm): mid-layer, never exactly at a solid's top or bottom face."""
        return self.z_mm - self.height_mm / 2.0


def _split(z0: float, z1: float, step: float) -> np.ndarray:
    """Tops (mm) of near-equal layers of about ``step`` mm filling [z0, z1]."""
    count = max(1, int(round((z1 - z0) / step)))
    return z0 + (z1 - z0) * np.arange(1, count + 1) / count


def plan_layers(
    thickness_mm: float, band_mm: tuple[float, float], tile_mm: float, fine_mm: float, first_mm: float
) -> list[PlannedLayer]:
    """The merged layer plan of a plate ``thickness_mm`` thick with its connector band ``band_mm``
    (z_bottom, z_top), tile layers ``tile_mm``, connector layers ``fine_mm`` and a first layer
    ``first_mm`` (all mm). Returns the layers in print order (by top height; at equal height the
    fine connector layer prints before the coarse tile layer).

    Raises SliceError when the band does not fit in the plate or the first layer does not fit under it.

    >>> len(plan_layers(2.4, (0.96, 1.44), 0.24, 0.06, 0.24))
    18
    """
    z_bottom, z_top = band_mm
    if not 0.0 < z_bottom < z_top < thickness_mm:
        raise SliceError(
            f"connector band {z_bottom:g}-{z_top:g} mm is not inside the plate thickness 0-{thickness_mm:g} mm"
        )
    if first_mm > z_bottom + 1e-9:
        raise SliceError(
            f"process.first_layer_height_mm {first_mm:g} is thicker than the plate under the connector band ({z_bottom:g} mm)"
        )
    tile_tops = [np.array([first_mm])]
    if z_bottom - first_mm > 1e-6:
        tile_tops.append(_split(first_mm, z_bottom, tile_mm))
    tile_tops += [_split(z_bottom, z_top, tile_mm), _split(z_top, thickness_mm, tile_mm)]
    tops = np.concatenate(tile_tops)
    bottoms = np.concatenate([[0.0], tops[:-1]])
    layers = [PlannedLayer("tile", float(t), float(t - b)) for t, b in zip(tops, bottoms)]
    fine_tops = _split(z_bottom, z_top, fine_mm)
    fine_height = (z_top - z_bottom) / len(fine_tops)
    layers += [PlannedLayer("connector", float(t), fine_height) for t in fine_tops]
    # connectors (kind "connector" sorts first) print before the tile layer ending at the same height
    return sorted(layers, key=lambda layer: (round(layer.z_mm, 6), layer.kind != "connector"))
