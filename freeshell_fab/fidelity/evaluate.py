"""Shape fidelity of a printed shell: register a 3D scan to the target and measure the distance.

The paper's accuracy figure (Table 1: 0.49-1.59 mm mean, 1.98-6.58 mm max) is the distance from
every point of a scan of the heated shell to the target mesh. This module reproduces it:

1. :func:`load_scan` reads a point cloud or a mesh (PLY, OBJ, STL, OFF via trimesh; XYZ text with
   numpy); :func:`load_target` reads the target (a ``layout.json``, whose target is the exact mesh
   that was flattened, or a mesh file, optionally prepared like the flattening stage does).
2. :func:`register` rigidly aligns the scan to the target: many starts (the principal axes
   matched in all 24 ways, and turns about a near-symmetric axis), each refined by robust
   point-to-plane ICP (Gauss-Newton on the distance, Tukey weights) with closest points from
   libigl (one AABB tree for all queries); the pose with the least trimmed residual wins, is
   refined on all points, and a runner-up that fits equally well elsewhere is reported.
   With ``scale=True`` a uniform scale is fitted too (for scans in other units); by default it is
   not, since a fitted scale would hide a print's real shrinkage.
3. :func:`point_distances` and :func:`distance_stats` give the per-point distance (mm) and its
   mean / 95th percentile / max; :func:`save_error_ply` writes the scan coloured blue (0 mm) to red
   (at the clamp, 5 mm by default, as in the paper's figure), with the distance as a vertex scalar.

All lengths are mm.

Example
-------
>>> scan = load_scan("scan.xyz")           # the example mask: N(0, 0.1 mm) noise, turned and moved
>>> V, F = load_target("mask.obj")
>>> result = evaluate_scan(scan, V, F)
>>> round(result.stats.mean_mm, 2), round(result.stats.max_mm, 2)
(0.08, 0.37)
>>> save_error_ply("error.ply", result.points, result.distances_mm, clamp_mm=5.0, faces=result.faces)
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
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


@dataclass(frozen=True)
class Scan:
    """A scan: points (n, 3) float64 mm, faces (k, 3) int64 when it was a mesh (else None), and
    the file it came from (for messages)."""

    points: np.ndarray
    faces: np.ndarray | None = None
    source: str = "scan"


@dataclass(frozen=True)
class Ambiguity:
    """A second pose that fits as well as the chosen one: the turn between them (degrees), how
    far apart they put the scan points (RMS, mm) and its trimmed residual (mm)."""

    angle_deg: float
    apart_mm: float
    rms_mm: float


@dataclass(frozen=True)
class Registration:
    """A similarity transform ``x -> scale * R x + t`` taking scan coordinates to target ones.

    ``rotation`` (3, 3), ``translation`` (3,) mm, ``scale`` (1.0 when not fitted), ``rms_mm`` the
    trimmed residual (:func:`trimmed_rms`) of the pose, ``iterations`` of its last ICP run,
    ``starts`` the number of starts refined, ``ambiguity`` a different pose that fits equally well.
    """

    rotation: np.ndarray
    translation: np.ndarray
    scale: float = 1.0
    rms_mm: float = 0.0
    iterations: int = 0
    starts: int = 0
    ambiguity: Ambiguity | None = None

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Transform points (n, 3) mm from the scan frame into the target frame."""
        return self.scale * points @ self.rotation.T + self.translation

    @property
    def warning(self) -> str | None:
        """One line for the user when two different poses fit equally well, else None."""
        if self.ambiguity is None:
            return None
        a = self.ambiguity
        return (f"two poses {a.angle_deg:.1f} deg apart (points {a.apart_mm:.1f} mm apart) fit equally well "
                f"(residual {self.rms_mm:.3f} / {a.rms_mm:.3f} mm): the target is nearly symmetric, so the "
                "error map may be turned; the distances are those of the better fit")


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
    >>> load_scan("scan.xyz").points.shape
    (2000, 3)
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
    >>> V.shape, F.shape
    ((151, 3), (241, 3))
    >>> V, F = load_target("mask.obj", MeshOptions(size_mm=200, faces=250))
    >>> len(F)
    248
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

