"""Typed printer, material and process profiles (pydantic v2).

Units are in the field names: ``_mm``, ``_mm_s`` (mm/s), ``_mm_s2`` (mm/s^2), ``_c`` (degrees C),
``_g_cm3``. Profiles are loaded from TOML files in ``profiles/`` (see :mod:`.loader`); a resolved
:class:`Profile` combines one printer, one material and one process.

Example
-------
>>> profile = resolve_profile("x1-pla")
>>> profile.process.connector_layer_height_mm
0.06
>>> profile.shrink_rate()          # material's rate at the bath temperature, less the margin
0.14
"""

from __future__ import annotations

import string
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from freeshell_fab.errors import ProfileError

#: Fine connector layers are the unit every other layer height must be a multiple of.
FINE_LAYER_MM = 0.06
#: Scatter of one connector's shrink rate (standard deviation) when a material has none measured:
#: repeated 20 mm test strips of one PLA reel at one bath temperature typically differ by this much.
DEFAULT_SHRINK_SPREAD = 0.01
#: Standard deviation (mm) of a printed edge's XY position when a printer profile gives none: a
#: well-tuned desktop FDM printer holds +-0.1 mm (two standard deviations).
DEFAULT_XY_TOLERANCE_MM = 0.05
#: Largest shrink spread a profile may give: beyond it the rate itself is not a measurement.
MAX_SHRINK_SPREAD = 0.2

#: The ``{placeholders}`` a start/end G-code template may use (str.format syntax, format specs allowed).
GCODE_PLACEHOLDERS = (
    "nozzle_temp_c",
    "bed_temp_c",
    "first_layer_nozzle_temp_c",
    "first_layer_bed_temp_c",
    "print_min_x",
    "print_min_y",
    "print_max_x",
    "print_max_y",
    "print_size_x",
    "print_size_y",
    "filament_diameter_mm",
    "max_z_mm",
)


def template_placeholders(template: str) -> list[str]:
    """The placeholder names used in a G-code template, in order (raises ValueError on bad braces).

    >>> template_placeholders("M104 S{nozzle_temp_c:.0f}\\nG28")
    ['nozzle_temp_c']
    """
    return [field for _, field, _, _ in string.Formatter().parse(template) if field is not None]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


def _template_moves_outside(template: str, bed_x: float, bed_y: float, max_z: float, circular: bool) -> str | None:
    """Why an absolute G0/G1 move of a template leaves the build volume, or None. A rectangular bed
    spans 0..bed_x, 0..bed_y; a circular one (diameter bed_x) is centred on the origin; z 0..max_z
    (all mm). Relative (G91) moves and placeholder values are not checked."""
    if circular:
        limits = {"X": (-bed_x / 2, bed_x / 2), "Y": (-bed_x / 2, bed_x / 2), "Z": (0.0, max_z)}
    else:
        limits = {"X": (0.0, bed_x), "Y": (0.0, bed_y), "Z": (0.0, max_z)}
    absolute = True
    for number, line in enumerate(template.strip("\n").splitlines(), start=1):
        words = line.split(";")[0].split()
        if not words:
            continue
        command = words[0].upper()
        if command in ("G90", "G91"):
            absolute = command == "G90"
        elif command in ("G0", "G1") and absolute:
            for word in words[1:]:
                axis, value = word[:1].upper(), word[1:]
                if axis not in limits:
                    continue
                try:
                    coordinate = float(value)
                except ValueError:  # a {placeholder}
                    continue
                lo, hi = limits[axis]
                if not lo <= coordinate <= hi:
                    return (
                        f"line {number} '{line.split(';')[0].strip()}': {axis}{value} is outside the printer "
                        f"(allowed {axis} {lo:g}-{hi:g} mm)"
                    )
    return None


