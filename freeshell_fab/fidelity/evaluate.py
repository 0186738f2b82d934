"""Shape fidelity of a printed shell: register a 3D scan to the target and measure the distance.

The paper's accuracy figure (Table 1: 0.49-1.59 mm mean, 1.98-6.58 mm max) is the distance from
every point of a scan of the heated shell to the target mesh. This module reproduces it:

1. :func:`load_scan` reads a point cloud or a mesh (PLY, OBJ, STL, OFF via trimesh; XYZ text with
   numpy); :func:`load_target` reads the target (a ``layout.json``, whose target is the exact mesh
   that was flattened, or a mesh file, optionally prepared like the flattening stage does).
2. :func:`register` rigidly aligns the scan to the target: centroids and principal axes give the
   start (the axes' sign choices are all tried; where two principal moments are nearly equal, as
   on a cap, the best turn about the symmetry axis too), then trimmed point-to-plane ICP (with
   weak point-to-point rows) with closest points from libigl (one AABB tree for all iterations).
   With ``scale=True`` a uniform scale is fitted too (for scans in other units); by default it is
   not, since a fitted scale would hide a print's real shrinkage.
3. :func:`point_distances` and :func:`distance_stats` give the per-point distance (mm) and its
   mean / 95th percentile / max; :func:`save_error_ply` writes the scan coloured blue (0 mm) to red
   (at the clamp, 5 mm by default, as in the paper's figure), with the distance as a vertex scalar.

All lengths are mm.

Example
-------
>>> scan = load_scan("scan.ply")
>>> V, F = load_target("hemisphere.obj")
>>> result = evaluate_scan(scan, V, F)
>>> result.stats.mean_mm, result.stats.max_mm
(0.49, 1.98)
>>> save_error_ply("error.ply", result.points, result.distances_mm, clamp_mm=5.0, faces=result.faces)
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable

import numpy as np
from pydantic import BaseModel

from freeshell_fab.errors import MeshError
from freeshell_fab.fileio import write_bytes_atomic
from freeshell_fab.progress import ProgressCallback, no_progress

if TYPE_CHECKING:
    from freeshell_fab.mesh import MeshOptions

#: Text point-cloud extensions read with numpy (x y z per line, extra columns ignored).
TEXT_EXTENSIONS = (".xyz", ".txt", ".pts", ".asc", ".csv")
#: Mesh / point-cloud extensions read with trimesh.
MESH_EXTENSIONS = (".ply", ".obj", ".stl", ".off")
#: The paper's colour clamp (mm): errors at or above it are drawn red.
DEFAULT_CLAMP_MM = 5.0
#: Weight of the point-to-point rows beside the point-to-plane ones in an ICP step.
POINT_WEIGHT = 0.3


@dataclass(frozen=True)
class Scan:
    """A scan: points (n, 3) float64 mm, faces (k, 3) int64 when it was a mesh (else None), and
    the file it came from (for messages)."""

    points: np.ndarray
    faces: np.ndarray | None = None
    source: str = "scan"


@dataclass(frozen=True)
class Registration:
    """A similarity transform ``x -> scale * R x + t`` taking scan coordinates to target ones.

    ``rotation`` (3, 3), ``translation`` (3,) mm, ``scale`` (1.0 when not fitted), ``rms_mm`` the
    point-to-plane residual of the points ICP kept, ``iterations`` of the final ICP run.
    """

    rotation: np.ndarray
    translation: np.ndarray
    scale: float = 1.0
    rms_mm: float = 0.0
    iterations: int = 0

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Transform points (n, 3) mm from the scan frame into the target frame."""
        return self.scale * points @ self.rotation.T + self.translation


IDENTITY = Registration(rotation=np.eye(3), translation=np.zeros(3))


class DistanceStats(BaseModel):
    """Distance from scan points to the target (mm): the paper's Table 1 columns and the 95th percentile."""

    points: int
    mean_mm: float
    p95_mm: float
    max_mm: float
    rms_mm: float


