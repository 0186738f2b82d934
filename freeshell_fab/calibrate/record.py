"""Recording calibration measurements into the user's profiles.

What the user measured after heating becomes a profile value the next run uses:

- ``shrink``: sheet lengths (mm) before and after heating at a bath temperature -> the material's
  shrink rate at that temperature, 1 - after / before (the mean over the sheets at it);
- ``gap-rate``: the gap a' (mm) left in each gap-rate unit (closed when 0), per bath temperature ->
  the material's mean shrink rate and its spread there: the pair that makes what closed and what
  stayed open most probable under the closing rule of the prediction (:func:`gap_rate_estimate`).
  The next job flattens for the rate and gives the linkages the margins the spread asks for;
- ``tile-speed``: tile edge lengths (mm) after heating -> the fastest setting (largest tile speed x
  layer height, mm^2/s) whose tiles kept their length, written as the preset's tile speed and layer.

Materials are written to ``<profiles dir>/materials/<name>.toml`` (a copy of the material the
user had, shipped or their own, with the new points), presets to ``<profiles dir>/presets/``; the
shipped files are never touched. The profiles dir is ``--profiles-dir``, else $FREESHELL_PROFILES,
else ``~/.config/freeshell-fab/profiles``.

Example
-------
>>> result = record_shrink("pla", [("75:20.0:17.1", parse_measurement("75:20.0:17.1", 3, "shrink"))], profiles_dir="me")
>>> result.values["shrink_rate"]
{75.0: 0.145}
>>> resolve_profile("x1-pla", profiles_dir="me").shrink_rate()
0.145
"""

from __future__ import annotations

import math
import os
from datetime import date
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ValidationError

from freeshell_fab.errors import ProfileError
from freeshell_fab.fileio import make_folder
from freeshell_fab.profiles import loader
from freeshell_fab.profiles.models import DEFAULT_SHRINK_SPREAD, MAX_SHRINK_SPREAD

#: The syntax of one ``-m`` measurement per test.
MEASUREMENT_SYNTAX = {
    "shrink": "TEMP:BEFORE:AFTER (bath C, sheet length before and after heating, mm)",
    "gap-rate": "RATE:GAP or TEMP:RATE:GAP (the unit's bath C, its gap rate, the gap a' left after heating, mm)",
    "tile-speed": "SPEED:LAYER:AFTER or SPEED:LAYER:BEFORE:AFTER (mm/s, mm, edge lengths in mm)",
}
#: Rates are stored to this many decimals (a caliper reads 0.01 mm on a 20 mm sheet: 0.0005).
_DECIMALS = 4


class RecordResult(BaseModel):
    """What ``calibrate record`` computed and wrote: the ``test``, the ``material``, the file
    ``written``, the computed ``values`` and one line per measurement in ``details``."""

    test: str
    material: str
    written: str
    values: dict[str, Any]
    details: list[str]


def user_profiles_dir(profiles_dir: str | os.PathLike | None = None) -> Path:
    """The directory user profiles are written to (created if missing): ``profiles_dir``, else
    $FREESHELL_PROFILES, else ``~/.config/freeshell-fab/profiles``.

    >>> user_profiles_dir("me/profiles").name
    'profiles'
    """
    chosen = profiles_dir or os.environ.get("FREESHELL_PROFILES") or loader.DEFAULT_USER_DIR
    return make_folder(Path(chosen).expanduser())


def parse_measurement(text: str, fields: int | tuple[int, ...], test: str) -> tuple[float, ...]:
    """One ``-m`` value: ``fields`` colon-separated numbers, each finite and not negative.

    Raises ProfileError naming the value on a non-number, a negative number or the wrong count.

    >>> parse_measurement("75:20:17.2", 3, "shrink")
    (75.0, 20.0, 17.2)
    """
    counts = (fields,) if isinstance(fields, int) else fields
    parts = text.split(":")
    if len(parts) not in counts:
        raise ProfileError(f"-m {text!r}: a {test} measurement is {MEASUREMENT_SYNTAX[test]}")
    values = []
    for part in parts:
        try:
            value = float(part)
        except ValueError:
            raise ProfileError(f"-m {text!r}: {part.strip()!r} is not a number ({MEASUREMENT_SYNTAX[test]})") from None
        if not math.isfinite(value):
            raise ProfileError(f"-m {text!r}: {part.strip()!r} is not a finite number")
        if value < 0:
            raise ProfileError(f"-m {text!r}: {part.strip()} is negative; lengths, rates and settings are >= 0")
        values.append(value)
    return tuple(values)