class PrinterProfile(_Strict):
    """A printer: bed, kinematics limits, extrusion conventions, G-code templates, serial link.

    ``start_gcode`` / ``end_gcode`` are templates with ``{placeholders}``: ``nozzle_temp_c``,
    ``bed_temp_c``, ``first_layer_nozzle_temp_c``, ``first_layer_bed_temp_c``, ``print_min_x``,
    ``print_min_y``, ``print_max_x``, ``print_max_y`` (mm, the area printed, for bed levelling),
    ``print_size_x``, ``print_size_y`` (mm, max - min), ``filament_diameter_mm``, ``max_z_mm``.
    Fill them with :meth:`render_gcode`, which derives the sizes, the first-layer temperatures (when
    not given) and the printer's own values; an unknown placeholder is refused when the profile loads.
    """

    name: str
    description: str = ""
    flavor: Literal["marlin", "bambu"]
    bed_x_mm: float = Field(gt=0, le=2000)
    bed_y_mm: float = Field(gt=0, le=2000)
    max_z_mm: float = Field(gt=0, le=2000)
    bed_shape: Literal["rectangular", "circular"] = "rectangular"
    bed_margin_mm: float = Field(default=3.0, ge=0, le=50, description="keep every path this far inside the bed")
    nozzle_diameter_mm: float = Field(default=0.4, ge=0.1, le=1.2)
    filament_diameter_mm: float = Field(default=1.75, ge=1.0, le=3.0)
    max_print_speed_mm_s: float = Field(default=200, gt=0, le=1000)
    travel_speed_mm_s: float = Field(default=200, gt=0, le=1000)
    max_accel_mm_s2: float = Field(default=3000, gt=0, le=50000)
    # the firmware's own limits (Marlin's M205 J, M203, M201, M204 R; defaults are Marlin 2's):
    # the print-time estimate plans with them, and so does the Klipper check of the G-code
    junction_deviation_mm: float = Field(
        default=0.013, gt=0, le=0.5, description="how far a corner's path may cut it (M205 J): sets the speed through corners"
    )
    max_z_speed_mm_s: float = Field(default=5, gt=0, le=500, description="Z feed limit (M203 Z)")
    max_z_accel_mm_s2: float = Field(default=100, gt=0, le=50000, description="Z acceleration limit (M201 Z)")
    max_e_speed_mm_s: float = Field(default=25, gt=0, le=500, description="extruder feed limit (M203 E): retractions run at most this fast")
    retract_accel_mm_s2: float = Field(default=3000, gt=0, le=50000, description="acceleration of extruder-only moves (M204 R)")
    relative_e: bool = False
    retract_length_mm: float = Field(default=0.8, ge=0, le=10)
    retract_speed_mm_s: float = Field(default=35, gt=0, le=200)
    retract_min_travel_mm: float = Field(default=2.0, ge=0, le=100)
    z_hop_mm: float = Field(default=0.2, ge=0, le=5)
    start_gcode: str
    end_gcode: str
    can_stream: bool = True
    baud_rate: int = Field(default=115200, gt=0)
    bambu_model_id: str | None = Field(default=None, description="printer_model_id in slice_info.config")
    xy_tolerance_mm: float = Field(
        default=DEFAULT_XY_TOLERANCE_MM, ge=0, le=1, description="standard deviation of a printed edge's XY position"
    )

    @field_validator("start_gcode", "end_gcode")
    @classmethod
    def _known_placeholders(cls, template: str) -> str:
        try:
            used = template_placeholders(template)
        except ValueError as error:  # an unmatched brace
            raise ValueError(f"bad template braces ({error}); write a literal brace as {{{{ or }}}}") from None
        unknown = [name for name in used if name not in GCODE_PLACEHOLDERS]
        if unknown:
            raise ValueError(
                f"unknown placeholder {{{unknown[0]}}}; allowed placeholders: " + ", ".join(GCODE_PLACEHOLDERS)
            )
        return template

    @model_validator(mode="after")
    def _templates_fit_printer(self) -> "PrinterProfile":
        # Mode the job itself runs in: the writer emits E values in relative_e's convention, so the
        # start code must leave the extruder in that mode.
        for field in ("start_gcode", "end_gcode"):
            problem = _template_moves_outside(
                getattr(self, field), self.bed_x_mm, self.bed_y_mm, self.max_z_mm, self.bed_shape == "circular"
            )
            if problem:
                raise ValueError(f"{field} {problem}")
        modes = [w for line in self.start_gcode.splitlines() for w in line.split(";")[0].split()[:1] if w in ("M82", "M83")]
        if modes and (modes[-1] == "M83") != self.relative_e:
            raise ValueError(
                f"start_gcode leaves the extruder in {modes[-1]} ({'relative' if modes[-1] == 'M83' else 'absolute'} E) "
                f"but relative_e = {str(self.relative_e).lower()}; end start_gcode with {'M83' if self.relative_e else 'M82'}"
            )
        return self

    def render_gcode(self, template: str, values: dict[str, float]) -> str:
        """Fill a start/end template (``self.start_gcode`` or ``self.end_gcode``) with ``values``
        (temperatures in degrees C, print area in mm). ``print_size_x/y`` are derived from the
        print area, ``first_layer_*`` default to the plain temperatures, ``filament_diameter_mm``
        and ``max_z_mm`` come from this printer. Raises ProfileError naming a missing placeholder.

        >>> from freeshell_fab.profiles import load_printer
        >>> printer = load_printer("mk4")
        >>> printer.render_gcode(printer.start_gcode, {"nozzle_temp_c": 220, "bed_temp_c": 60,
        ...     "print_min_x": 20, "print_min_y": 30, "print_max_x": 200, "print_max_y": 180}).splitlines()[0]
        'M17 ; enable steppers'
        """
        full = {"filament_diameter_mm": self.filament_diameter_mm, "max_z_mm": self.max_z_mm, **values}
        if "print_min_x" in full and "print_max_x" in full:
            full.setdefault("print_size_x", full["print_max_x"] - full["print_min_x"])
        if "print_min_y" in full and "print_max_y" in full:
            full.setdefault("print_size_y", full["print_max_y"] - full["print_min_y"])
        for plain in ("nozzle_temp_c", "bed_temp_c"):
            if plain in full:
                full.setdefault(f"first_layer_{plain}", full[plain])
        missing = [name for name in template_placeholders(template) if name not in full]
        if missing:
            raise ProfileError(f"printer '{self.name}': no value for G-code placeholder {{{missing[0]}}}")
        return template.format(**full)


