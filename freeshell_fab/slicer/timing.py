"""Print-time estimate: trapezoidal velocity profiles with Marlin's junction-deviation corner speeds.

Each move accelerates at the printer's ``max_accel_mm_s2`` from its entry speed to its feed and
decelerates to its exit speed; the speed through a corner between two moves of one extrusion follows
Marlin's junction deviation, ``v^2 = a * jd * sin(theta/2) / (1 - sin(theta/2))`` (theta: the angle
between the incoming and outgoing directions as Marlin measures it), so straight continuations keep
full speed and reversals stop.

Example
-------
>>> round(float(trapezoid_seconds(np.array([100.0]), 100.0, 1000.0)[0]), 3)   # 100 mm at 100 mm/s
1.1
"""

from __future__ import annotations

import numpy as np

#: Marlin's default junction deviation (mm).
JUNCTION_DEVIATION_MM = 0.013


def trapezoid_seconds(
    lengths_mm: np.ndarray, speed_mm_s: float | np.ndarray, accel_mm_s2: float,
    v_in: np.ndarray | float = 0.0, v_out: np.ndarray | float = 0.0,
) -> np.ndarray:
    """Seconds for moves of ``lengths_mm`` at feed ``speed_mm_s`` (mm/s), accelerating at
    ``accel_mm_s2`` from entry speeds ``v_in`` to exit speeds ``v_out`` (mm/s, at most the feed).
    Moves too short to reach the feed peak at the speed both ramps allow."""
    L = np.asarray(lengths_mm, dtype=float)
    v = np.broadcast_to(np.asarray(speed_mm_s, dtype=float), L.shape)
    vi = np.minimum(np.broadcast_to(np.asarray(v_in, dtype=float), L.shape), v)
    vo = np.minimum(np.broadcast_to(np.asarray(v_out, dtype=float), L.shape), v)
    a = accel_mm_s2
    d_ramps = (2 * v * v - vi * vi - vo * vo) / (2 * a)
    cruise = (v - vi) / a + (v - vo) / a + (L - d_ramps) / v
    peak = np.sqrt(np.maximum((2 * a * L + vi * vi + vo * vo) / 2, 0.0))
    triangle = np.where(
        peak >= np.maximum(vi, vo),
        (peak - vi) / a + (peak - vo) / a,
        2 * L / np.maximum(vi + vo, 1e-9),
    )
    return np.where(d_ramps <= L, cruise, triangle)


def polylines_seconds(points: np.ndarray, counts: np.ndarray, speeds_mm_s: np.ndarray, accel_mm_s2: float) -> np.ndarray:
    """Seconds to run along each of a batch of polylines at its feed ``speeds_mm_s`` (mm/s),
    starting and ending each at rest and slowing at corners by junction deviation. The polylines
    are stacked in ``points`` (N, 2) mm, ``counts[i]`` points for polyline i.

    >>> square = np.array([[0, 0], [10, 0], [10, 10], [0, 10], [0, 0], [0, 0], [10, 0]], dtype=float)
    >>> t = polylines_seconds(square, np.array([5, 2]), np.array([100.0, 100.0]), 3000.0)
    >>> bool(0.4 < t[0] < 0.6), round(float(t[1]), 4)
    (True, 0.1333)
    """
    counts = np.asarray(counts, dtype=np.int64)
    if len(counts) == 0:
        return np.zeros(0)
    points = np.asarray(points, dtype=float)
    owner = np.repeat(np.arange(len(counts)), counts)
    d = np.diff(points, axis=0)
    lengths = np.hypot(d[:, 0], d[:, 1])
    keep = (owner[1:] == owner[:-1]) & (lengths > 1e-9)
    d, lengths, path = d[keep], lengths[keep], owner[1:][keep]
    speed = np.asarray(speeds_mm_s, dtype=float)[path]
    unit = d / lengths[:, None]
    # junction between consecutive segments of the same path; none between paths
    joined = path[1:] == path[:-1]
    cos_theta = -np.einsum("ij,ij->i", unit[:-1], unit[1:])
    sin_half = np.sqrt(np.clip(0.5 * (1.0 - cos_theta), 0.0, 1.0))
    junction = np.sqrt(accel_mm_s2 * JUNCTION_DEVIATION_MM * sin_half / np.maximum(1.0 - sin_half, 1e-12))
    junction = np.where(joined, np.minimum(junction, np.minimum(speed[1:], speed[:-1])), 0.0)
    v_in = np.concatenate([[0.0], junction])
    v_out = np.concatenate([junction, [0.0]])
    seconds = trapezoid_seconds(lengths, speed, accel_mm_s2, v_in, v_out)
    return np.bincount(path, weights=seconds, minlength=len(counts))