def _check_length_pair(text: str, before: float, after: float) -> float:
    """The shrink 1 - after / before of a length measured before and after heating (mm)."""
    if before <= 0:
        raise ProfileError(f"-m {text}: length before heating {before:g} mm must be positive")
    if after <= 0:
        raise ProfileError(f"-m {text}: length after heating {after:g} mm must be positive")
    if after > before:
        raise ProfileError(
            f"-m {text}: length after heating {after:g} mm is longer than before ({before:g} mm); "
            "heating only shrinks the part: check the values and their order (BEFORE then AFTER)"
        )
    return 1.0 - after / before


def _bath(temperature: float, text: str) -> float:
    if not 0.0 < temperature < 100.0:
        raise ProfileError(f"-m {text}: bath temperature {temperature:g} C is outside 0-100 C (water)")
    return temperature


def shrink_rates(measurements: list[tuple[str, tuple[float, ...]]]) -> tuple[dict[float, float], list[str]]:
    """Shrink rate per bath temperature from ``(text, (temp C, before mm, after mm))`` sheets:
    1 - after / before, the mean over the sheets at one temperature. Returns (rates, details).

    >>> shrink_rates([("75:20:17.2", (75.0, 20.0, 17.2))])[0]
    {75.0: 0.14}
    """
    by_temp: dict[float, list[float]] = {}
    details = []
    for text, (temp, before, after) in measurements:
        rate = _check_length_pair(text, before, after)
        if rate >= 1.0:
            raise ProfileError(f"-m {text}: shrink rate {rate:g} must be below 1")
        by_temp.setdefault(_bath(temp, text), []).append(rate)
        details.append(f"sheet at {temp:g} C: {before:g} -> {after:g} mm, shrink {rate:.4f}")
    rates = {t: round(float(np.mean(r)), _DECIMALS) for t, r in sorted(by_temp.items())}
    return rates, details


#: The closing rule's spread before any unit is seen: the default spread, within a factor of 2
#: (one standard deviation of its logarithm). Outcomes that overlap across rates widen it; outcomes
#: that part cleanly at one rate step leave it near this, as finely as the step can tell.
_PRIOR_SPREAD, _PRIOR_LOG_SD = DEFAULT_SHRINK_SPREAD, math.log(2.0)


def gap_rate_estimate(rows: list[tuple[float, bool]], connector_mm: np.ndarray, length_sd_mm: float) -> tuple[float, float]:
    """The material's mean shrink rate and its spread (a standard deviation) at one bath
    temperature from gap-rate units: ``rows`` (rate r, closed) per unit, each unit's connector
    length b (mm), the printed length's standard deviation (mm, both anchors: sqrt(2) x the
    printer's XY tolerance).

    A unit of gap rate r needs the shrink r; printed delta longer, r + delta (1 - r) / b. So it
    closes with probability Phi((rate - r) / sqrt(spread^2 + (length_sd (1 - r) / b)^2)), the rule
    the closing prediction uses (:mod:`~freeshell_fab.fidelity.tolerances`). The estimate is the
    most probable (rate, spread) given the outcomes, with the spread's prior of ``_PRIOR_SPREAD``
    within a factor of 2 (the rate has none). Needs at least one closed and one open unit.

    >>> rate, spread = gap_rate_estimate([(0.12, True), (0.14, True), (0.16, False), (0.18, False)], np.full(4, 7.9), 0.0707)
    >>> round(rate, 4), round(spread, 4)
    (0.15, 0.0084)
    """
    from scipy.optimize import minimize
    from scipy.special import log_ndtr

    rates = np.array([r for r, _ in rows])
    sign = np.where([closed for _, closed in rows], 1.0, -1.0)
    printed = (length_sd_mm * (1.0 - rates) / connector_mm) ** 2

    def cost(x: np.ndarray) -> float:
        rate, log_spread = x
        scale = np.sqrt(np.exp(2.0 * log_spread) + printed)
        prior = 0.5 * ((log_spread - math.log(_PRIOR_SPREAD)) / _PRIOR_LOG_SD) ** 2
        return prior - float(log_ndtr(sign * (rate - rates) / scale).sum())

    start = np.array([0.5 * (rates[sign > 0].max() + rates[sign < 0].min()), math.log(_PRIOR_SPREAD)])
    found = minimize(cost, start, method="Nelder-Mead", options={"xatol": 1e-7, "fatol": 1e-10})
    return float(found.x[0]), float(min(math.exp(found.x[1]), 0.999 * MAX_SHRINK_SPREAD))