#: Fraction of the points the trimmed residual keeps (the rest may be outliers or misfits).
TRIM_KEEP = 0.9
#: Poses are compared by the RMS of the distances capped at this fraction of the target's
#: bounding-box diagonal: outliers then weigh the same in every pose, while the part of a scan
#: a wrong pose pushes off the target (past a cap's rim, into a pipe's slit) still counts.
CAP_FRACTION = 0.01
#: Tukey biweight cut-off, in robust standard deviations of the residuals ...
TUKEY_C = 4.685
#: ... reached from this fraction of the target's bounding-box diagonal, halving every ICP step.
REACH_FRACTION = 0.1
#: Robust scale floor (mm): a noise-free scan must not give every point zero weight.
SIGMA_FLOOR_MM = 1e-4
#: Two poses "fit equally well" when their capped residuals differ by less than this fraction ...
EQUAL_FIT = 0.02
#: ... and "differ" when they put the scan points this far apart (RMS, mm; or 2x the residual).
DISTINCT_MM = 0.5
#: Starts refined by coarse ICP, and of those the best distinct poses refined further on
#: REFINE_POINTS points; the winner is refined on all points.
COARSE_STARTS, REFINED_POSES, REFINE_POINTS = 8, 3, 5000
#: Two principal moments this close (ratio) make the axes in their plane arbitrary (a cap, a disc).
NEAR_SYMMETRIC = 0.8
#: Starts turned about such an axis every this many degrees, and the best pose, each turn refined
#: by a few ICP steps, every SPIN_STEP_DEG.
TURN_STEP_DEG, SPIN_STEP_DEG = 45.0, 10.0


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


def trimmed_rms(squared_mm2: np.ndarray, keep: float = TRIM_KEEP) -> float:
    """RMS (mm) of the smallest ``keep`` fraction of squared distances (n,) mm^2: the residual
    of a pose, blind to outliers and to the part of a scan the target does not cover."""
    k = max(1, int(round(keep * len(squared_mm2))))
    return float(np.sqrt(np.mean(np.partition(squared_mm2, k - 1)[:k])))


def capped_rms(squared_mm2: np.ndarray, cap_mm: float) -> float:
    """RMS (mm) of distances (given squared, (n,) mm^2) each capped at ``cap_mm``: how well a
    pose fits, for comparing poses of one scan."""
    return float(np.sqrt(np.mean(np.minimum(squared_mm2, cap_mm**2))))


def rotation_angle_deg(R: np.ndarray) -> float:
    """Angle (degrees) of a rotation matrix (3, 3)."""
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))


def _proper_axes(axes: np.ndarray) -> np.ndarray:
    """eigh's eigenvector columns made right-handed, so every candidate built from them is a rotation."""
    return axes * np.array([1, 1, np.sign(np.linalg.det(axes))])


def _signed_permutations() -> list[np.ndarray]:
    """The 24 rotations mapping the coordinate axes onto themselves (the cube's turns)."""
    import itertools

    turns = []
    for order in itertools.permutations(range(3)):
        for signs in itertools.product((1, -1), repeat=3):
            G = np.zeros((3, 3))
            G[range(3), order] = signs
            if np.linalg.det(G) > 0:
                turns.append(G)
    return turns


def _start_rotations(scan_axes: np.ndarray, target_axes: np.ndarray, target_moments: np.ndarray) -> list[np.ndarray]:
    """Rotations taking the scan's principal frame onto the target's: every one of the 24 ways
    to match the axes (a partial scan may change the order of the moments as well as their
    signs), and where two target moments are nearly equal, turns every TURN_STEP_DEG about
    the third axis of the four sign choices that keep the order."""
    S, T = _proper_axes(scan_axes), _proper_axes(target_axes)
    rotations = [T @ G @ S.T for G in _signed_permutations()]
    lam = np.maximum(target_moments, 1e-300)
    for a, b, c in ((0, 1, 2), (1, 2, 0)):
        if lam[a] / lam[b] > NEAR_SYMMETRIC:
            for sign in ([1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]):
                R0 = T @ np.diag(sign) @ S.T
                for angle in np.radians(np.arange(TURN_STEP_DEG, 360.0, TURN_STEP_DEG)):
                    rotations.append(_rodrigues(T[:, c] * angle) @ R0)
    return rotations