class MaterialProfile(_Strict):
    """A filament: temperatures, density and its measured connector shrink rate.

    ``shrink_rate`` maps bath temperature (degrees C) to the shrink rate (0..1) of 0.06 mm,
    100 mm/s connector layers, as measured by the paper's Table 2 protocol (20 mm sheets).
    Between measured temperatures it is interpolated linearly; outside them it is refused.
    """

    name: str
    vendor: str
    description: str = ""
    nozzle_temp_c: float = Field(ge=150, le=320)
    nozzle_temp_range_c: tuple[float, float] = (190.0, 230.0)
    first_layer_nozzle_temp_c: float | None = Field(default=None, ge=150, le=320)
    bed_temp_c: float = Field(ge=0, le=130)
    first_layer_bed_temp_c: float | None = Field(default=None, ge=0, le=130)
    bed_temp_range_c: tuple[float, float] = (0.0, 80.0)
    density_g_cm3: float = Field(default=1.24, gt=0.5, le=3.0)
    fan_speed_percent: float = Field(default=100, ge=0, le=100)
    shrink_rate: dict[float, float] = Field(min_length=1)
    shrink_spread: dict[float, float] = Field(
        default_factory=dict, description="bath temperature (C) -> standard deviation of one connector's shrink rate"
    )

    @field_validator("shrink_rate")
    @classmethod
    def _rates_in_range(cls, rates: dict[float, float]) -> dict[float, float]:
        for temp, rate in rates.items():
            if not 0.0 <= rate < 1.0:
                raise ValueError(f"shrink rate at {temp:g} C is {rate:g}; allowed range is 0 <= rate < 1")
            if not 0.0 < temp < 100.0:
                raise ValueError(f"bath temperature {temp:g} C is outside 0-100 C (water)")
        return dict(sorted(rates.items()))

    @field_validator("shrink_spread")
    @classmethod
    def _spreads_in_range(cls, spreads: dict[float, float]) -> dict[float, float]:
        for temp, spread in spreads.items():
            if not 0.0 <= spread < MAX_SHRINK_SPREAD:
                raise ValueError(
                    f"shrink spread at {temp:g} C is {spread:g}; allowed range is 0 <= spread < {MAX_SHRINK_SPREAD:g} "
                    "(a standard deviation of the shrink rate)"
                )
            if not 0.0 < temp < 100.0:
                raise ValueError(f"bath temperature {temp:g} C is outside 0-100 C (water)")
        return dict(sorted(spreads.items()))

    @model_validator(mode="after")
    def _temperatures_in_range(self) -> "MaterialProfile":
        lo, hi = self.nozzle_temp_range_c
        if not lo <= self.nozzle_temp_c <= hi:
            raise ValueError(f"nozzle_temp_c {self.nozzle_temp_c:g} is outside nozzle_temp_range_c [{lo:g}, {hi:g}]")
        lo, hi = self.bed_temp_range_c
        if not lo <= self.bed_temp_c <= hi:
            raise ValueError(f"bed_temp_c {self.bed_temp_c:g} is outside bed_temp_range_c [{lo:g}, {hi:g}]")
        return self

    def shrink_rate_at(self, temperature_c: float) -> float:
        """Shrink rate at a bath temperature (degrees C), interpolated; refuses to extrapolate."""
        temps = list(self.shrink_rate)
        if not temps[0] <= temperature_c <= temps[-1]:
            measured = ", ".join(f"{t:g}" for t in temps)
            raise ProfileError(
                f"material '{self.name}': no shrink rate measured at {temperature_c:g} C "
                f"(measured at {measured} C); choose a bath temperature in that range or record a "
                f"measurement with 'freeshell-fab calibrate record'"
            )
        return self.shrink_rate_near(temperature_c)

    def shrink_rate_near(self, temperature_c: float) -> float:
        """Shrink rate at a bath temperature (degrees C) that may stray a little outside the measured
        range (a bath held to +-1 C): interpolated, held at the end values beyond the measurements."""
        return _interpolate(self.shrink_rate, temperature_c)

    def shrink_spread_at(self, temperature_c: float) -> float:
        """Standard deviation of one connector's shrink rate at a bath temperature (degrees C):
        the measured spreads interpolated (held at the end values beyond them), or
        DEFAULT_SHRINK_SPREAD when the material has none.

        >>> load_material("pla").shrink_spread_at(75)
        0.01
        """
        if not self.shrink_spread:
            return DEFAULT_SHRINK_SPREAD
        return _interpolate(self.shrink_spread, temperature_c)


