"""Printer, material and process profiles: typed models and the TOML files in ``profiles/``.

Example
-------
>>> from freeshell_fab.profiles import resolve_profile
>>> profile = resolve_profile("x1-pla", overrides=["process.tile_layer_height_mm=0.3"])
>>> profile.printer.bed_x_mm, profile.shrink_rate()
(256.0, 0.14)
"""

from freeshell_fab.profiles.loader import list_profiles, load_material, load_printer, resolve_profile
from freeshell_fab.profiles.models import (
    FINE_LAYER_MM,
    MaterialProfile,
    PrinterProfile,
    ProcessProfile,
    Profile,
)

__all__ = [
    "FINE_LAYER_MM",
    "MaterialProfile",
    "PrinterProfile",
    "ProcessProfile",
    "Profile",
    "list_profiles",
    "load_material",
    "load_printer",
    "resolve_profile",
]