def _closest_directions(Y: np.ndarray, C: np.ndarray, face: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gradient of the distance to the mesh at points Y (k, 3) with closest points C: the unit
    vector from C to Y, or the face normal where the point lies on the surface. Returns
    (directions (k, 3), signed residuals (k,) mm, |Y - C| up to sign). Inside a face this is
    the face normal (point-to-plane); beyond the target's boundary or at a crease it is the
    direction to the edge, so points past a cap's rim pull it the right way."""
    gap = Y - C
    d = np.linalg.norm(gap, axis=1)
    n = normals[face]
    off = d > 1e-9
    n[off] = gap[off] / d[off, None]
    return n, np.einsum("ij,ij->i", gap, n)


def _tukey_cost(e: np.ndarray, cutoff: float) -> float:
    """Tukey's biweight loss summed over residuals (n,) mm with cut-off ``cutoff`` mm (mm^2)."""
    u = np.minimum((e / cutoff) ** 2, 1.0)
    return float(np.sum(cutoff**2 / 6.0 * (1.0 - (1.0 - u) ** 3)))


def _icp(
    P: np.ndarray,
    closest: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]],
    normals: np.ndarray,
    start: Registration,
    fit_scale: bool,
    iterations: int,
    point_to_plane: bool = True,
    reach_mm: float = 0.0,
    tolerance_mm: float = 1e-5,
) -> Registration:
    """Robust ICP from ``start``: Levenberg-Marquardt on the point-to-surface distance with
    Tukey's biweight.

    Each step linearises the rotation (w x (y - ybar)), translation and optional scale about the
    weighted centroid along :func:`_closest_directions` and solves the weighted, damped normal
    equations; a step is kept only if it lowers the Tukey loss (else the damping grows), so the
    nearly free turn of a near-symmetric target creeps to its minimum instead of swinging about
    it. The Tukey cut-off is TUKEY_C robust (MAD) standard deviations, so outliers stop
    counting; it starts at ``reach_mm`` and halves every step down to that, so a start that
    pushed part of the scan off the target (past a cap's rim) is pulled back before those points
    are written off. Point-to-point steps (libigl's Procrustes on the closest points within the
    trimmed fraction) are used while a scale is still far off: point-to-plane alone would let the
    scale collapse towards 0, where every residual vanishes. ``closest(Y)`` gives libigl's
    (squared distances, faces, closest points). Stops when no point moves more than
    ``tolerance_mm``; the result's ``rms_mm`` is the trimmed residual.
    """
    import igl

    def moved(R: np.ndarray, t: np.ndarray, s: float) -> np.ndarray:
        return s * P @ R.T + t

    R, t, s = start.rotation.copy(), start.translation.copy(), float(start.scale)
    Y = moved(R, t, s)
    d2, face, C = closest(Y)
    # directions and residuals at the current points; an accepted trial brings its own along
    n, e = _closest_directions(Y, C, face, normals) if point_to_plane else (None, None)
    damping = 1e-6
    done = 0
    for done in range(1, iterations + 1):
        if not point_to_plane:
            use = d2 <= np.quantile(d2, TRIM_KEEP)
            ds, dRT, shift = igl.procrustes(Y[use], C[use], fit_scale, False)
            R, t, s = dRT.T @ R, ds * dRT.T @ t + shift, s * ds
            before, Y = Y, moved(R, t, s)
            d2, face, C = closest(Y)
            if np.abs(Y - before).max() < tolerance_mm:
                break
            continue
        sigma = max(1.4826 * float(np.median(np.abs(e))), SIGMA_FLOOR_MM)
        cutoff = max(TUKEY_C * sigma, reach_mm * 0.5 ** (done - 1))
        weight = np.clip(1.0 - (e / cutoff) ** 2, 0.0, None) ** 2
        cost = _tukey_cost(e, cutoff)
        ybar = (weight[:, None] * Y).sum(axis=0) / max(weight.sum(), 1e-300)
        arm = Y - ybar
        A = np.hstack([np.cross(arm, n), n] + ([np.einsum("ij,ij->i", arm, n)[:, None]] if fit_scale else []))
        H = A.T @ (weight[:, None] * A)
        g = A.T @ (weight * e)
        while True:
            step = np.linalg.lstsq(H + damping * np.diag(np.diag(H)), -g, rcond=1e-12)[0]
            ds = 1.0 + (step[6] if fit_scale else 0.0)
            dR = _rodrigues(step[:3])
            Rn, tn, sn = dR @ R, ds * dR @ (t - ybar) + ybar + step[3:6], s * ds
            Yn = moved(Rn, tn, sn)
            d2n, facen, Cn = closest(Yn)
            n_new, e_new = _closest_directions(Yn, Cn, facen, normals)
            new_cost = _tukey_cost(e_new, cutoff)
            if new_cost <= cost or damping > 1e8:
                break
            damping *= 10.0
        damping = max(damping / 3.0, 1e-9)
        change = np.abs(Yn - Y).max()
        R, t, s, Y, d2, face, C, n, e = Rn, tn, sn, Yn, d2n, facen, Cn, n_new, e_new
        # converged when the points stop moving, or (a turn the data hardly fix) the loss stops falling
        if change < tolerance_mm or (cutoff <= TUKEY_C * sigma and cost - new_cost <= 1e-9 * cost):
            break
    return Registration(rotation=R, translation=t, scale=s, rms_mm=trimmed_rms(d2), iterations=done)