def gap_rate_estimates(measurements: list[tuple[str, tuple[float, ...]]], temperature_c: float, connector_mm,
                       length_sd_mm: float, tolerance_mm: float = 0.0) -> tuple[dict[float, float], dict[float, float], list[str]]:
    """Rate and spread per bath temperature (:func:`gap_rate_estimate`) from ``(text, values)``
    units: ``(rate, a')`` heated at ``temperature_c``, or ``(temp, rate, a')``; a unit is closed
    when the gap a' left (mm) is at most ``tolerance_mm``. ``connector_mm(rate)`` gives a unit's
    connector length (mm). Returns (rates, spreads, details); raises ProfileError, naming the
    value, for a rate outside 0 < r < 0.5 and for a temperature whose units all closed or all
    stayed open (the rate then lies beyond the rates printed).

    >>> gap_rate_estimates([("0.12:0", (0.12, 0.0)), ("0.16:0.3", (0.16, 0.3))], 75.0, lambda r: 7.9, 0.0707)[:2]
    ({75.0: 0.1401}, {75.0: 0.0091})
    """
    by_temp: dict[float, list[tuple[float, bool]]] = {}
    details = []
    for text, values in measurements:
        temp, rate, gap = values if len(values) == 3 else (temperature_c, *values)
        _bath(temp, text)
        if not 0.0 < rate < 0.5:
            raise ProfileError(f"-m {text}: gap rate {rate:g} is outside 0 < r < 0.5 (r = gap / connector length)")
        closed = gap <= tolerance_mm
        by_temp.setdefault(temp, []).append((rate, closed))
        details.append(f"unit r = {rate:g} at {temp:g} C: a' = {gap:g} mm, {'closed' if closed else 'open'}")
    rates, spreads = {}, {}
    for temp, rows in sorted(by_temp.items()):
        closed = [r for r, ok in rows if ok]
        still = [r for r, ok in rows if not ok]
        if not closed:
            raise ProfileError(f"-m: no unit closed fully at {temp:g} C (the smallest rate {min(still):g} stayed open); "
                               "print units with smaller rates, e.g. --rates 0.04:0.12:0.02")
        if not still:
            raise ProfileError(f"-m: every unit closed at {temp:g} C (up to rate {max(closed):g}): the rate lies above the "
                               f"rates printed; print larger ones, e.g. --rates {max(closed):g}:{max(closed) + 0.1:g}:0.02")
        b = np.array([connector_mm(r) for r, _ in rows])
        rate, spread = gap_rate_estimate(rows, b, length_sd_mm)
        rates[temp], spreads[temp] = round(rate, _DECIMALS), round(spread, _DECIMALS)
        details.append(f"at {temp:g} C: rate {rate:.4f}, spread {spread:.4f} from {len(rows)} units "
                       f"({len(closed)} closed, {len(still)} open)")
    return rates, spreads, details