@dataclass(frozen=True)
class ScanEvaluation:
    """Result of :func:`evaluate_scan`: the aligned scan (points (n, 3) mm, faces or None), the
    per-point distance (n,) mm, the registration used and the summary statistics."""

    points: np.ndarray
    faces: np.ndarray | None
    distances_mm: np.ndarray
    registration: Registration
    stats: DistanceStats


# ---------------------------------------------------------------------------------------- input


def _check_points(points: np.ndarray, path: os.PathLike | str) -> np.ndarray:
    if len(points) < 3:
        raise MeshError(f"{path}: has {len(points)} points; a scan needs at least 3")
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        raise MeshError(f"{path}: point {int(np.argmax(bad))} has a non-finite coordinate")
    return points


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _read_text_points(path: Path) -> np.ndarray:
    delimiter = "," if path.suffix.lower() == ".csv" else None
    try:
        data = np.loadtxt(path, delimiter=delimiter, comments="#", ndmin=2, usecols=(0, 1, 2))
    except (ValueError, IndexError):
        # loadtxt's message does not say which line: find the first bad one for the user.
        with open(path, encoding="utf-8", errors="replace") as handle:
            for number, line in enumerate(handle, start=1):
                text = line.split("#", 1)[0].replace(",", " ").split()
                if text and not (len(text) >= 3 and all(_is_number(v) for v in text[:3])):
                    raise MeshError(f"{path}: line {number}: expected 'x y z' numbers, got {line.strip()[:40]!r}") from None
        raise MeshError(f"{path}: cannot read the points as 'x y z' lines") from None
    return data.astype(np.float64)


def load_scan(path: str | os.PathLike) -> Scan:
    """Read a scan (point cloud or mesh) in mm.

    PLY / OBJ / STL / OFF are read with trimesh (a mesh keeps its faces, so the error PLY is a
    coloured mesh; its vertices are the measured points), XYZ / TXT / PTS / ASC / CSV with numpy
    (first three columns; ``#`` comments). Raises MeshError naming the file for a missing,
    unreadable, empty or non-finite scan.

    Example
    -------
    >>> load_scan("print.xyz").points.shape
    (120000, 3)
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if not path.is_file():
        raise MeshError(f"{path}: no such file")
    if suffix in TEXT_EXTENSIONS:
        return Scan(points=_check_points(_read_text_points(path), path), source=str(path))
    if suffix not in MESH_EXTENSIONS:
        supported = ", ".join(MESH_EXTENSIONS + TEXT_EXTENSIONS)
        raise MeshError(f"{path}: unsupported scan format {suffix or '(none)'!r}; use one of {supported}")
    import trimesh

    try:
        loaded = trimesh.load(path, process=False)
    except Exception as error:  # trimesh raises many types for malformed files
        raise MeshError(f"{path}: cannot read ({type(error).__name__}: {str(error).splitlines()[0] if str(error) else 'malformed'})") from None
    if isinstance(loaded, trimesh.Scene):
        geometries = list(loaded.geometry.values())
        if not geometries:
            raise MeshError(f"{path}: contains no points")
        loaded = loaded.to_geometry() if len(geometries) > 1 else geometries[0]
    points = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3)
    faces = getattr(loaded, "faces", None)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3) if faces is not None and len(faces) else None
    return Scan(points=_check_points(points, path), faces=faces, source=str(path))


def load_target(path: str | os.PathLike, options: "MeshOptions | None" = None) -> tuple[np.ndarray, np.ndarray]:
    """Read the target as (V (n, 3) float64 mm, F (m, 3) int64).

    A ``layout.json`` gives its ``target``: the exact mesh that was flattened and printed. A mesh
    file is read as it is, or, with ``options``, prepared like the flattening stage prepares it
    (scaled and remeshed: give the options you gave ``flatten`` to get the same target). Raises
    MeshError or LayoutError naming the file.

    Example
    -------
    >>> V, F = load_target("layout.json")
    >>> V, F = load_target("face.obj", MeshOptions(size_mm=200, faces=250))
    """
    if Path(path).suffix.lower() == ".json":
        from freeshell_fab.layout import load_layout

        layout = load_layout(path)
        return layout.vertex_array(), layout.face_array()
    from freeshell_fab.mesh import load_mesh, prepare_mesh

    if options is None:
        return load_mesh(path)
    prepared = prepare_mesh(path, options)
    return prepared.vertices, prepared.faces


# ------------------------------------------------------------------------------ registration


def _skew_rows(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices (k, 3, 3) of vectors (k, 3): _skew_rows(a) @ b = a x b."""
    z = np.zeros(len(v))
    return np.stack([np.stack([z, -v[:, 2], v[:, 1]], 1), np.stack([v[:, 2], z, -v[:, 0]], 1), np.stack([-v[:, 1], v[:, 0], z], 1)], 1)


