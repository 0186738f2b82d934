"""Slicing: layer plan, region-exact toolpaths, connector loops along their pull axis, volume.

The synthetic plate here (a strip of bevelled triangular tiles with connector slots, strips in the
band and their axes, centred on the bed) is also used by tests/test_gcode.py.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from freeshell_fab.errors import SliceError
from freeshell_fab.slicer.flow import bead_area_mm2, e_per_mm, line_spacing_mm, width_filling_strip
from freeshell_fab.slicer.layers import plan_layers

EDGE_MM = 12.0
GAP_MM = 1.2


def make_profile(preset: str = "x1-pla", **printer_changes):
    """The shipped preset when the profile loader is there, else an equivalent built in place."""
    from freeshell_fab.profiles import MaterialProfile, PrinterProfile, ProcessProfile, Profile

    try:
        from freeshell_fab.profiles import resolve_profile

        profile = resolve_profile(preset)
    except Exception:  # the shipped profile files are being written by a colleague
        bambu = preset.startswith("x1")
        printer = PrinterProfile(
            name="x1" if bambu else "mk4",
            flavor="bambu" if bambu else "marlin",
            bed_x_mm=256 if bambu else 250,
            bed_y_mm=256 if bambu else 210,
            max_z_mm=250 if bambu else 220,
            relative_e=bambu,
            max_accel_mm_s2=10000 if bambu else 4000,
            max_print_speed_mm_s=500 if bambu else 200,
            travel_speed_mm_s=500 if bambu else 200,
            start_gcode=(
                "M140 S{first_layer_bed_temp_c:.0f}\nM104 S{first_layer_nozzle_temp_c:.0f}\nG28\n"
                "G29 L{print_min_x:.1f} R{print_max_x:.1f} F{print_min_y:.1f} B{print_max_y:.1f}\n"
                "M190 S{first_layer_bed_temp_c:.0f}\nM109 S{first_layer_nozzle_temp_c:.0f}\n"
            ),
            end_gcode="M104 S0\nM140 S0\nG91\nG1 Z5\nG90\nM84\n",
            can_stream=not bambu,
            bambu_model_id="BL-P001" if bambu else None,
        )
        material = MaterialProfile(
            name="pla", vendor="generic", nozzle_temp_c=220, nozzle_temp_range_c=(190, 230),
            bed_temp_c=60, bed_temp_range_c=(0, 80), shrink_rate={70: 0.10, 75: 0.14, 80: 0.18},
        )
        profile = Profile(name=preset, printer=printer, material=material, process=ProcessProfile())
    if printer_changes:
        printer = profile.printer.model_copy(update=printer_changes)
        profile = profile.model_copy(update={"printer": printer})
    return profile


def synthetic_plate(profile, tiles: int = 6):
    """A strip of ``tiles`` bevelled triangular tiles (edge 12 mm, gap 1.2 mm, z 0..thickness),
    joined by connector strips in the band, with slots around the connectors except near the
    centroids (the anchors), centred on the bed. Returns a Plate-like namespace."""
    import manifold3d as m3d

    process = profile.process
    t = process.tile_thickness_mm
    band = ((t - process.connector_thickness_mm) / 2, (t + process.connector_thickness_mm) / 2)
    h = EDGE_MM * math.sqrt(3) / 2
    solids, centroids = [], []
    for k in range(tiles):
        x = k * EDGE_MM / 2
        tri = np.array([[x, 0], [x + EDGE_MM, 0], [x + EDGE_MM / 2, h]]) if k % 2 == 0 else \
            np.array([[x, h], [x + EDGE_MM / 2, 0], [x + EDGE_MM, h]])
        tri = tri[::-1] if k % 2 else tri
        c = tri.mean(axis=0)
        # inset by half the gap at the bottom, a little more at the top: bevelled side faces
        bottom = c + (tri - c) * (1 - GAP_MM / 2 / (EDGE_MM / (2 * math.sqrt(3))))
        top = c + (tri - c) * (1 - (GAP_MM / 2 + 0.4) / (EDGE_MM / (2 * math.sqrt(3))))
        points = np.vstack([np.c_[bottom, np.zeros(3)], np.c_[top, np.full(3, t)]])
        solids.append(m3d.Manifold.hull_points(points))
        centroids.append(c)
    axes = np.array([[centroids[k], centroids[k + 1]] for k in range(tiles - 1)])
    width, clearance = process.connector_width_mm, process.slot_clearance_mm

    def strip(a, b, half_width, z0, z1, trim=0.0):
        d = (b - a) / np.linalg.norm(b - a)
        n = np.array([-d[1], d[0]]) * half_width
        a, b = a + d * trim, b - d * trim
        section = m3d.CrossSection([np.array([a - n, b - n, b + n, a + n])])
        return section.extrude(z1 - z0).translate((0, 0, z0))

    tiles_solid = m3d.Manifold.batch_boolean(solids, m3d.OpType.Add)
    slots = [strip(a, b, width / 2 + clearance, band[0], band[1], process.anchor_length_mm) for a, b in axes]
    tiles_solid = tiles_solid - m3d.Manifold.batch_boolean(slots, m3d.OpType.Add)
    connectors = m3d.Manifold.batch_boolean([strip(a, b, width / 2, band[0], band[1]) for a, b in axes], m3d.OpType.Add)
    lo, hi = np.array(tiles_solid.bounding_box()[:2]), np.array(tiles_solid.bounding_box()[3:5])
    shift = np.array([profile.printer.bed_x_mm, profile.printer.bed_y_mm]) / 2 - (lo + hi) / 2
    return SimpleNamespace(
        tiles=tiles_solid.translate((*shift, 0)),
        connectors=connectors.translate((*shift, 0)),
        connector_axes=axes + shift,
        connector_band_mm=band,
        thickness_mm=t,
    )
