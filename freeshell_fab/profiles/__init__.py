"""Printer, material and process profiles: typed models and the TOML files in ``profiles/``.

Example
-------
>>> from freeshell_fab.profiles import resolve_profile
>>> profile = resolve_profile("x1-pla", overrides=["process.tile_layer_height_mm=0.3", "process.connector_thickness_mm=0.6"])
>>> profile.printer.bed_x_mm, profile.shrink_rate()
(256.0, 0.14)
"""

from freeshell_fab.profiles.checks import check_material_shrink
from freeshell_fab.profiles.loader import (
    list_profiles,
    load_material,
    load_printer,
    load_process,
    profile_to_toml,
    read_preset,
    resolve_profile,
    save_material,
)
from freeshell_fab.profiles.models import (
    FINE_LAYER_MM,
    GCODE_PLACEHOLDERS,
    MaterialProfile,
    PrinterProfile,
    ProcessProfile,
    Profile,
)

__all__ = [
    "FINE_LAYER_MM",
    "GCODE_PLACEHOLDERS",
    "MaterialProfile",
    "PrinterProfile",
    "ProcessProfile",
    "Profile",
    "check_material_shrink",
    "list_profiles",
    "load_material",
    "load_printer",
    "load_process",
    "profile_to_toml",
    "read_preset",
    "resolve_profile",
    "save_material",
]