def _interpolate(table: dict[float, float], temperature_c: float) -> float:
    """A temperature table (sorted by its validator) read at ``temperature_c``: linear between
    the entries, held at the end values beyond them."""
    return float(np.interp(temperature_c, list(table), list(table.values())))


class ProcessProfile(_Strict):
    """How the plate is built and printed: layer heights, speeds, geometry, heating.

    Layer plan: the connector band sits at mid-thickness; fine connector layers are
    ``connector_layer_height_mm`` (0.06 mm), tile layers ``tile_layer_height_mm`` (a multiple of it,
    0.24-0.3 mm), and the band thickness ``connector_thickness_mm`` a multiple of the tile layer, so
    both stacks end on the same heights.
    """

    connector_layer_height_mm: float = Field(default=FINE_LAYER_MM, ge=0.04, le=0.12)
    connector_speed_mm_s: float = Field(default=100, ge=20, le=500)
    tile_layer_height_mm: float = Field(default=0.24, ge=0.12, le=0.32)
    tile_speed_mm_s: float = Field(default=150, ge=20, le=1000)
    tile_perimeters: int = Field(default=2, ge=1, le=10)
    first_layer_height_mm: float = Field(default=0.24, ge=0.12, le=0.4)
    first_layer_speed_mm_s: float = Field(default=40, ge=5, le=300)
    line_width_mm: float = Field(default=0.45, ge=0.2, le=1.2)
    tile_thickness_mm: float = Field(default=2.4, ge=0.8, le=10)
    connector_width_mm: float = Field(default=2.2, ge=0.5, le=10)
    connector_thickness_mm: float = Field(default=0.48, ge=0.12, le=3)
    slot_clearance_mm: float = Field(default=0.36, ge=0.3, le=2)
    anchor_length_mm: float = Field(default=1.5, ge=0.5, le=10, description="connector length fused to the tile at its centroid")
    bath_temperature_c: float = Field(default=75, gt=0, lt=100, description="the coolest bath the layout is designed to close in")
    heat_temperature_c: float | None = Field(
        default=None, gt=0, lt=100,
        description="the bath to heat the plate in; unset: the hottest the material's rates are measured for, less bath_tolerance_c",
    )
    bath_tolerance_c: float = Field(default=1.0, ge=0, le=10, description="the bath stays within +- this of its temperature")
    shrink_safety_margin: float = Field(default=0.0, ge=0, lt=0.5, description="subtracted from the material's rate")
    edge_length_mm: float = Field(default=12.0, ge=3, le=60, description="remeshing target edge length")
    cutting_rate: float = Field(default=0.1, ge=0, le=1)

    @model_validator(mode="after")
    def _layers_stack(self) -> "ProcessProfile":
        def multiple(a: float, b: float) -> bool:
            k = round(a / b)
            return k >= 1 and abs(a - k * b) < 1e-6

        def multiples(unit: float, lo: float, hi: float) -> str:
            ks = range(max(1, int(np.ceil(lo / unit - 1e-9))), int(np.floor(hi / unit + 1e-9)) + 1)
            return ", ".join(f"{k * unit:g}" for k in ks[:8]) + (", ..." if len(ks) > 8 else "")

        if not multiple(self.tile_layer_height_mm, self.connector_layer_height_mm):
            raise ValueError(
                f"tile_layer_height_mm {self.tile_layer_height_mm:g} must be a multiple of "
                f"connector_layer_height_mm {self.connector_layer_height_mm:g} so the layers stack "
                f"(allowed {multiples(self.connector_layer_height_mm, 0.12, 0.32)})"
            )
        if not multiple(self.connector_thickness_mm, self.tile_layer_height_mm):
            raise ValueError(
                f"connector_thickness_mm {self.connector_thickness_mm:g} must be a multiple of "
                f"tile_layer_height_mm {self.tile_layer_height_mm:g} so the layers stack "
                f"(allowed {multiples(self.tile_layer_height_mm, 0.12, 3.0)})"
            )
        if self.connector_thickness_mm + 2 * self.tile_layer_height_mm > self.tile_thickness_mm + 1e-9:
            raise ValueError(
                f"connector_thickness_mm {self.connector_thickness_mm:g} leaves no tile layer above and "
                f"below it inside tile_thickness_mm {self.tile_thickness_mm:g}"
            )
        return self