def _turned(reg: Registration, axis: np.ndarray, centre: np.ndarray, angle: float) -> Registration:
    """``reg`` followed by a turn of ``angle`` radians about ``axis`` through ``centre`` (mm)."""
    turn = _rodrigues(axis * angle)
    return Registration(rotation=turn @ reg.rotation, translation=turn @ (reg.translation - centre) + centre, scale=reg.scale)


def _finest_turn(start: Registration, axis: np.ndarray, centre: np.ndarray, score: Callable[[Registration], float]) -> Registration:
    """``start`` turned about ``axis`` through ``centre`` to the angle of the lowest score:
    3 degree steps round the circle, then 0.25 degree steps about the best (no ICP between:
    the facets' preference is narrower than ICP's reach)."""
    coarse = np.radians(np.arange(0.0, 360.0, 3.0))
    best = coarse[int(np.argmin([score(_turned(start, axis, centre, a)) for a in coarse]))]
    fine = best + np.radians(np.arange(-3.0, 3.01, 0.25))
    return _turned(start, axis, centre, fine[int(np.argmin([score(_turned(start, axis, centre, a)) for a in fine]))])


def _apart_mm(a: Registration, b: Registration, P: np.ndarray) -> float:
    """RMS distance (mm) between the places two poses put the points P (n, 3)."""
    return float(np.sqrt(np.mean(np.sum((a.apply(P) - b.apply(P)) ** 2, axis=1))))