def _stable_candidates(profile, rows, tolerance: float) -> tuple[list[tuple[float, float, float, Any]], list[str]]:
    """(speed, layer, shrink, profile) for every measured tile setting the process can print and
    whose tiles kept their length within ``tolerance``; plus a detail line per tile."""
    from freeshell_fab.calibrate.units import with_process

    process = profile.process
    kept, details = [], []
    for text, speed, layer, before, after in rows:
        shrink = _check_length_pair(text, before, after)
        line = f"tile F{speed:g} H{layer:g}: {before:g} -> {after:g} mm, shrink {shrink:.4f}"
        if shrink > tolerance:
            details.append(line + " (shrinks)")
            continue
        # the connector band must stay a whole number of tile layers
        band = max(round(process.connector_thickness_mm / layer), 1) * layer
        try:
            candidate = with_process(profile, f"tile setting F{speed:g} H{layer:g}", tile_speed_mm_s=speed,
                                     tile_layer_height_mm=layer, connector_thickness_mm=round(band, 6))
        except ProfileError as error:
            details.append(line + f" (kept its length, but not usable: {error})")
            continue
        if speed > profile.printer.max_print_speed_mm_s:
            details.append(line + f" (above printer max_print_speed_mm_s {profile.printer.max_print_speed_mm_s:g})")
            continue
        details.append(line + " (kept its length)")
        kept.append((speed, layer, shrink, candidate))
    return kept, details


def record_shrink(material: str, measurements, profiles_dir=None) -> RecordResult:
    """Write the shrink rates of ``measurements`` (``(text, (temp, before, after))``) into the user's
    copy of ``material``; other temperatures keep their rates.

    >>> record_shrink("pla", [("75:20:17.2", (75.0, 20.0, 17.2))], "me").values["shrink_rate"]
    {75.0: 0.14}
    """
    rates, details = shrink_rates(measurements)
    path, saved = _update_material(material, rates, profiles_dir, "shrink sheets")
    return RecordResult(test="shrink", material=material, written=str(path),
                        values={"shrink_rate": rates, "material_shrink_rate": saved.shrink_rate}, details=details)


def record_gap_rate(profile, material: str, measurements, profiles_dir=None, tolerance_mm: float = 0.0) -> RecordResult:
    """Write the rate and spread that the gap-rate units ``measurements`` (``(text, (rate, a'))`` at
    the profile's bath temperature, or ``(text, (temp, rate, a'))``) show
    (:func:`gap_rate_estimates`) as the user's ``material`` ``shrink_rate`` and ``shrink_spread`` at
    those temperatures. The units are the profile's: tiles of ``process.edge_length_mm``, printed
    within the printer's ``xy_tolerance_mm``.

    >>> record_gap_rate(resolve_profile("x1-pla"), "pla", [("0.12:0", (0.12, 0.0)), ("0.16:0.2", (0.16, 0.2))], "me").values["shrink_rate"]
    {75.0: 0.1403}
    """
    from freeshell_fab.calibrate.units import gap_for_rate

    edge = profile.process.edge_length_mm
    rates, spreads, details = gap_rate_estimates(
        measurements, _bath(profile.process.bath_temperature_c, f"--temperature {profile.process.bath_temperature_c:g}"),
        lambda r: edge / math.sqrt(3.0) + gap_for_rate(edge, r), math.sqrt(2.0) * profile.printer.xy_tolerance_mm,
        tolerance_mm)
    path, saved = _update_material(material, rates, profiles_dir, "gap-rate units", spreads)
    return RecordResult(test="gap-rate", material=material, written=str(path),
                        values={"shrink_rate": rates, "shrink_spread": spreads, "material_shrink_rate": saved.shrink_rate,
                                "material_shrink_spread": saved.shrink_spread},
                        details=details)


