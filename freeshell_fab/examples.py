"""Example target shells generated from parametric surfaces, at the paper's physical sizes (mm).

Each example is one open, manifold, connected triangle mesh with at least one boundary loop:

- ``hemisphere``: sphere of radius 40 mm cut at the equator, ~100 cm^2, edges ~4 mm
- ``hyperboloid``: half a one-sheet hyperboloid (negative curvature), ~100 cm^2, ~4 mm
- ``car``: car-body panel (hood crown, rising cowl, wheel-arch bump), ~110 cm^2, ~4 mm
- ``mask``: face mask ~210 mm wide (forehead, nose, cheeks, two eye holes), ~205 cm^2, ~4 mm
- ``wrist-brace``: 200 degrees of a cone around a forearm (developable), ~145 cm^2, ~12 mm
- ``neck-brace``: collar flared at both rims (negative curvature), ~115 cm^2, ~4 mm
- ``pipe``: cylinder slit along a ruling, 330 degrees (developable), ~200 cm^2, ~12 mm
- ``saddle``: hyperbolic paraboloid over a disk, ~130 cm^2, ~4 mm

The dense ones are meant to be remeshed (``remesh(V, F, faces=PAPER_FACES[name])``). The two
developable ones are grids aligned with the rulings, every quad planar, so the angle sum at each
interior vertex is exactly 2 pi: use them as they are (``remesh=False``) as exact flattening oracles.

Example
-------
>>> V, F = make_example("hemisphere")
>>> round(surface_area(V, F) / 100)      # cm^2
100
>>> sorted(PAPER_FACES)
['car', 'hemisphere', 'hyperboloid', 'mask']
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from freeshell_fab.errors import MeshError
from freeshell_fab.mesh import distance_to_polylines, surface_area

# Face counts of the paper's Table 1 (the printed models).
PAPER_FACES = {"hemisphere": 143, "hyperboloid": 162, "car": 188, "mask": 241}

_DENSE_MM = 4.0  # edge length of the dense examples: fine enough to remesh to 12-14 mm tiles
_RULED_MM = 12.0  # edge length of the developable grids, used as they are


# --------------------------------------------------------------------------------------------
# Building blocks


def _ellipse(cx: float, cy: float, ax: float, ay: float, spacing: float, tilt_deg: float = 0.0) -> np.ndarray:
    """A closed polygon (k, 2) sampled about every ``spacing`` along an ellipse."""
    perimeter = math.pi * (3 * (ax + ay) - math.sqrt((3 * ax + ay) * (ax + 3 * ay)))  # Ramanujan
    t = np.linspace(0.0, 2 * math.pi, max(8, int(round(perimeter / spacing))), endpoint=False)
    x, y = ax * np.cos(t), ay * np.sin(t)
    c, s = math.cos(math.radians(tilt_deg)), math.sin(math.radians(tilt_deg))
    return np.stack([cx + c * x - s * y, cy + s * x + c * y], axis=1)


def _resample(polygon: np.ndarray, spacing: float) -> np.ndarray:
    """Resample a closed polygon (k, 2) at equal arc length about ``spacing`` apart."""
    closed = np.vstack([polygon, polygon[:1]])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    t = np.linspace(0.0, s[-1], max(8, int(round(s[-1] / spacing))), endpoint=False)
    return np.stack([np.interp(t, s, closed[:, 0]), np.interp(t, s, closed[:, 1])], axis=1)


def _rectangle(width: float, height: float, spacing: float) -> np.ndarray:
    """A centred rectangle sampled side by side, so its four corners are vertices (not chamfered)."""
    corners = np.array([[0, 0], [width, 0], [width, height], [0, height]], dtype=float) - [width / 2, height / 2]
    sides = []
    for a, b in zip(corners, np.roll(corners, -1, axis=0)):
        steps = max(1, int(round(np.linalg.norm(b - a) / spacing)))
        sides.append(a + np.arange(steps)[:, None] / steps * (b - a))
    return np.vstack(sides)


def _inside(points: np.ndarray, loops: list[np.ndarray]) -> np.ndarray:
    """Even-odd point-in-region test of points (p, 2) against closed polygons (outline and holes)."""
    inside = np.zeros(len(points), dtype=bool)
    x, y = points[:, 0:1], points[:, 1:2]
    for loop in loops:
        a, b = loop, np.roll(loop, -1, axis=0)
        crosses = (a[:, 1] > y) != (b[:, 1] > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_at = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
        inside ^= (crosses & (x < x_at)).sum(axis=1) % 2 == 1
    return inside


def planar_domain(loops: list[np.ndarray], spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate a planar region bounded by closed polygons (outline first, then holes).

    The polygons (k, 2) should be sampled about ``spacing`` apart; the inside is filled with a
    triangular lattice of that spacing and Delaunay-triangulated. Returns ``P`` (n, 2) and
    counter-clockwise faces ``F`` (m, 3).

    >>> P, F = planar_domain([_ellipse(0, 0, 10, 5, 1.0)], 1.0)
    >>> len(P) > 100, F.shape[1]
    (True, 3)
    """
    from scipy.spatial import Delaunay

    boundary = np.vstack(loops)
    lo, hi = boundary.min(axis=0), boundary.max(axis=0)
    # A lattice through the origin: symmetric shapes get symmetric meshes, a disk its centre.
    row_step = spacing * math.sqrt(3) / 2
    rows = np.arange(math.floor(lo[1] / row_step), math.ceil(hi[1] / row_step) + 1) * row_step
    cols = np.arange(math.floor(lo[0] / spacing) - 1, math.ceil(hi[0] / spacing) + 1) * spacing
    gx, gy = np.meshgrid(cols, rows)
    gx = gx + (np.round(rows / row_step).astype(int)[:, None] % 2) * spacing / 2  # offset rows: equilateral lattice
    lattice = np.stack([gx.ravel(), gy.ravel()], axis=1)
    lattice = lattice[_inside(lattice, loops)]
    segments = np.concatenate([np.stack([loop, np.roll(loop, -1, axis=0)], axis=1) for loop in loops])

    def flat(a: np.ndarray) -> np.ndarray:  # 2D points at z = 0
        return np.concatenate([a, np.zeros(a.shape[:-1] + (1,))], axis=-1)

    gap = distance_to_polylines(flat(lattice), flat(segments))[0]
    points = np.vstack([boundary, lattice[gap > 0.6 * spacing]])
    F = Delaunay(points).simplices.astype(np.int64)
    keep = _inside(points[F].mean(axis=1), loops)
    F = F[keep]
    e1, e2 = points[F[:, 1]] - points[F[:, 0]], points[F[:, 2]] - points[F[:, 0]]
    area2 = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    F[area2 < 0] = F[area2 < 0][:, [0, 2, 1]]
    used = np.unique(F)
    remap = np.full(len(points), -1)
    remap[used] = np.arange(len(used))
    return points[used], remap[F]