def _rodrigues(w: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a rotation vector w (radians)."""
    theta = float(np.linalg.norm(w))
    if theta < 1e-15:
        return np.eye(3)
    k = w / theta
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * K @ K


def surface_moments(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centroid (3,) and covariance (3, 3) of the uniform area distribution on a triangle mesh
    (exact: per triangle E[x x^T] = (sum v v^T + s s^T) / 12 with s the vertex sum), in mm, mm^2."""
    T = V[F]
    area = 0.5 * np.linalg.norm(np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]), axis=1)
    total = area.sum()
    if total <= 0:
        raise MeshError("the target mesh has zero area")
    s = T.sum(axis=1)
    mean = (area[:, None] * s).sum(axis=0) / (3 * total)
    second = np.einsum("f,fvi,fvj->ij", area, T, T) + np.einsum("f,fi,fj->ij", area, s, s)
    return mean, second / (12 * total) - np.outer(mean, mean)


def _candidate_rotations(scan_axes: np.ndarray, target_axes: np.ndarray, eigenvalues: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Rotations taking the scan's principal axes onto the target's: the four proper sign choices.
    Also returns the target axes about which the principal axes are ill-defined (two principal
    moments nearly equal, ratio > 0.8: a cap, a disc)."""
    # eigh may return left-handed axes; make both right-handed so every candidate is a rotation
    scan_axes = scan_axes * np.array([1, 1, np.sign(np.linalg.det(scan_axes))])
    target_axes = target_axes * np.array([1, 1, np.sign(np.linalg.det(target_axes))])
    signs = [np.diag(d) for d in ([1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1])]
    lam = np.maximum(eigenvalues, 1e-300)
    spins = [target_axes[:, c] for a, b, c in ((0, 1, 2), (1, 2, 0)) if lam[a] / lam[b] > 0.8]
    return [target_axes @ D @ scan_axes.T for D in signs], spins


def _spin(start: Registration, axis: np.ndarray, P: np.ndarray, score: Callable[[Registration], float]) -> Registration:
    """Turn ``start`` about ``axis`` (through the moved points' centroid) to the angle with the
    lowest score: 3 degree steps round the circle, then 0.25 degree steps about the best. On a
    near-symmetric shell only the boundary fixes this turn, and ICP follows it very slowly."""
    centre = start.apply(P).mean(axis=0)

    def turned(angle: float) -> Registration:
        turn = _rodrigues(axis * angle)
        return Registration(rotation=turn @ start.rotation, translation=turn @ (start.translation - centre) + centre, scale=start.scale)

    coarse = np.radians(np.arange(0.0, 360.0, 3.0))
    best = coarse[int(np.argmin([score(turned(a)) for a in coarse]))]
    fine = best + np.radians(np.arange(-3.0, 3.01, 0.25))
    return turned(fine[int(np.argmin([score(turned(a)) for a in fine]))])


def _icp(
    P: np.ndarray,
    closest: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]],
    normals: np.ndarray,
    start: Registration,
    fit_scale: bool,
    iterations: int,
    point_to_plane: bool = True,
    keep: float = 0.98,
    tolerance_mm: float = 1e-7,
) -> Registration:
    """Trimmed ICP from ``start``; the ``keep`` fraction of closest points is used each step.

    Point-to-plane steps linearise the rotation (w x (y - ybar)), translation and optional scale
    about the current points' centroid and solve the normal equations with lstsq, so flat or
    symmetric targets (rank-deficient systems) take the minimum-norm step. Point-to-point steps
    (libigl's Procrustes) are used while a scale is still far off: point-to-plane alone would let
    the scale collapse towards 0, where every residual vanishes. ``closest(Y)`` gives libigl's
    (squared distances, faces, closest points). Stops when no point moves more than
    ``tolerance_mm``."""
    import igl

    R, t, s = start.rotation.copy(), start.translation.copy(), float(start.scale)
    rms = np.inf
    done = 0
    for done in range(1, iterations + 1):
        Y = s * P @ R.T + t
        d2, face, C = closest(Y)
        use = d2 <= np.quantile(d2, keep)
        Yu, Cu, Nu = Y[use], C[use], normals[face[use]]
        if point_to_plane:
            ybar = Yu.mean(axis=0)
            arm = Yu - ybar
            gap = Yu - Cu
            residual = np.einsum("ij,ij->i", gap, Nu)
            # point-to-plane rows, plus weak point-to-point rows: on near-symmetric shells (a
            # sphere cap) only points beyond the target's boundary say how to turn, and their
            # residual lies in the tangent plane
            plane = [np.cross(arm, Nu), Nu] + ([np.einsum("ij,ij->i", arm, Nu)[:, None]] if fit_scale else [])
            k = len(Yu)
            rot = -_skew_rows(arm)  # d(w x arm)/dw, (k, 3, 3)
            point = [rot, np.broadcast_to(np.eye(3), (k, 3, 3))] + ([arm[:, :, None]] if fit_scale else [])
            A = np.vstack([np.hstack(plane), POINT_WEIGHT * np.concatenate(point, axis=2).reshape(3 * k, -1)])
            rhs = -np.concatenate([residual, POINT_WEIGHT * gap.ravel()])
            step = np.linalg.lstsq(A.T @ A, A.T @ rhs, rcond=1e-12)[0]  # normal equations: 6 or 7 unknowns
            ds = 1.0 + (step[6] if fit_scale else 0.0)
            dR = _rodrigues(step[:3])
            shift = ds * dR @ (-ybar) + ybar + step[3:6]
        else:
            residual = np.sqrt(d2[use])
            ds, dRT, shift = igl.procrustes(Yu, Cu, fit_scale, False)
            dR = dRT.T
        R, t, s = dR @ R, ds * dR @ t + shift, s * ds
        rms = float(np.sqrt(np.mean(residual**2)))
        if np.abs(s * P @ R.T + t - Y).max() < tolerance_mm:
            break
    return Registration(rotation=R, translation=t, scale=s, rms_mm=rms, iterations=done)


def register(
    points: np.ndarray,
    V: np.ndarray,
    F: np.ndarray,
    scale: bool = False,
    max_points: int = 20000,
    iterations: int = 80,
    seed: int = 0,
    progress: ProgressCallback | None = None,
) -> Registration:
    """Rigidly (``scale=True``: similarly) register scan points (n, 3) mm to the mesh (V, F) mm.

    Initialisation: the scan's centroid and principal axes are matched to the target surface's
    (area-weighted, exact); every proper sign choice of the axes is refined by a short ICP on 500
    points and the one with the smallest mean distance is kept. Where two principal moments are
    nearly equal (a cap: the axes in that plane are arbitrary), the best start is also turned
    about the third axis to the angle with the smallest mean distance, and refined again. Then
    trimmed ICP (point-to-plane with weak point-to-point rows) on up to ``max_points`` points
    (chosen with ``seed``) converges it, ``iterations`` at most. Returns the
    :class:`Registration` taking scan coordinates to target coordinates.

    Example
    -------
    >>> reg = register(scan.points, V, F)
    >>> aligned = reg.apply(scan.points)
    """
    import igl

    report = progress or no_progress
    # one AABB tree for all of ICP's queries (point_mesh_squared_distance would rebuild it each time)
    tree = igl.AABB()
    tree.init(V, F)

    def closest(Y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return tree.squared_distance(V, F, np.ascontiguousarray(Y))

    rng = np.random.default_rng(seed)
    P = points if len(points) <= max_points else points[rng.choice(len(points), max_points, replace=False)]
    normals = igl.per_face_normals(V, F, np.array([0.0, 0.0, 1.0]))
    t_mean, t_cov = surface_moments(V, F)
    s_mean = P.mean(axis=0)
    s_cov = np.cov(P.T, bias=True)
    t_val, t_axes = np.linalg.eigh(t_cov)
    s_val, s_axes = np.linalg.eigh(s_cov)
    s0 = float(np.sqrt(t_val.sum() / max(s_val.sum(), 1e-300))) if scale else 1.0
    coarse = P if len(P) <= 500 else P[rng.choice(len(P), 500, replace=False)]
    rotations, spins = _candidate_rotations(s_axes, t_axes, t_val)

    def mean_distance(reg: Registration) -> float:
        return float(np.sqrt(closest(reg.apply(coarse))[0]).mean())

    best, best_score = None, np.inf
    for k, R0 in enumerate(rotations):
        start = Registration(rotation=R0, translation=t_mean - s0 * R0 @ s_mean, scale=s0)
        trial = _icp(coarse, closest, normals, start, scale, iterations=12, point_to_plane=not scale)
        # judge by the mean distance of all points: it sees misfits at the boundary too
        score = mean_distance(trial)
        if score < best_score:
            best, best_score = trial, score
        report(0.4 * (k + 1) / len(rotations), f"start {k + 1}/{len(rotations)}")
    if spins:  # the best start's tilt is settled; find its turn, then settle again
        trial = best
        for axis in spins:
            trial = _spin(trial, axis, coarse, mean_distance)
        trial = _icp(coarse, closest, normals, trial, scale, iterations=12, point_to_plane=not scale)
        if mean_distance(trial) < best_score:
            best = trial
        report(0.5, "turned about the symmetry axis")
    if scale:  # settle the scale point-to-point first, then refine point-to-plane
        best = _icp(P, closest, normals, best, True, iterations=iterations, point_to_plane=False)
    final = _icp(P, closest, normals, best, scale, iterations=iterations)
    report(1.0, f"ICP rms {final.rms_mm:.3f} mm")
    return final


# ---------------------------------------------------------------------------------- distances


def point_distances(points: np.ndarray, V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Unsigned distance (n,) mm from each point (n, 3) to the triangle mesh (V, F) (libigl).

    Example
    -------
    >>> point_distances(np.array([[0.0, 0.0, 2.0]]), V_plane, F_plane)
    array([2.])
    """
    import igl

    d2, _, _ = igl.point_mesh_squared_distance(np.ascontiguousarray(points, dtype=np.float64), V, F)
    return np.sqrt(np.maximum(d2, 0.0))


def distance_stats(distances_mm: np.ndarray) -> DistanceStats:
    """Mean, 95th percentile, max and RMS (mm) of per-point distances (n,) mm."""
    d = np.asarray(distances_mm, dtype=np.float64)
    return DistanceStats(
        points=int(d.size),
        mean_mm=float(d.mean()),
        p95_mm=float(np.percentile(d, 95)),
        max_mm=float(d.max()),
        rms_mm=float(np.sqrt(np.mean(d**2))),
    )


def check_registrable(scan: Scan) -> None:
    """Raise MeshError naming the scan's file if its points span no surface (all on a line or at
    one point): no rigid motion could be told from them."""
    spread = np.sqrt(np.maximum(np.linalg.eigvalsh(np.cov(scan.points.T, bias=True)), 0.0))
    if spread[2] < 1e-9 or spread[1] <= 1e-6 * spread[2]:
        raise MeshError(f"{scan.source}: the points lie on a line or at one point; a scan to register must cover a surface")


def evaluate_scan(
    scan: Scan,
    V: np.ndarray,
    F: np.ndarray,
    align: bool = True,
    scale: bool = False,
    progress: ProgressCallback | None = None,
) -> ScanEvaluation:
    """Register ``scan`` to the target (V, F) mm (unless ``align=False``: the scan is already in the
    target's frame) and measure every scan point's distance to the target.

    Example
    -------
    >>> result = evaluate_scan(load_scan("scan.ply"), *load_target("car.obj"))
    >>> round(result.stats.mean_mm, 2)
    0.65
    """
    if align:
        check_registrable(scan)
    registration = register(scan.points, V, F, scale=scale, progress=progress) if align else IDENTITY
    aligned = registration.apply(scan.points)
    distances = point_distances(aligned, V, F)
    return ScanEvaluation(
        points=aligned, faces=scan.faces, distances_mm=distances, registration=registration, stats=distance_stats(distances)
    )


# ---------------------------------------------------------------------------------- error PLY

#: Colour ramp stops (fraction of the clamp -> RGB): blue, cyan, green, yellow, red.
_RAMP = np.array([[0.0, 0, 0, 255], [0.25, 0, 255, 255], [0.5, 0, 255, 0], [0.75, 255, 255, 0], [1.0, 255, 0, 0]])


def error_colors(distances_mm: np.ndarray, clamp_mm: float = DEFAULT_CLAMP_MM) -> np.ndarray:
    """RGB colours (n, 3) uint8 for distances (n,) mm: blue at 0, through cyan, green and yellow,
    to red at ``clamp_mm`` and above (the paper's error figure).

    Example
    -------
    >>> error_colors(np.array([0.0, 5.0, 9.0]), 5.0)
    array([[  0,   0, 255], [255,   0,   0], [255,   0,   0]], dtype=uint8)
    """
    if not clamp_mm > 0:
        raise MeshError(f"clamp {clamp_mm:g} mm must be positive")
    x = np.clip(np.asarray(distances_mm, dtype=np.float64) / clamp_mm, 0.0, 1.0)
    rgb = np.stack([np.interp(x, _RAMP[:, 0], _RAMP[:, c]) for c in (1, 2, 3)], axis=1)
    return np.rint(rgb).astype(np.uint8)


def save_error_ply(
    path: str | os.PathLike,
    points: np.ndarray,
    distances_mm: np.ndarray,
    clamp_mm: float = DEFAULT_CLAMP_MM,
    faces: np.ndarray | None = None,
) -> None:
    """Write a binary PLY of the aligned scan, atomically: vertices (float x y z, mm), their error
    colours (uchar red green blue, :func:`error_colors`) and the distance itself (float
    ``distance_mm``, a scalar field for CloudCompare / MeshLab); the faces too if the scan had them.

    Example
    -------
    >>> save_error_ply("error.ply", result.points, result.distances_mm, clamp_mm=5.0)
    """
    colors = error_colors(distances_mm, clamp_mm)
    vertex = np.empty(
        len(points), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"), ("distance_mm", "<f4")]
    )
    vertex["x"], vertex["y"], vertex["z"] = points[:, 0], points[:, 1], points[:, 2]
    vertex["red"], vertex["green"], vertex["blue"] = colors[:, 0], colors[:, 1], colors[:, 2]
    vertex["distance_mm"] = distances_mm
    header = [
        "ply",
        "format binary_little_endian 1.0",
        f"comment freeshell-fab scan error: blue 0 mm to red {clamp_mm:g} mm",
        f"element vertex {len(points)}",
        "property float x",
        "property float y",
        "property float z",
        "property uchar red",
        "property uchar green",
        "property uchar blue",
        "property float distance_mm",
    ]
    body = [vertex.tobytes()]
    if faces is not None and len(faces):
        header += [f"element face {len(faces)}", "property list uchar int vertex_indices"]
        face = np.empty(len(faces), dtype=[("n", "u1"), ("v", "<i4", (3,))])
        face["n"], face["v"] = 3, faces
        body.append(face.tobytes())
    header.append("end_header")
    write_bytes_atomic(path, ("\n".join(header) + "\n").encode("ascii") + b"".join(body))
