"""Print-time estimate of written G-code: the moves planned as Klipper's look-ahead planner does.

``estimate_seconds(text, limits)`` reads the G-code as written (:func:`read_motion`) and plans every
move as Klipper's ``toolhead.py`` and ``kinematics/cartesian.py`` do with ``minimum_cruise_ratio: 0``
(Marlin has no such limit), so the estimate is what a firmware with the printer profile's limits
(:meth:`MotionLimits.from_printer`) takes to run the file:

- a move's cruise speed is its feed (``F``, scaled by ``M220``) capped at ``max_velocity``; a move
  with Z runs at most ``max_z_velocity * L / |dz|`` with acceleration ``max_z_accel * L / |dz|``;
  an extruder-only move (a retraction, a prime) and a retracting or Z+E move at the extruder's
  ``max_extrude_only_velocity`` and ``max_extrude_only_accel`` (scaled by ``L / |de|``);
- the speed through the junction of two moves is the least of both cruise speeds, the junction
  deviation's ``v^2 = a * jd * sin(t/2) / (1 - sin(t/2))`` and the centripetal ``v^2 = a * L/2 *
  tan(t/2)/2`` of either move, and the extruder's ``(instantaneous_corner_velocity / |dr|)^2`` where
  the filament per mm changes by ``dr``; an extruder-only move starts and ends at rest;
- look-ahead over the whole chain of moves between flushes (``G4``, ``M400``, ``G28``): a forward pass
  (a move starts no faster than the previous one could accelerate to) and a backward pass (no faster
  than it can brake to the next), both as running minima (:func:`_chain_min`), then each move is a
  trapezoid between its junction speeds;
- ``G4 P`` dwells add their time; ``M109``/``M190`` add none (how long heating takes depends on the
  room, and Klipper's batch mode does not wait either); homing (``G28``) adds none and leaves the head
  at the origin; commands the planner has no use for (``M73``, ``G29``, ...) are skipped, and so
  are arcs (``G2``/``G3``: our writer makes none).

Example
-------
>>> limits = MotionLimits(max_velocity_mm_s=100, max_accel_mm_s2=1000, junction_deviation_mm=0.013)
>>> round(estimate_seconds("G1 X100 F6000\\n", limits), 3)   # 100 mm at 100 mm/s: 1 s + 100/1000 s
1.1
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from freeshell_fab.errors import SliceError

#: commands after which Klipper's look-ahead queue is flushed: the head stops
_FLUSHES = frozenset(("G4", "M400", "G28"))


@dataclass(frozen=True)
class MotionLimits:
    """A firmware's motion limits, as Klipper's ``[printer]`` and ``[extruder]`` sections name them:
    speeds mm/s, accelerations mm/s^2, the junction deviation mm (Klipper's
    ``square_corner_velocity^2 * (sqrt(2) - 1) / max_accel``), the extruder's
    ``instantaneous_corner_velocity`` mm/s (Klipper's default 1)."""

    max_velocity_mm_s: float
    max_accel_mm_s2: float
    junction_deviation_mm: float
    max_z_velocity_mm_s: float = math.inf
    max_z_accel_mm_s2: float = math.inf
    max_e_velocity_mm_s: float = math.inf
    max_e_accel_mm_s2: float = math.inf
    instant_corner_velocity_mm_s: float = 1.0

    @classmethod
    def from_printer(cls, printer) -> "MotionLimits":
        """The limits of a :class:`~freeshell_fab.profiles.models.PrinterProfile`, mapped as the
        Klipper check's config does (``freeshell_fab.hardware_mocks.klipper.printer_config``): the top speed is
        the faster of print and travel speed, Z speed and accel at most the XY ones."""
        velocity = max(printer.max_print_speed_mm_s, printer.travel_speed_mm_s)
        return cls(
            max_velocity_mm_s=velocity,
            max_accel_mm_s2=printer.max_accel_mm_s2,
            junction_deviation_mm=printer.junction_deviation_mm,
            max_z_velocity_mm_s=min(printer.max_z_speed_mm_s, velocity),
            max_z_accel_mm_s2=min(printer.max_z_accel_mm_s2, printer.max_accel_mm_s2),
            max_e_velocity_mm_s=printer.max_e_speed_mm_s,
            max_e_accel_mm_s2=printer.retract_accel_mm_s2,
        )


@dataclass
class Motion:
    """The moves of a G-code program in firmware terms. Move i goes from ``xyze[i]`` to
    ``xyze[i + 1]`` ((n + 1, 4) mm; E in filament mm after ``M221``) at requested ``speed_mm_s``
    (n,) with the ``accel_mm_s2`` (n,) that ``M204`` last set (NaN: the printer's own); ``flush``
    (n,) is True where the look-ahead was flushed before the move; ``line`` (n,) is its 0-based
    line index. ``dwell_s`` (k,) are the ``G4`` dwells (s), on lines ``dwell_line`` (k,)."""

    xyze: np.ndarray
    speed_mm_s: np.ndarray
    accel_mm_s2: np.ndarray
    flush: np.ndarray
    line: np.ndarray
    dwell_s: np.ndarray
    dwell_line: np.ndarray


def read_motion(text: str, name: str = "<gcode>") -> Motion:
    """The moves of G-code ``text`` (``name`` for messages) as a firmware runs them: G0/G1 in
    absolute (G90) or relative (G91) XYZ, absolute (M82) or relative (M83, or G91) E, G92 offsets,
    M220/M221 factors, M204 accelerations, G4 dwells and look-ahead flushes. Raises SliceError
    naming the line for a malformed number."""
    pos = [0.0, 0.0, 0.0, 0.0]  # the firmware's position (E scaled by the extrude factor)
    base = [0.0, 0.0, 0.0, 0.0]  # G92 offsets: G-code position = firmware position - base
    absolute, absolute_e = True, True
    speed_factor, extrude_factor = 1.0 / 60.0, 1.0
    speed = 25.0  # Klipper's speed before the first F (mm/s)
    accel = math.nan
    flush = True
    points, speeds, accels, flushes, lines, dwells = [tuple(pos)], [], [], [], [], []
    axes = {"X": 0, "Y": 1, "Z": 2, "E": 3}
    for number, raw in enumerate(text.split("\n")):
        if not raw or raw[0] == ";":
            continue
        cut = raw.find(";")
        words = (raw if cut < 0 else raw[:cut]).upper().split()
        if not words:
            continue
        head = words[0]
        try:
            if head == "G1" or head == "G0":
                for word in words[1:]:
                    letter = word[0]
                    if letter == "F":
                        value = float(word[1:])
                        if value > 0:
                            speed = value * speed_factor
                        continue
                    i = axes.get(letter)
                    if i is None:
                        continue
                    value = float(word[1:])
                    if i == 3:
                        value *= extrude_factor
                        pos[3] = value + base[3] if absolute and absolute_e else pos[3] + value
                    else:
                        pos[i] = value + base[i] if absolute else pos[i] + value
                points.append(tuple(pos))
                speeds.append(speed)
                accels.append(accel)
                flushes.append(flush)
                lines.append(number)
                flush = False
            elif head == "G92":
                given = {w[0]: float(w[1:]) for w in words[1:] if w[0] in axes}
                if not given:
                    base = list(pos)
                for letter, value in given.items():
                    i = axes[letter]
                    base[i] = pos[i] - value * (extrude_factor if i == 3 else 1.0)
            elif head in _FLUSHES:
                flush = True
                if head == "G4":
                    dwells.append((number, sum(float(w[1:]) for w in words[1:] if w[0] == "P") / 1000.0))
                elif head == "G28":
                    pos[:3] = base[:3] = [0.0, 0.0, 0.0]
            elif head == "G90":
                absolute = True
            elif head == "G91":
                absolute = False
            elif head == "M82":
                absolute_e = True
            elif head == "M83":
                absolute_e = False
            elif head == "M204":
                given = {w[0]: float(w[1:]) for w in words[1:]}
                if "S" in given:
                    accel = given["S"]
                elif "P" in given and "T" in given:
                    accel = min(given["P"], given["T"])
            elif head == "M220":
                given = {w[0]: float(w[1:]) for w in words[1:]}
                factor = given.get("S", 100.0) / 6000.0
                speed, speed_factor = speed / speed_factor * factor, factor
            elif head == "M221":
                given = {w[0]: float(w[1:]) for w in words[1:]}
                factor = given.get("S", 100.0) / 100.0
                base[3] = pos[3] - (pos[3] - base[3]) / extrude_factor * factor
                extrude_factor = factor
        except (ValueError, IndexError):
            raise SliceError(f"{name}: line {number + 1}: malformed number in '{raw.strip()}'") from None
    dwell = np.array(dwells, dtype=float).reshape(-1, 2)
    return Motion(np.array(points, dtype=float).reshape(-1, 4), np.array(speeds, dtype=float),
                  np.array(accels, dtype=float), np.array(flushes, dtype=bool), np.array(lines, dtype=np.int64),
                  dwell[:, 1], dwell[:, 0].astype(np.int64))


def _chain_min(cap: np.ndarray, gain: np.ndarray) -> np.ndarray:
    """``x[0] = cap[0]``, ``x[i] = min(cap[i], x[i - 1] + gain[i - 1])`` for all i at once:
    ``x[i] = S[i] + min_{k <= i} (cap[k] - S[k])`` with ``S`` the running sum of ``gain``. Every
    ``cap`` and ``gain`` is >= 0, so a 0 in ``cap`` (a move that starts at rest) restarts the chain.

    >>> _chain_min(np.array([0.0, 9.0, 9.0, 0.0, 9.0]), np.array([2.0, 2.0, 2.0, 2.0, 2.0])).tolist()
    [0.0, 2.0, 4.0, 0.0, 2.0]
    """
    s = np.concatenate([[0.0], np.cumsum(gain[:-1])])
    return s + np.minimum.accumulate(cap - s)


def plan_seconds(motion: Motion, limits: MotionLimits) -> np.ndarray:
    """Seconds each move of ``motion`` takes under ``limits`` (n,), planned as Klipper plans it (see
    the module notes); moves of no length take none. ``G4`` dwells are not included (they are
    ``motion.dwell_s``)."""
    d = np.diff(motion.xyze, axis=0)
    xyz = np.sqrt((d[:, :3] ** 2).sum(axis=1))
    kinematic = xyz >= 1e-9
    de = np.abs(d[:, 3])
    length = np.where(kinematic, xyz, de)
    moving = length > 0
    safe = np.where(moving, length, 1.0)
    max_accel = np.where(np.isnan(motion.accel_mm_s2), limits.max_accel_mm_s2, motion.accel_mm_s2)
    velocity = np.where(kinematic, np.minimum(motion.speed_mm_s, limits.max_velocity_mm_s), motion.speed_mm_s)
    accel = np.where(kinematic, max_accel, math.inf)
    # a move with Z: the slower Z axis scales its speed and accel
    dz = np.abs(d[:, 2])
    z_ratio = safe / np.where(dz > 0, dz, 1.0)
    with_z = kinematic & (dz > 0)
    velocity = np.where(with_z, np.minimum(velocity, limits.max_z_velocity_mm_s * z_ratio), velocity)
    accel = np.where(with_z, np.minimum(accel, limits.max_z_accel_mm_s2 * z_ratio), accel)
    # extruder-only moves, and moves that retract or move E without XY, at the extruder's limits
    e_ratio = d[:, 3] / safe
    e_limited = (de > 0) & ((~kinematic) | (e_ratio < 0) | ((d[:, 0] == 0) & (d[:, 1] == 0)))
    inv_e = 1.0 / np.where(e_limited, np.abs(e_ratio), 1.0)
    velocity = np.where(e_limited, np.minimum(velocity, limits.max_e_velocity_mm_s * inv_e), velocity)
    accel = np.where(e_limited, np.minimum(accel, limits.max_e_accel_mm_s2 * inv_e), accel)
    accel = np.where(kinematic, accel, np.minimum(accel, 99999999.9))

    # the moves that move: the planner ignores the others
    keep = np.flatnonzero(moving)
    L, v2, a = length[keep], velocity[keep] ** 2, accel[keep]
    unit = d[keep, :3] / L[:, None]
    r_e = e_ratio[keep]
    kin = kinematic[keep]
    jd_accel = limits.junction_deviation_mm * limits.max_accel_mm_s2 / max_accel[keep]  # Klipper's jd at the M204 accel
    delta = 2.0 * L * a
    # a flush anywhere after the previous kept move starts this one at rest
    flushes = np.cumsum(motion.flush)[keep]
    flushed = np.diff(flushes, prepend=0) > 0
    cap = np.zeros(len(keep))
    if len(keep) > 1:
        joined = kin[1:] & kin[:-1] & ~flushed[1:]
        cos_t = -np.einsum("ij,ij->i", unit[1:], unit[:-1])
        sin_h = np.sqrt(np.maximum(0.5 * (1.0 - cos_t), 0.0))
        cos_h = np.sqrt(np.maximum(0.5 * (1.0 + cos_t), 0.0))
        # the extruder's corner: its speed may jump by instantaneous_corner_velocity at most
        diff_r = np.abs(r_e[1:] - r_e[:-1])
        extruder = np.where(diff_r > 0, (limits.instant_corner_velocity_mm_s / np.where(diff_r > 0, diff_r, 1.0)) ** 2, v2[1:])
        junction = np.minimum.reduce([v2[1:], v2[:-1], extruder])
        bent = (1.0 - sin_h > 0) & (cos_h > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            r_jd = sin_h / (1.0 - sin_h)
            quarter_tan = 0.25 * sin_h / cos_h
            corner = np.minimum.reduce([r_jd * jd_accel[1:] * a[1:], r_jd * jd_accel[:-1] * a[:-1],
                                        delta[1:] * quarter_tan, delta[:-1] * quarter_tan])
        junction = np.where(bent, np.minimum(junction, corner), junction)
        cap[1:] = np.where(joined, junction, 0.0)
    start = _chain_min(cap, delta)                                  # forward: what the previous move reaches
    # backward: what the move can brake from to the next one's start (at rest after the last)
    start = _chain_min(np.concatenate([[0.0], start[::-1]]), np.concatenate([delta[::-1], [0.0]]))[1:][::-1]
    end = np.concatenate([start[1:], [0.0]])
    cruise = np.minimum(v2, 0.5 * (start + end + delta))
    start, end = np.minimum(start, cruise), np.minimum(end, cruise)
    vs, vc, ve = np.sqrt(start), np.sqrt(cruise), np.sqrt(end)
    accel_d = (cruise - start) / (2.0 * a)
    decel_d = (cruise - end) / (2.0 * a)
    seconds = accel_d / (0.5 * (vs + vc)) + (L - accel_d - decel_d) / vc + decel_d / (0.5 * (ve + vc))
    out = np.zeros(len(length))
    out[keep] = seconds
    return out


def estimate_seconds(text: str, limits: MotionLimits, name: str = "<gcode>") -> float:
    """Seconds a firmware with ``limits`` takes to run G-code ``text`` (``name`` for messages):
    every move planned (:func:`plan_seconds`) plus the ``G4`` dwells."""
    motion = read_motion(text, name)
    return float(plan_seconds(motion, limits).sum() + motion.dwell_s.sum())


def line_seconds(text: str, limits: MotionLimits, name: str = "<gcode>") -> np.ndarray:
    """Seconds spent on each line of ``text`` (split on ``\\n``): a move's or a dwell's time on
    its line, none on the others. Sums to
    :func:`estimate_seconds`; cumulative sums give the progress a printer shows (``M73``)."""
    motion = read_motion(text, name)
    out = np.zeros(text.count("\n") + 1)
    np.add.at(out, motion.line, plan_seconds(motion, limits))
    np.add.at(out, motion.dwell_line, motion.dwell_s)
    return out