def register(
    points: np.ndarray,
    V: np.ndarray,
    F: np.ndarray,
    scale: bool = False,
    iterations: int = 100,
    seed: int = 0,
    progress: ProgressCallback | None = None,
) -> Registration:
    """Rigidly (``scale=True``: similarly) register scan points (n, 3) mm to the mesh (V, F) mm.

    1. Starts: the scan's centroid and principal axes matched to the target surface's (area
       weighted, exact) in all 24 ways, and where two target moments are nearly equal (a cap,
       a disc) turned every TURN_STEP_DEG about the third axis. Each gets 6 robust ICP steps on
       150 points; the best COARSE_STARTS 15 more on 400 points.
    2. The best REFINED_POSES distinct ones are refined on REFINE_POINTS points (chosen with
       ``seed``). Where the target is near symmetric, the best of them is also turned about the
       symmetry axis every SPIN_STEP_DEG (each turn refined briefly) and finely (the facets'
       preference), and the best turns are refined too.
    3. Poses are compared by :func:`capped_rms` (outliers weigh alike in every pose, misfits do
       not); the best is refined to convergence (``iterations`` at most) on all points.

    The result's ``rms_mm`` is its trimmed residual (:func:`trimmed_rms`); ``ambiguity`` is set
    when the runner-up pose puts the points elsewhere (more than DISTINCT_MM or twice the
    residual, RMS) but fits within EQUAL_FIT as well: the shape is (nearly) symmetric, and the
    error map may be turned. Returns the :class:`Registration` taking scan coordinates to target
    coordinates.

    Example
    -------
    >>> scan, (V, F) = load_scan("scan.xyz"), load_target("mask.obj")
    >>> reg = register(scan.points, V, F)
    >>> aligned = reg.apply(scan.points)
    >>> reg.warning is None
    True
    """
    import igl

    report = progress or no_progress
    tree = igl.AABB()  # one tree for every query of every start
    tree.init(V, F)

    def closest(Y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return tree.squared_distance(V, F, np.ascontiguousarray(Y))

    rng = np.random.default_rng(seed)

    def subset(X: np.ndarray, k: int) -> np.ndarray:
        return X if len(X) <= k else X[rng.choice(len(X), k, replace=False)]

    middle = subset(points, REFINE_POINTS)
    coarse = subset(middle, 400)
    sparse = coarse[:150]  # the subset is already a random choice
    spin_points = subset(middle, 1000)  # a near-symmetric turn is told by small features: more points
    normals = igl.per_face_normals(V, F, np.array([0.0, 0.0, 1.0]))
    t_mean, t_cov = surface_moments(V, F)
    t_val, t_axes = np.linalg.eigh(t_cov)
    s_val, s_axes = np.linalg.eigh(np.cov(points.T, bias=True))
    s0 = float(np.sqrt(t_val.sum() / max(s_val.sum(), 1e-300))) if scale else 1.0
    s_mean = points.mean(axis=0)

    diagonal = float(np.linalg.norm(np.ptp(V, axis=0)))
    cap = CAP_FRACTION * diagonal

    def fit(reg: Registration, X: np.ndarray) -> float:
        return capped_rms(closest(reg.apply(X))[0], cap)

    def settle(reg: Registration, X: np.ndarray, steps: int) -> Registration:
        if scale:  # settle the scale point-to-point first, then refine point-to-plane
            reg = _icp(X, closest, normals, reg, True, steps, point_to_plane=False)
        return _icp(X, closest, normals, reg, scale, steps, reach_mm=REACH_FRACTION * diagonal)

    starts = [Registration(rotation=R0, translation=t_mean - s0 * R0 @ s_mean, scale=s0)
              for R0 in _start_rotations(s_axes, t_axes, t_val)]
    # every start gets a few steps on a few points (a partial scan's axes are only roughly the
    # target's, so an unrefined start says little); the best go on with more points
    quick = sorted((settle(start, sparse, 6) for start in starts), key=lambda reg: fit(reg, coarse))
    report(0.1, f"{len(starts)} starts")
    trials = sorted((settle(start, coarse, 15) for start in quick[:COARSE_STARTS]), key=lambda reg: fit(reg, coarse))
    distinct: list[Registration] = []
    for trial in trials:
        if all(_apart_mm(trial, kept, coarse) > DISTINCT_MM for kept in distinct):
            distinct.append(trial)
    report(0.3, f"{len(distinct)} distinct poses")
    spins = [t_axes[:, c] for a, b, c in ((0, 1, 2), (1, 2, 0)) if t_val[a] / max(t_val[b], 1e-300) > NEAR_SYMMETRIC]
    short = max(10, iterations // 4)  # the candidates; the winner is refined to convergence last
    refined = [settle(trial, middle, short) for trial in distinct[:REFINED_POSES]]
    report(0.6, f"{len(refined)} poses refined")
    if spins:
        # about a near-symmetric axis only the boundary and the facets fix the turn, and ICP follows
        # it very slowly: try turns of the best pose every SPIN_STEP_DEG, each given a few
        # steps (the axis through the target's centroid is only near the symmetry axis), and refine
        # the best of them too
        best = min(refined, key=lambda reg: fit(reg, middle))
        angles = np.radians(np.arange(SPIN_STEP_DEG, 360.0, SPIN_STEP_DEG))
        turns = [settle(_turned(best, axis, t_mean, angle), sparse, 4) for axis in spins for angle in angles]
        turns.sort(key=lambda reg: fit(reg, spin_points))
        # and where the axis does pass through the centroid (a cap), the facets' fine preference
        fine = best
        for axis in spins:
            fine = _finest_turn(fine, axis, t_mean, lambda reg: fit(reg, spin_points))
        refined += [settle(turn, middle, short) for turn in turns[:2] + [fine]]
        report(0.9, "turned about the symmetry axis")
    fits = [fit(reg, middle) for reg in refined]
    order = np.argsort(fits)
    best = _icp(points, closest, normals, refined[order[0]], scale, iterations)
    ambiguity = None
    for k in order[1:]:
        other, apart = refined[k], _apart_mm(best, refined[k], middle)
        if apart > max(DISTINCT_MM, 2 * best.rms_mm) and fits[k] <= fits[order[0]] * (1 + EQUAL_FIT):
            ambiguity = Ambiguity(
                angle_deg=rotation_angle_deg(other.rotation @ best.rotation.T), apart_mm=apart, rms_mm=other.rms_mm
            )
            break
    final = replace(best, starts=len(starts), ambiguity=ambiguity)
    report(1.0, f"residual {final.rms_mm:.3f} mm")
    return final


# ---------------------------------------------------------------------------------- distances


def point_distances(points: np.ndarray, V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Unsigned distance (n,) mm from each point (n, 3) to the triangle mesh (V, F) (libigl).

    Example
    -------
    >>> V_plane, F_plane = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 0.0]]), np.array([[0, 1, 2]])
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
    >>> result = evaluate_scan(load_scan("scan.xyz"), *load_target("mask.obj"))
    >>> round(result.stats.mean_mm, 2)
    0.08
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
    >>> result = evaluate_scan(load_scan("scan.xyz"), *load_target("mask.obj"))
    >>> save_error_ply("error.ply", result.points, result.distances_mm, clamp_mm=5.0)
    >>> len(load_scan("error.ply").points)
    2000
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