class Profile(_Strict):
    """A resolved preset: one printer, one material, one process, and where each value came from.

    ``sources`` maps a dotted field name (``process.tile_layer_height_mm``) to its origin
    (a file path, ``--set``, ``--temperature``, or ``default``).
    """

    name: str
    printer: PrinterProfile
    material: MaterialProfile
    process: ProcessProfile
    sources: dict[str, str] = Field(default_factory=dict)

    def heat_temperature_c(self) -> float:
        """The bath to heat the printed plate in (degrees C): ``process.heat_temperature_c`` where set,
        else the hottest bath whose whole tolerance band (+- ``bath_tolerance_c``) lies within the
        material's measured rates, and never below ``process.bath_temperature_c``. The layout is
        designed for the rate at ``bath_temperature_c`` (the paper's 75 C, "the lower limit to
        enhance robustness"); a hotter bath shrinks every connector more, which a connector that
        already closes does not mind (its tiles touch and stop), so the extra shrink is margin.

        >>> resolve_profile("x1-pla").heat_temperature_c()      # PLA is measured at 70, 75, 80 C
        79.0
        """
        process = self.process
        if process.heat_temperature_c is not None:
            return process.heat_temperature_c
        hottest = max(self.material.shrink_rate) - process.bath_tolerance_c
        return float(max(hottest, process.bath_temperature_c))

    def heated_at(self, temperature_c: float) -> "Profile":
        """This profile with ``process.heat_temperature_c`` set to ``temperature_c`` (degrees C).

        >>> resolve_profile("x1-pla").heated_at(75).heat_temperature_c()
        75.0
        """
        process = self.process.model_copy(update={"heat_temperature_c": float(temperature_c)})
        return self.model_copy(update={"process": process})

    def shrink_rate(self, temperature_c: float | None = None) -> float:
        """The shrink rate the layout may use: the material's rate at the bath temperature
        (``process.bath_temperature_c`` unless given), less ``process.shrink_safety_margin``."""
        temp = self.process.bath_temperature_c if temperature_c is None else temperature_c
        return self.material.shrink_rate_at(temp) - self.process.shrink_safety_margin
