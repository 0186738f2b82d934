"""Recording calibration measurements into the user's profiles.

What the user measured after heating becomes a profile value the next run uses:

- ``shrink``: sheet lengths (mm) before and after heating at a bath temperature -> the material's
  shrink rate at that temperature, 1 - after / before (the mean over the sheets at it);
- ``gap-rate``: the gap a' (mm) left in each gap-rate unit -> the largest rate r whose unit, and
  every unit of a smaller rate, closed fully (a' = 0): the gap rate the connectors are sure to close,
  which is what flattening may use as the shrink rate at that temperature;
- ``tile-speed``: tile edge lengths (mm) after heating -> the fastest setting (largest tile speed x
  layer height, mm^2/s) whose tiles kept their length, written as the preset's tile speed and layer.

Materials are written to ``<profiles dir>/materials/<name>.toml`` (a copy of the material the
user had, shipped or their own, with the new points), presets to ``<profiles dir>/presets/``; the
shipped files are never touched. The profiles dir is ``--profiles-dir``, else $FREESHELL_PROFILES,
else ``~/.config/freeshell-fab/profiles``.

Example
-------
>>> result = record_shrink("pla", [parse_measurement("75:20.0:17.1", 3, "shrink")], profiles_dir="me")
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

#: The syntax of one ``-m`` measurement per test.
MEASUREMENT_SYNTAX = {
    "shrink": "TEMP:BEFORE:AFTER (bath C, sheet length before and after heating, mm)",
    "gap-rate": "RATE:GAP (the unit's gap rate, the gap a' left after heating, mm)",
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


def closed_gap_rate(measurements: list[tuple[str, tuple[float, ...]]], tolerance_mm: float = 0.0) -> tuple[float, list[str]]:
    """The largest gap rate whose unit, and every unit of a smaller rate, closed fully (the gap a'
    left after heating at most ``tolerance_mm``), from ``(text, (rate, a' mm))`` units.

    Raises ProfileError when no unit closed (the message names the smallest rate and its a').

    >>> closed_gap_rate([("0.12:0", (0.12, 0.0)), ("0.14:0", (0.14, 0.0)), ("0.16:0.3", (0.16, 0.3))])[0]
    0.14
    """
    rows = []
    for text, (rate, gap) in measurements:
        if not 0.0 < rate < 0.5:
            raise ProfileError(f"-m {text}: gap rate {rate:g} is outside 0 < r < 0.5 (r = gap / connector length)")
        rows.append((rate, gap))
    rows.sort()
    rates = [r for r, _ in rows]
    if len(set(rates)) != len(rates):
        twice = next(r for r in rates if rates.count(r) > 1)
        raise ProfileError(f"-m: gap rate {twice:g} is given twice; give one a' per unit")
    closed, all_closed, details = 0.0, True, []
    for rate, gap in rows:
        ok = gap <= tolerance_mm
        details.append(f"unit r = {rate:g}: a' = {gap:g} mm, {'closed' if ok else 'open'}")
        all_closed = all_closed and ok
        if all_closed:
            closed = rate
    first_rate, first_gap = rows[0]
    if first_gap > tolerance_mm:
        raise ProfileError(
            f"-m {first_rate:g}:{first_gap:g}: no unit closed fully (the smallest rate {first_rate:g} left "
            f"a' = {first_gap:g} mm); print units with smaller rates, e.g. --rates 0.04:0.12:0.02"
        )
    return float(closed), details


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
                        values={"shrink_rate": rates, "material_shrink_rate": saved}, details=details)


def record_gap_rate(material: str, temperature_c: float, measurements, profiles_dir=None, tolerance_mm: float = 0.0) -> RecordResult:
    """Write the largest fully closed gap rate of ``measurements`` (``(text, (rate, a'))``) as the
    user's ``material`` shrink rate at ``temperature_c`` (degrees C).

    >>> record_gap_rate("pla", 75.0, [("0.12:0", (0.12, 0.0)), ("0.14:0.2", (0.14, 0.2))], "me").values["closed_gap_rate"]
    0.12
    """
    rate, details = closed_gap_rate(measurements, tolerance_mm)
    temp = _bath(temperature_c, f"--temperature {temperature_c:g}")
    path, saved = _update_material(material, {temp: rate}, profiles_dir, "gap-rate units")
    return RecordResult(test="gap-rate", material=material, written=str(path),
                        values={"closed_gap_rate": rate, "temperature_c": temp, "material_shrink_rate": saved},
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


def _update_material(name: str, rates: dict[float, float], profiles_dir, source: str) -> tuple[Path, dict[float, float]]:
    """Copy the user's (else the shipped) material ``name`` with ``rates`` (temp C -> rate) merged
    into its shrink rates, to ``<profiles dir>/materials/<name>.toml``. Returns (path, all rates)."""
    from freeshell_fab.profiles import MaterialProfile, load_material, save_material

    directory = user_profiles_dir(profiles_dir)
    base = load_material(name, directory)
    merged = {**base.shrink_rate, **rates}
    stamp = f"calibrated {date.today().isoformat()} from {source}: " + ", ".join(f"{t:g} C = {r:g}" for t, r in rates.items())
    description = f"{base.description.split(' | calibrated')[0]} | {stamp}" if base.description else stamp
    try:
        material = MaterialProfile.model_validate({**base.model_dump(), "shrink_rate": merged, "description": description})
    except ValidationError as error:
        raise ProfileError(f"material '{name}': {error.errors(include_url=False)[0]['msg'].removeprefix('Value error, ')}") from None
    path = save_material(material, directory / "materials" / f"{name}.toml")
    return path, material.shrink_rate
