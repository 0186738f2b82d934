"""Checks a layout or a job must pass against the chosen material before anything is printed.

The rule that matters: the connectors can only pull two tiles together if the material shrinks at
least as much as the layout's widest gap needs. A filament whose rate at the bath temperature
(after the process's safety margin) is below that would print a plate that never closes.

Example
-------
>>> profile = resolve_profile("x1-polyterra")
>>> check_material_shrink(profile, required_shrink=0.12)
Traceback (most recent call last):
freeshell_fab.errors.ProfileError: material 'polyterra' (Polymaker) shrinks 0.04 at 75 C, but the layout needs 0.12; ...
"""

from __future__ import annotations

import os

import numpy as np

from freeshell_fab.errors import ProfileError
from freeshell_fab.profiles.models import MaterialProfile, Profile

#: Bath temperature steps suggested to the user (degrees C): a kettle thermometer's resolution.
TEMPERATURE_STEP_C = 0.5


def _rate_curve(material: MaterialProfile, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """(temperatures C, usable rates) on a TEMPERATURE_STEP_C grid over the measured range."""
    temps = np.array(list(material.shrink_rate), dtype=float)
    rates = np.array(list(material.shrink_rate.values()), dtype=float)
    grid = np.arange(np.ceil(temps[0] / TEMPERATURE_STEP_C), np.floor(temps[-1] / TEMPERATURE_STEP_C) + 1)
    grid = np.union1d(grid * TEMPERATURE_STEP_C, temps)
    return grid, np.interp(grid, temps, rates) - margin


def closest_sufficient_temperature(
    material: MaterialProfile, required_shrink: float, temperature_c: float, margin: float = 0.0
) -> tuple[float, float] | None:
    """The measured-range bath temperature closest to ``temperature_c`` (degrees C, on a 0.5 C grid)
    at which ``material`` shrinks at least ``required_shrink`` after ``margin``, and the rate there;
    None if no temperature in the measured range is enough.

    >>> closest_sufficient_temperature(load_material("sanlv"), 0.175, 75.0)
    (77.5, 0.175)
    """
    grid, usable = _rate_curve(material, margin)
    enough = usable >= required_shrink - 1e-12
    if not enough.any():
        return None
    candidates = grid[enough]
    best = int(np.argmin(np.abs(candidates - temperature_c)))
    return float(candidates[best]), float(usable[enough][best])


def check_material_shrink(
    profile: Profile,
    required_shrink: float,
    temperature_c: float | None = None,
    *,
    profiles_dir: str | os.PathLike | None = None,
) -> None:
    """Refuse a material that cannot shrink as much as a layout needs.

    Inputs: a resolved ``profile``; ``required_shrink`` (0..1), the largest shrink rate the layout's
    connectors need (Layout.metrics ``required_shrink_max``); ``temperature_c`` the bath temperature
    in degrees C (default ``profile.process.bath_temperature_c``); ``profiles_dir`` for user
    materials to suggest. Returns None when the material's rate there, less
    ``process.shrink_safety_margin``, is enough; otherwise raises ProfileError naming the rate, the
    need and the fixes: a hotter (or cooler) bath within the measured range, shipped or user
    filaments that are enough at this temperature, or smaller gaps / a finer remesh.

    >>> check_material_shrink(resolve_profile("x1-pla"), 0.12)            # 0.14 >= 0.12: fine
    >>> check_material_shrink(resolve_profile("x1-polyterra"), 0.12)      # 0.04: not enough
    Traceback (most recent call last):
    freeshell_fab.errors.ProfileError: material 'polyterra' (Polymaker) shrinks 0.04 at 75 C, ...
    """
    from freeshell_fab.profiles.loader import list_profiles, load_material

    if not 0.0 <= required_shrink < 1.0:
        raise ProfileError(f"required shrink {required_shrink:g} is outside 0 <= rate < 1")
    temp = profile.process.bath_temperature_c if temperature_c is None else float(temperature_c)
    margin = profile.process.shrink_safety_margin
    material = profile.material
    rate = profile.shrink_rate(temp)  # refuses a temperature outside the measured range
    if rate >= required_shrink - 1e-12:
        return

    after_margin = f" after the {margin:g} safety margin" if margin > 0 else ""
    fixes = []
    hotter = closest_sufficient_temperature(material, required_shrink, temp, margin)
    lo, hi = min(material.shrink_rate), max(material.shrink_rate)
    if hotter is not None:
        warmer = "a hotter" if hotter[0] > temp else "a cooler"
        fixes.append(f"{warmer} bath: {hotter[0]:g} C gives {hotter[1]:.3g} (--temperature {hotter[0]:g})")
    else:
        best = max(material.shrink_rate.values()) - margin
        at = max(material.shrink_rate, key=material.shrink_rate.get)
        fixes.append(f"no bath temperature in its measured {lo:g}-{hi:g} C is enough (at most {best:.3g} at {at:g} C)")

    others, elsewhere = [], []
    for name in list_profiles(profiles_dir)["material"]:
        if name == material.name:
            continue
        other = load_material(name, profiles_dir)
        temps = list(other.shrink_rate)
        if temps[0] <= temp <= temps[-1] and other.shrink_rate_at(temp) - margin >= required_shrink - 1e-12:
            others.append((other.shrink_rate_at(temp) - margin, name))
        elif (found := closest_sufficient_temperature(other, required_shrink, temp, margin)) is not None:
            elsewhere.append((abs(found[0] - temp), name, found))
    if others:
        listed = ", ".join(f"{name} ({r:.3g})" for r, name in sorted(others, reverse=True))
        fixes.append(f"another filament at {temp:g} C: {listed} (--material NAME)")
    elif elsewhere:
        listed = ", ".join(f"{name} at {t:g} C ({r:.3g})" for _, name, (t, r) in sorted(elsewhere))
        fixes.append(f"another filament and bath: {listed} (--material NAME --temperature C)")
    fixes.append("or smaller gaps: flatten with a finer remesh (smaller --edge) so the gaps need less shrink")
    raise ProfileError(
        f"material '{material.name}' ({material.vendor}) shrinks {rate:.3g} at {temp:g} C{after_margin}, "
        f"but the layout needs {required_shrink:.3g}; change one of: " + "; ".join(fixes)
    )