def _scaled_to_area(V: np.ndarray, F: np.ndarray, area_mm2: float) -> np.ndarray:
    return V * math.sqrt(area_mm2 / surface_area(V, F))


def ruled_grid(rail_a: np.ndarray, rail_b: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Triangulated strip between two rails (k, 3) joined by straight rulings rail_a[i]-rail_b[i].

    Each ruling is cut into ``steps`` equal pieces, so every quad lies between two rulings. On a
    cylinder or a cone (rulings through the apex) each quad is planar and the grid is exactly
    developable. Returns ``V`` (k * (steps + 1), 3) and ``F`` (2 (k-1) steps, 3).

    >>> V, F = ruled_grid(np.array([[0, 0, 0], [1, 0, 0.0]]), np.array([[0, 1, 0], [1, 1, 0.0]]), 2)
    >>> V.shape, F.shape
    ((6, 3), (4, 3))
    """
    k = len(rail_a)
    t = np.linspace(0.0, 1.0, steps + 1)[None, :, None]
    V = (rail_a[:, None, :] * (1 - t) + rail_b[:, None, :] * t).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(k - 1), np.arange(steps), indexing="ij")
    i, j = i.ravel(), j.ravel()
    a, b = i * (steps + 1) + j, (i + 1) * (steps + 1) + j
    c, d = b + 1, a + 1
    # Alternate the diagonal like a chequerboard so the grid has no preferred shear direction.
    flip = (i + j) % 2 == 1
    first = np.where(flip[:, None], np.stack([a, b, d], 1), np.stack([a, b, c], 1))
    second = np.where(flip[:, None], np.stack([b, c, d], 1), np.stack([a, c, d], 1))
    return V, np.concatenate([first, second]).astype(np.int64)


# --------------------------------------------------------------------------------------------
# The shapes


def hemisphere(radius_mm: float = 40.0) -> tuple[np.ndarray, np.ndarray]:
    """A hemisphere, radius 40 mm, pole up: area 2 pi r^2, ~100 cm^2.

    A disk is mapped with equal polar distances (rho -> polar angle rho pi/2), so edges stay ~4 mm.
    """
    spacing = _DENSE_MM / (radius_mm * math.pi / 2)
    P, F = planar_domain([_ellipse(0, 0, 1, 1, spacing * 2 / math.pi)], spacing)
    rho = np.minimum(np.hypot(P[:, 0], P[:, 1]), 1.0)
    theta = np.arctan2(P[:, 1], P[:, 0])
    phi = rho * math.pi / 2
    V = radius_mm * np.stack([np.sin(phi) * np.cos(theta), np.sin(phi) * np.sin(theta), np.cos(phi)], axis=1)
    return V, F


def hyperboloid(area_mm2: float = 10_000.0) -> tuple[np.ndarray, np.ndarray]:
    """Half a one-sheet hyperboloid r(z) = a sqrt(1 + z^2 / c^2): negative Gaussian curvature."""
    a, c, half_height = 45.0, 60.0, 35.0
    P, F = planar_domain([_rectangle(math.pi * a, 2 * half_height, _DENSE_MM)], _DENSE_MM)
    theta = P[:, 0] / a + math.pi / 2  # the half facing +y
    z = P[:, 1]
    r = a * np.sqrt(1 + (z / c) ** 2)
    V = np.stack([r * np.cos(theta), r * np.sin(theta), z], axis=1)
    return _scaled_to_area(V, F, area_mm2), F


def car(area_mm2: float = 11_000.0) -> tuple[np.ndarray, np.ndarray]:
    """A car-body panel: a crowned hood rising to the cowl, with a wheel-arch bulge at one side.

    Curvature varies over the panel: flat-ish at the front, tight at the cowl and around the bulge.
    """
    outline = _resample(_superellipse(70.0, 45.0, 4.0, 400), _DENSE_MM)
    P, F = planar_domain([outline], _DENSE_MM)
    x, y = P[:, 0], P[:, 1]
    crown = 12.0 * (1 - (y / 60.0) ** 2)  # across the hood
    cowl = 10.0 * (1 + np.tanh((x - 30.0) / 18.0))  # rising toward the windscreen
    bulge = 7.0 * np.exp(-(((x + 35.0) / 22.0) ** 2 + ((y - 32.0) / 14.0) ** 2))  # wheel arch
    V = np.stack([x, y, crown + cowl + bulge - 0.002 * x * x], axis=1)
    return _scaled_to_area(V, F, area_mm2), F


def _superellipse(ax: float, ay: float, power: float, samples: int) -> np.ndarray:
    t = np.linspace(0.0, 2 * math.pi, samples, endpoint=False)
    c, s = np.cos(t), np.sin(t)
    return np.stack([ax * np.sign(c) * np.abs(c) ** (2 / power), ay * np.sign(s) * np.abs(s) ** (2 / power)], axis=1)


def mask(area_mm2: float = 20_500.0) -> tuple[np.ndarray, np.ndarray]:
    """A face mask ~210 mm wide with two eye holes: forehead, brow, nose ridge, cheeks, wrapped sides.

    x runs across the face, y up, z toward the viewer; the nose tip is the highest point.
    """
    t = np.linspace(0.0, 2 * math.pi, 720, endpoint=False)
    up = np.sin(t) > 0
    x = 108.0 * np.cos(t)
    # Taller over the forehead than over the cheeks, with a tab down over the nose.
    y = np.where(up, 62.0, 48.0) * np.sin(t) - np.where(up, 0.0, 22.0 * np.exp(-(x / 22.0) ** 2))
    outline = _resample(np.stack([x, y], axis=1), _DENSE_MM)
    eyes = [_ellipse(-38.0, 8.0, 20.0, 12.5, _DENSE_MM, tilt_deg=-8.0)[::-1],
            _ellipse(38.0, 8.0, 20.0, 12.5, _DENSE_MM, tilt_deg=8.0)[::-1]]
    P, F = planar_domain([outline] + eyes, _DENSE_MM)
    x, y = P[:, 0], P[:, 1]
    ax = np.abs(x)
    wrap = -x * x / (2 * 105.0)  # the sides bend back around the head
    forehead = 8.0 * np.exp(-((y - 50.0) / 30.0) ** 2) * np.exp(-(x / 80.0) ** 2)
    brow = 4.0 * np.exp(-((y - 24.0) / 7.0) ** 2) * np.exp(-((ax - 38.0) / 28.0) ** 2)
    nose = 24.0 * np.exp(-(x / (8.0 + 0.12 * np.clip(20.0 - y, 0, None))) ** 2) * np.clip((22.0 - y) / 55.0, 0.0, 1.0) ** 0.8
    cheeks = 9.0 * np.exp(-(((ax - 52.0) / 22.0) ** 2 + ((y + 24.0) / 18.0) ** 2))
    sockets = -6.0 * np.exp(-(((ax - 38.0) / 24.0) ** 2 + ((y - 8.0) / 16.0) ** 2))
    V = np.stack([x, y, wrap + forehead + brow + nose + cheeks + sockets], axis=1)
    return _scaled_to_area(V, F, area_mm2), F


def wrist_brace() -> tuple[np.ndarray, np.ndarray]:
    """200 degrees of a cone from the wrist (radius 28 mm) to the forearm (36 mm), 130 mm long.

    A ruled grid along the cone's generators at ~12 mm: exactly developable, use it as is.
    """
    r0, r1, length, span = 28.0, 36.0, 130.0, math.radians(200.0)
    steps_around = max(2, int(round(span * (r0 + r1) / 2 / _RULED_MM)))
    theta = np.linspace(-span / 2, span / 2, steps_around + 1) + math.pi / 2
    ring = np.stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)], axis=1)
    wrist = ring * r0
    forearm = ring * r1 + [0.0, 0.0, length]
    slant = math.hypot(length, r1 - r0)
    return ruled_grid(wrist, forearm, max(1, int(round(slant / _RULED_MM))))


def pipe() -> tuple[np.ndarray, np.ndarray]:
    """A cylinder of radius 25 mm and length 140 mm, slit along one ruling (330 degrees).

    The slit is the seam a flat-printed pipe closes along. A ruled grid at ~12 mm: exactly
    developable, use it as is.
    """
    radius, length, span = 25.0, 140.0, math.radians(330.0)
    steps_around = int(round(span * radius / _RULED_MM))
    theta = np.linspace(-span / 2, span / 2, steps_around + 1)
    ring = radius * np.stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)], axis=1)
    return ruled_grid(ring, ring + [0.0, 0.0, length], int(round(length / _RULED_MM)))


def neck_brace() -> tuple[np.ndarray, np.ndarray]:
    """A cervical collar: 210 degrees around a neck, 55 mm high, flared toward chin and shoulders.

    About 115 cm^2, half the plate area of a 250 x 210 mm bed."""
    radius, height, span = 50.0, 55.0, math.radians(210.0)
    P, F = planar_domain([_rectangle(span * radius, height, _DENSE_MM)], _DENSE_MM)
    theta = P[:, 0] / radius + math.pi / 2  # open at the back of the neck
    z = P[:, 1]
    r = radius + 0.012 * z * z  # flare at both rims: negative Gaussian curvature
    V = np.stack([r * np.cos(theta), r * np.sin(theta), z + height / 2], axis=1)
    return V, F


def saddle(radius_mm: float = 60.0, curvature_radius_mm: float = 70.0) -> tuple[np.ndarray, np.ndarray]:
    """A saddle z = (x^2 - y^2) / (2 R) over a disk of radius 60 mm (R = 70 mm)."""
    P, F = planar_domain([_ellipse(0, 0, radius_mm, radius_mm, _DENSE_MM)], _DENSE_MM)
    x, y = P[:, 0], P[:, 1]
    return np.stack([x, y, (x * x - y * y) / (2 * curvature_radius_mm)], axis=1), F


EXAMPLES: dict[str, Callable[[], tuple[np.ndarray, np.ndarray]]] = {
    "hemisphere": hemisphere,
    "hyperboloid": hyperboloid,
    "car": car,
    "mask": mask,
    "wrist-brace": wrist_brace,
    "neck-brace": neck_brace,
    "pipe": pipe,
    "saddle": saddle,
}

# The exactly developable grids: flatten them as they are (remesh=False).
DEVELOPABLE = ("wrist-brace", "pipe")


def make_example(name: str) -> tuple[np.ndarray, np.ndarray]:
    """The example shell ``name`` as ``V`` (n, 3) float64 mm and ``F`` (m, 3) int64.

    Raises MeshError for an unknown name, listing the known ones.

    >>> V, F = make_example("wrist-brace")
    >>> F.shape
    (198, 3)
    """
    try:
        build = EXAMPLES[name]
    except KeyError:
        raise MeshError(f"unknown example '{name}' (known: {', '.join(EXAMPLES)})") from None
    V, F = build()
    return np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(F, dtype=np.int64)