def record_tile_speed(profile, material: str, measurements, edge_before_mm: float, profiles_dir=None,
                      tolerance: float = 0.005) -> RecordResult:
    """Write the fastest tile setting whose tiles did not shrink (more than ``tolerance``, a
    fraction of the edge) into the user's preset ``<printer>-<material>``: ``[process]``
    ``tile_speed_mm_s`` and ``tile_layer_height_mm`` (and the connector band rounded to whole tile
    layers). ``measurements``: ``(text, (speed, layer, after))`` or ``(text, (speed, layer, before,
    after))``, before defaulting to ``edge_before_mm``.

    >>> record_tile_speed(resolve_profile("x1-pla"), "pla", [("120:0.3:12", (120.0, 0.3, 12.0))], 12.0, "me").values["preset"]
    'x1-pla'
    """
    import tomli_w

    from freeshell_fab.fileio import write_text_atomic
    from freeshell_fab.profiles import read_preset, resolve_profile

    rows = []
    for text, values in measurements:
        speed, layer, *lengths = values
        before, after = (edge_before_mm, lengths[0]) if len(lengths) == 1 else lengths
        if not 5.0 <= speed <= 1000.0:
            raise ProfileError(f"-m {text}: tile speed {speed:g} mm/s is outside 5-1000 mm/s")
        rows.append((text, speed, layer, before, after))
    kept, details = _stable_candidates(profile, rows, tolerance)
    if not kept:
        raise ProfileError(
            f"-m: no measured tile setting kept its length within {tolerance:g} of its edge and suits the "
            f"process; print slower or thicker settings (calibrate tile-speed --speeds ...)"
        )
    speed, layer, shrink, best = max(kept, key=lambda k: (k[0] * k[1], k[0]))
    directory = user_profiles_dir(profiles_dir)
    spec = read_preset(profile.name, directory)
    name = f"{profile.printer.name}-{material}"
    tables = {section: dict(spec["overrides"].get(section, {})) for section in ("printer", "material", "process")}
    if spec["material"] != material:
        tables["material"] = {}  # the preset's material tweaks belong to its own material
    tables["process"].update(
        tile_speed_mm_s=speed, tile_layer_height_mm=layer,
        connector_thickness_mm=best.process.connector_thickness_mm,
    )
    preset: dict[str, Any] = {
        "description": f"{profile.printer.name} with {material}: tile speed and layer from calibrate tile-speed "
                       f"({date.today().isoformat()})",
    }
    for section, base in (("printer", profile.printer.name), ("material", material), ("process", spec["process"])):
        preset[section] = {"profile": base, **tables[section]} if tables[section] else base
    path = directory / "presets" / f"{name}.toml"
    write_text_atomic(path, tomli_w.dumps(preset))
    try:
        resolve_profile(name, profiles_dir=directory, check_temperature=False)
    except ProfileError:
        path.unlink()
        raise
    return RecordResult(
        test="tile-speed", material=material, written=str(path),
        values={"preset": name, "tile_speed_mm_s": speed, "tile_layer_height_mm": layer, "tile_shrink": round(shrink, _DECIMALS),
                "connector_thickness_mm": best.process.connector_thickness_mm},
        details=details,
    )


def _update_material(name: str, rates: dict[float, float], profiles_dir, source: str,
                     spreads: dict[float, float] | None = None) -> tuple[Path, Any]:
    """Copy the user's (else the shipped) material ``name`` with ``rates`` (temp C -> rate) merged
    into its shrink rates (and ``spreads`` into its shrink spreads), to
    ``<profiles dir>/materials/<name>.toml``. Returns (path, the material written)."""
    from freeshell_fab.profiles import MaterialProfile, load_material, save_material

    directory = user_profiles_dir(profiles_dir)
    base = load_material(name, directory)
    merged = {**base.shrink_rate, **rates}
    spread = {**base.shrink_spread, **(spreads or {})}
    stamp = f"calibrated {date.today().isoformat()} from {source}: " + ", ".join(
        f"{t:g} C = {r:g}" + (f" +- {spreads[t]:g}" if spreads and t in spreads else "") for t, r in rates.items())
    description = f"{base.description.split(' | calibrated')[0]} | {stamp}" if base.description else stamp
    try:
        material = MaterialProfile.model_validate({**base.model_dump(), "shrink_rate": merged, "shrink_spread": spread,
                                                   "description": description})
    except ValidationError as error:
        raise ProfileError(f"material '{name}': {error.errors(include_url=False)[0]['msg'].removeprefix('Value error, ')}") from None
    path = save_material(material, directory / "materials" / f"{name}.toml")
    return path, material
