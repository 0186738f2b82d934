"""Predict the folded shell of a layout: a quasi-static model of the heating.

Model (all lengths mm)
----------------------
* Tiles are rigid: each is the target triangle thickened by the tile thickness T about its
  mid-plane, with bevelled side faces: the side face on edge (i, j) lies in the plane through the
  edge that bisects the dihedral angle of the two target faces, so at the target pose neighbouring
  side faces are flush (notes, section 1). A tile's pose is a rotation vector and a translation.
* A retained linkage's connector is a strip of width w and thickness h (the process profile's
  ``connector_width_mm``, ``connector_thickness_mm``) from the centroid of tile f to the centroid of
  tile g, at mid-thickness, modelled by four fibres at the corners of its cross-section (+-w/2
  across, +-h/2 up). Flat, each fibre is straight and b = |c_f - c_g| long; heated, its rest
  length becomes b (1 - rate), with rate the material's shrink rate at the bath temperature.
  Inside a tile a fibre runs straight from its anchor to where it leaves the bevelled side face;
  the slot lets it pivot sideways by ``slot_clearance_mm``, so the exit point on the shared edge
  is where both slots allow and the path is shortest (where the windows of the two tiles do not
  overlap, a shear beyond two clearances, the exits stay apart). The tiles are rigid, so each
  fibre is a spring between two body-fixed exit points with rest span
  ``b (1 - rate) - (its lengths inside the two tiles)``:
  - rest span > 0 (the connector cannot shrink enough): a two-sided spring that holds that gap;
  - rest span <= 0 (strong enough): it pulls the exit points together, modelled as a zero-length
    spring (once contacts stop the tiles, the quasi-static shape does not depend on how hard it
    pulls).
* Neighbouring side faces do not interpenetrate: six points of each side face (its ends and middle,
  at the top and bottom surface) are kept on the outer side of the neighbour's bevel plane by a
  stiff one-sided penalty (``CONTACT_STIFFNESS``). Tiles that share only a vertex do not collide.
* Cut linkages have no connector: the user snaps their interlocks shut by hand after heating
  (paper, section 7.1), so their side faces are tied together (rest span 0).

The energy is a sum of squares; it is minimised over all tile poses (6 dof per tile) by
Levenberg-Marquardt with an analytic sparse Jacobian, starting from the target poses perturbed by a
reproducible ~1 degree / 0.2 mm per tile. The target is the global minimum when every connector is
strong enough and the layout has no shear beyond the slot clearance (every exit-point pair then
coincides and every contact is flush), so a valid layout predicts the target; open connectors push
their tiles apart and the shell deviates. Open linkages keep the rest of the structure frustrated,
so those runs may end at the iteration cap (``metrics.converged`` says so) while the corner
distances have long settled. Not modelled: gravity, friction, elastic bending of the tiles.

A linkage *closes* when its connector can shrink enough: ``rate >= needed``, with the needed
shrink ``1 - (the fibre's path at the target) / b`` (mean over its four fibres: the folded-strip
length of the notes, at or a little below the flattener's conservative chord figure). An open
linkage stays open by the remaining length ``(needed - rate) * b``. The prediction is compared with the target by the
distance of every tile corner to its target position after the best rigid alignment.

Example
-------
>>> prediction = predict_layout(load_layout("layout.json"), resolve_profile("x1-pla"))
>>> prediction.metrics.max_mm < 0.1, len(prediction.open_linkages)
(True, 0)
>>> save_folded(prediction, "folded.stl")
>>> Path("folded.stl").stat().st_size > 0
True
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel

from freeshell_fab.errors import LayoutError, MeshError
from freeshell_fab.fileio import atomic_path
from freeshell_fab.layout import Layout
from freeshell_fab.profiles import ProcessProfile, Profile
from freeshell_fab.progress import ProgressCallback, no_progress

#: Fibre smoothing length (mm): the span sqrt(d^2 + eps^2) - eps is differentiable at d = 0.
FIBRE_EPS_MM = 0.02
#: Rotation vectors are optimised as w * LENGTH_MM (mm), so both halves of x move tile points alike.
LENGTH_MM = 10.0
#: The minimisation has converged when no tile moves by more than this in a step (mm).
STEP_TOLERANCE_MM = 1e-5
#: Contact stiffness relative to a fibre's: penetration stays ~1e-3 of the fibre pull.
CONTACT_STIFFNESS = 1e3
#: Mesh formats ``save_folded`` writes (by extension).
FOLDED_FORMATS = ("stl", "obj", "ply", "off")


class OpenLinkage(BaseModel):
    """A retained linkage whose connector cannot shrink enough: index into ``layout.linkages``,
    its faces and edge vertices, the shrink it needs, the gap it keeps (mm) by that rule and the
    gap the simulation ends with (mean exit-point distance of its fibres, mm)."""

    linkage: int
    faces: tuple[int, int]
    vertices: tuple[int, int]
    needed_shrink: float
    gap_mm: float
    simulated_gap_mm: float


class PredictionMetrics(BaseModel):
    """Predicted distance to the target over tile corners after best rigid alignment (mm), the
    linkage counts, and how the minimisation ended."""

    mean_mm: float
    max_mm: float
    shrink_rate: float
    tiles: int
    linkages: int
    retained: int
    closed: int
    open: int
    needed_shrink_max: float
    iterations: int
    converged: bool
    energy: float


@dataclass(frozen=True)
class Prediction:
    """The folded shell: ``corners_mm`` (m, 3, 3) predicted tile corners aligned to the target,
    ``errors_mm`` (m, 3) each corner's distance to its target position, ``needed_shrink`` (L,)
    and the flat connector length ``flat_connector_mm`` (L,) mm per linkage (NaN for cut ones),
    the open linkages, the metrics and the solver's final state (6 m,): rotation vectors *
    LENGTH_MM, then translations (mm)."""

    corners_mm: np.ndarray
    errors_mm: np.ndarray
    needed_shrink: np.ndarray
    flat_connector_mm: np.ndarray
    open_linkages: list[OpenLinkage]
    metrics: PredictionMetrics
    state: np.ndarray


# ------------------------------------------------------------------------------- rotations


def _skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices (k, 3, 3) of vectors (k, 3)."""
    z = np.zeros(len(v))
    return np.stack([np.stack([z, -v[:, 2], v[:, 1]], 1), np.stack([v[:, 2], z, -v[:, 0]], 1), np.stack([-v[:, 1], v[:, 0], z], 1)], 1)


def rotations(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation matrices R (k, 3, 3) of rotation vectors w (k, 3) (radians) and their right
    Jacobians J (k, 3, 3), with d(R v)/dw = -R [v]x J (series for small angles)."""
    theta = np.linalg.norm(w, axis=1)
    K = _skew(w)
    K2 = K @ K
    small = theta < 1e-6
    t = np.where(small, 1.0, theta)
    a = np.where(small, 1 - theta**2 / 6, np.sin(t) / t)
    b = np.where(small, 0.5 - theta**2 / 24, (1 - np.cos(t)) / t**2)
    c = np.where(small, 1 / 6 - theta**2 / 120, (t - np.sin(t)) / t**3)
    eye = np.eye(3)[None]
    R = eye + a[:, None, None] * K + b[:, None, None] * K2
    J = eye - b[:, None, None] * K + c[:, None, None] * K2
    return R, J


def _kabsch(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Batched proper rotations R (k, 3, 3) with R (A - mean A) ~ (B - mean B) for point sets
    A, B (k, p, 3); returns (R, mean A, mean B)."""
    ca, cb = A.mean(axis=1), B.mean(axis=1)
    H = np.einsum("kpi,kpj->kij", A - ca[:, None], B - cb[:, None])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.einsum("kij,kjl->kil", U, Vt)))
    D = np.tile(np.eye(3), (len(A), 1, 1))
    D[:, 2, 2] = np.where(d == 0, 1.0, d)
    R = np.einsum("kji,kjl,kml->kim", Vt, D, U)
    return R, ca, cb


# --------------------------------------------------------------------------- the model


@dataclass(frozen=True)
class Terms:
    """Body-fixed geometry of the energy, in target coordinates (mm).

    Springs: points ``spring_p`` on tiles ``spring_t`` (S, 2) with rest spans ``rest`` (S,).
    Contacts: point ``contact_p`` on tile ``contact_a`` kept outside the plane through
    ``plane_p`` with normal ``plane_n`` on tile ``contact_b``."""

    spring_t: np.ndarray
    spring_p: np.ndarray
    rest: np.ndarray
    contact_a: np.ndarray
    contact_b: np.ndarray
    contact_p: np.ndarray
    plane_p: np.ndarray
    plane_n: np.ndarray


def check_orientation(layout: Layout) -> None:
    """Raise LayoutError if the tiles do not all share one orientation (a mirrored tile cannot be
    printed in the same plate as the others)."""
    X = layout.tile_array()
    a, b = X[:, 1] - X[:, 0], X[:, 2] - X[:, 0]
    flipped = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0] < 0
    if flipped.any() and not flipped.all():
        raise LayoutError(f"layout: tile {int(np.argmax(flipped != flipped[0]))} is mirrored relative to tile 0 (tiles must share one orientation)")


def _flat_frames(layout: Layout) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each tile's rigid map from its target triangle to the flat plate: rotation Q (m, 3, 3),
    target centroid c (m, 3), flat centroid (m, 3) (z = 0, the mid-plane), with
    flat = Q (p - c) + flat centroid. Raises LayoutError for mirrored tiles."""
    check_orientation(layout)
    V, F, X = layout.vertex_array(), layout.face_array(), layout.tile_array()
    flat = np.concatenate([X, np.zeros(X.shape[:2] + (1,))], axis=2)
    return _kabsch(V[F], flat)


def build_terms(
    layout: Layout, rate: float | np.ndarray, process: ProcessProfile, stretch_mm: np.ndarray | None = None
) -> tuple[Terms, np.ndarray, np.ndarray]:
    """The energy's terms (connector fibres, interlock ties, side-face contacts), the needed
    shrink (L,) and the flat connector length b (L,) mm per linkage (NaN for cut linkages).

    ``rate`` is the shrink rate of every connector, or one per linkage (L,); ``stretch_mm`` (L,)
    lengthens each printed connector between its anchors (a gap printed wider), default 0."""
    V = layout.vertex_array()
    link_f, link_v, kept = layout.linkage_arrays()
    rates = np.broadcast_to(np.asarray(rate, dtype=np.float64), (len(link_f),))
    stretch = np.zeros(len(link_f)) if stretch_mm is None else np.asarray(stretch_mm, dtype=np.float64)
    Q, c, flat_c = _flat_frames(layout)
    up = Q.transpose(0, 2, 1)[:, :, 2]  # the plate's +z of each tile, in target coordinates
    L = len(link_f)
    f, g = link_f[:, 0], link_f[:, 1]
    Vi, Vj = V[link_v[:, 0]], V[link_v[:, 1]]
    # bevel direction: in the bisecting plane, one unit of height above both mid-planes
    beta = (up[f] + up[g]) / np.maximum(1 + np.einsum("li,li->l", up[f], up[g]), 1e-9)[:, None]
    normal = np.cross(Vj - Vi, beta)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    normal *= np.sign(np.einsum("li,li->l", c[f] - Vi, normal))[:, None]  # from g's side towards f

    def to_flat(tile: np.ndarray, p: np.ndarray) -> np.ndarray:
        return np.einsum("lij,lj->li", Q[tile], p - c[tile]) + flat_c[tile]

    def to_target(tile: np.ndarray, xy: np.ndarray, z: float) -> np.ndarray:
        flat = np.concatenate([xy, np.full((len(xy), 1), z)], axis=1)
        return np.einsum("lji,lj->li", Q[tile], flat - flat_c[tile]) + c[tile]

    def crossing(tile: np.ndarray, anchor: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Edge parameter t (from vertex i to j) where the flat line anchor + s u crosses the
        tile's copy of the edge, A + t (B - A); for a line along the edge, the anchor's foot."""
        A, B = to_flat(tile, Vi[r])[:, :2], to_flat(tile, Vj[r])[:, :2]
        e, q = B - A, anchor - A
        cross = u[:, 0] * e[:, 1] - u[:, 1] * e[:, 0]
        foot = np.einsum("li,li->l", q, e) / np.einsum("li,li->l", e, e)
        along = np.abs(cross) < 1e-9 * np.linalg.norm(e, axis=1)
        safe = np.where(along, 1.0, cross)
        return np.where(along, foot, (u[:, 0] * q[:, 1] - u[:, 1] * q[:, 0]) / safe)

    # connector fibres: 4 per retained linkage, at the corners of the strip's cross-section
    r = np.flatnonzero(kept)
    axis = flat_c[g[r], :2] - flat_c[f[r], :2]
    b = np.linalg.norm(axis, axis=1)
    u = axis / b[:, None]
    printed = b + stretch[r]  # the connector as printed, anchor to anchor
    v = np.stack([-u[:, 1], u[:, 0]], axis=1)
    edge = Vj[r] - Vi[r]
    edge_len = np.linalg.norm(edge, axis=1)
    slack = process.slot_clearance_mm / edge_len  # sideways play of the strip in a slot, in edge parameter
    fibre_t, fibre_p, rest, needed = [], [], [], []
    for o in (-0.5 * process.connector_width_mm, 0.5 * process.connector_width_mm):
        anchors = (flat_c[f[r], :2] + o * v, flat_c[g[r], :2] + o * v)
        # where the straight flat fibre crosses each tile's edge (mid-plane)
        t_f, t_g = (crossing(tile, anchor, u) for tile, anchor in zip((f[r], g[r]), anchors))
        # in its slots the strip can pivot sideways by the slot clearance, so the closed exit point
        # can lie anywhere both tiles allow; pulled tight, the strip takes the shortest such path.
        # Windows that do not overlap (a shear beyond two clearances) leave the exits apart.
        lo, hi = np.maximum(t_f, t_g) - slack, np.minimum(t_f, t_g) + slack
        a_f, a_g = to_target(f[r], anchors[0], 0.0), to_target(g[r], anchors[1], 0.0)
        grid = lo[:, None] + np.linspace(0.0, 1.0, 17)[None] * np.maximum(hi - lo, 0.0)[:, None]
        points = Vi[r, None] + grid[..., None] * edge[:, None]
        path = np.linalg.norm(points - a_f[:, None], axis=2) + np.linalg.norm(points - a_g[:, None], axis=2)
        best = grid[np.arange(len(r)), np.argmin(path, axis=1)]
        toward = np.sign(t_g - t_f)
        exit_f = np.where(lo <= hi, best, t_f + toward * slack)
        exit_g = np.where(lo <= hi, best, t_g - toward * slack)
        for z in (-0.5 * process.connector_thickness_mm, 0.5 * process.connector_thickness_mm):
            # a fibre at height z leaves its tile where the bevelled side face is at height z
            P_f = Vi[r] + exit_f[:, None] * edge + z * beta[r]
            P_g = Vi[r] + exit_g[:, None] * edge + z * beta[r]
            inside = np.linalg.norm(P_f - to_target(f[r], anchors[0], z), axis=1) + np.linalg.norm(P_g - to_target(g[r], anchors[1], z), axis=1)
            fibre_t.append(np.stack([f[r], g[r]], 1))
            fibre_p.append(np.stack([P_f, P_g], 1))
            rest.append(printed * (1 - rates[r]) - inside)  # flat, every fibre is b long
            needed.append(1 - (inside + np.linalg.norm(P_f - P_g, axis=1)) / printed)

    # interlocks (cut linkages), snapped shut by hand: their side faces tied together (rest span 0)
    cut = np.flatnonzero(~kept)
    tie_p = (
        Vi[cut, None, None]
        + np.array([0.25, 0.75])[None, :, None, None] * (Vj - Vi)[cut, None, None]
        + (np.array([-0.5, 0.5]) * process.connector_thickness_mm)[None, None, :, None] * beta[cut, None, None]
    ).reshape(-1, 3)
    fibre_t.append(np.stack([np.repeat(f[cut], 4), np.repeat(g[cut], 4)], 1))
    fibre_p.append(np.stack([tie_p, tie_p], 1))
    rest.append(np.zeros(len(tie_p)))

    # contacts: side-face samples (ends and middle, top and bottom) against the neighbour's bevel plane, both ways
    grid = (
        Vi[:, None, None]
        + np.array([0.0, 0.5, 1.0])[None, :, None, None] * (Vj - Vi)[:, None, None]
        + (np.array([-0.5, 0.5]) * process.tile_thickness_mm)[None, None, :, None] * beta[:, None, None]
    )
    k = grid.shape[1] * grid.shape[2]
    samples = grid.reshape(-1, 3)
    terms = Terms(
        spring_t=np.concatenate(fibre_t),
        spring_p=np.concatenate(fibre_p),
        rest=np.concatenate(rest),
        contact_a=np.concatenate([np.repeat(f, k), np.repeat(g, k)]),
        contact_b=np.concatenate([np.repeat(g, k), np.repeat(f, k)]),
        contact_p=np.concatenate([samples, samples]),
        plane_p=np.concatenate([np.repeat(Vi, k, axis=0)] * 2),
        plane_n=np.concatenate([np.repeat(normal, k, axis=0), -np.repeat(normal, k, axis=0)]),
    )
    need, flat_b = np.full(L, np.nan), np.full(L, np.nan)
    need[r], flat_b[r] = np.mean(needed, axis=0), b
    return terms, need, flat_b


def connector_needs(layout: Layout, process: ProcessProfile) -> tuple[np.ndarray, np.ndarray]:
    """The shrink each retained linkage's connector needs (L,) (the mean over its fibres, see the
    module docstring) and its flat length b (L,) mm, NaN for cut linkages: what the closing
    probabilities of :mod:`.tolerances` are computed from.

    >>> needed, flat = connector_needs(load_layout("layout.json"), resolve_profile("x1-pla").process)
    >>> needed.shape, int(np.isnan(needed).sum())         # 330 linkages, 15 of them cut
    ((330,), 15)
    """
    _, needed, flat = build_terms(layout, 0.0, process)
    return needed, flat


class Residuals:
    """The energy as a sum of squares, ``E = |r(x)|^2 / 2``, with its sparse analytic Jacobian.

    x = (rotation vectors * LENGTH_MM (m, 3), translations (m, 3) mm), flattened; tile t moves its
    body points p (target coordinates) to R(w_t) (p - c_t) + c_t + tau_t. Residuals:

    * a fibre with rest span <= 0 (its connector is strong enough): the 3 components of the vector
      between its exit points (a zero-length spring: once contacts stop the tiles, the
      quasi-static shape does not depend on how hard it pulls, and the energy is smooth there);
    * a fibre with a positive rest span: span - rest span (a two-sided spring holding that gap);
    * a contact: sqrt(CONTACT_STIFFNESS) * min(0, signed distance to the neighbour's bevel plane).
    """

    def __init__(self, terms: Terms, c: np.ndarray):
        self.c, self.m = c, len(c)
        self.weak = terms.rest > 0
        self.rest = terms.rest[self.weak]
        S, K = len(terms.rest), len(terms.contact_a)
        self.S, self.K = S, K
        self.tiles = np.concatenate([terms.spring_t[:, 0], terms.spring_t[:, 1], terms.contact_a, terms.contact_b, terms.contact_b])
        self.arms = np.concatenate([terms.spring_p[:, 0], terms.spring_p[:, 1], terms.contact_p, terms.plane_p]) - c[self.tiles[: 2 * S + 2 * K]]
        self.arms = np.concatenate([self.arms, terms.plane_n])  # normals rotate but do not translate
        self.moves = np.concatenate([np.ones(2 * S + 2 * K), np.zeros(K)])
        self.n_residuals = 3 * int((~self.weak).sum()) + int(self.weak.sum()) + K

    def _state(self, x: np.ndarray):
        m = self.m
        w, tau = x[: 3 * m].reshape(-1, 3) / LENGTH_MM, x[3 * m :].reshape(-1, 3)
        R, J = rotations(w)
        moved = np.einsum("kij,kj->ki", R[self.tiles], self.arms)
        pts = moved + self.moves[:, None] * (self.c + tau)[self.tiles]
        S, K = self.S, self.K
        d = pts[:S] - pts[S : 2 * S]
        xa, xb, nb = pts[2 * S : 2 * S + K], pts[2 * S + K : 2 * S + 2 * K], pts[2 * S + 2 * K :]
        return R, J, d, xa, xb, nb

    def residuals(self, x: np.ndarray) -> np.ndarray:
        """r(x), (n_residuals,)."""
        _, _, d, xa, xb, nb = self._state(x)
        span = np.sqrt(np.einsum("si,si->s", d[self.weak], d[self.weak]) + FIBRE_EPS_MM**2) - FIBRE_EPS_MM
        depth = np.minimum(np.einsum("ki,ki->k", xa - xb, nb), 0.0)
        return np.concatenate([d[~self.weak].ravel(), span - self.rest, np.sqrt(CONTACT_STIFFNESS) * depth])

    def jacobian(self, x: np.ndarray):
        """dr/dx as a scipy CSR matrix (n_residuals, 6 m): every row has 12 entries, 6 for each of
        its two tiles, so the matrix is assembled row by row without sorting."""
        from scipy.sparse import csr_matrix

        m, S, K = self.m, self.S, self.K
        R, J, d, xa, xb, nb = self._state(x)
        # d(point)/d(x of its tile): [-R [arm]x J / LENGTH_MM, I * moves], (k, 3, 6)
        T = self.tiles
        dw = -(R[T] @ _skew(self.arms) @ J[T]) / LENGTH_MM
        block = np.concatenate([dw, self.moves[:, None, None] * np.eye(3)[None]], axis=2)
        cols = np.concatenate([3 * T[:, None] + np.arange(3), 3 * m + 3 * T[:, None] + np.arange(3)], axis=1)  # (k, 6)
        bf, bg = block[:S], block[S : 2 * S]
        ba, bb, bn = block[2 * S : 2 * S + K], block[2 * S + K : 2 * S + 2 * K], block[2 * S + 2 * K :]
        cf, cg = cols[:S], cols[S : 2 * S]
        ca, cb = cols[2 * S : 2 * S + K], cols[2 * S + K : 2 * S + 2 * K]
        strong, weak = ~self.weak, self.weak
        # strong fibres: 3 rows each, d = x_f - x_g
        k = int(strong.sum())
        strong_vals = np.concatenate([bf[strong], -bg[strong]], axis=2).reshape(3 * k, 12)
        strong_cols = np.repeat(np.concatenate([cf[strong], cg[strong]], axis=1), 3, axis=0)
        # weak fibres: one row, d(span)/d(d) = d / root
        gap = d[weak]
        unit = gap / np.sqrt(np.einsum("si,si->s", gap, gap) + FIBRE_EPS_MM**2)[:, None]
        weak_vals = np.concatenate([np.einsum("si,sij->sj", unit, bf[weak]), -np.einsum("si,sij->sj", unit, bg[weak])], axis=1)
        weak_cols = np.concatenate([cf[weak], cg[weak]], axis=1)
        # contacts (active ones only): sqrt(kc) (n_b . x_a - n_b . x_b + (x_a - x_b) . n_b')
        active = np.einsum("ki,ki->k", xa - xb, nb) < 0
        q = np.sqrt(CONTACT_STIFFNESS) * active[:, None]
        on_a = q * np.einsum("ki,kij->kj", nb, ba)
        on_b = q * (np.einsum("ki,kij->kj", -nb, bb) + np.einsum("ki,kij->kj", xa - xb, bn))
        values = np.concatenate([strong_vals, weak_vals, np.concatenate([on_a, on_b], axis=1)])
        columns = np.concatenate([strong_cols, weak_cols, np.concatenate([ca, cb], axis=1)])
        rows = len(values)
        return csr_matrix((values.ravel(), columns.ravel(), np.arange(0, 12 * rows + 1, 12)), shape=(self.n_residuals, 6 * m))


def solve_residuals(residuals: Residuals, x0: np.ndarray, max_iterations: int, report: ProgressCallback) -> tuple[np.ndarray, int, bool, float]:
    """Minimise |r|^2 / 2 by Levenberg-Marquardt with sparse direct steps
    ``(J^T J + mu diag(J^T J) + mu 1e-9 I) dx = -J^T r`` (the damping also absorbs the free
    global rigid motion). Returns (x, iterations, converged, energy)."""
    from scipy.sparse import diags
    from scipy.sparse.linalg import spsolve

    x = x0.copy()
    r = residuals.residuals(x)
    cost = 0.5 * float(r @ r)
    mu = 1e-3
    for iteration in range(1, max_iterations + 1):
        J = residuals.jacobian(x)
        g = J.T @ r
        if np.abs(g).max() < 1e-10:
            return x, iteration, True, cost
        H = (J.T @ J).tocsc()
        scale = H.diagonal()
        while True:
            step = spsolve(H + diags(mu * scale + mu * 1e-9 + 1e-12, format="csc"), -g)
            trial = x + step
            r_new = residuals.residuals(trial)
            new = 0.5 * float(r_new @ r_new)
            if new <= cost:
                break
            mu *= 4.0
            if mu > 1e12:
                return x, iteration, False, cost
        x, r, decrease, cost = trial, r_new, cost - new, new
        mu = max(mu / 3.0, 1e-12)
        report(0.05 + 0.85 * iteration / max_iterations, f"energy {cost:.3g}")
        if np.abs(step).max() < STEP_TOLERANCE_MM or decrease <= 1e-15 * max(cost, 1e-30):
            return x, iteration, True, cost
    return x, max_iterations, False, cost


def predict_layout(
    layout: Layout,
    profile: Profile,
    shrink_rate: float | None = None,
    max_iterations: int = 200,
    seed: int = 0,
    progress: ProgressCallback | None = None,
) -> Prediction:
    """Simulate heating ``layout`` printed with ``profile`` and predict the folded shell.

    ``shrink_rate`` defaults to the material's rate at the heat temperature (no safety margin:
    this is the expected outcome, not a design limit). Tile thickness, connector width and
    thickness come from ``profile.process`` (mm). Returns a :class:`Prediction`; see the module
    docstring for the model.

    Example
    -------
    >>> p = predict_layout(load_layout("layout.json"), resolve_profile("x1-polyterra"))  # shrinks 0.04: too little
    >>> [o.linkage for o in p.open_linkages][:3], len(p.open_linkages)
    ([0, 1, 2], 315)
    """
    report = progress or no_progress
    rate = profile.material.shrink_rate_at(profile.heat_temperature_c()) if shrink_rate is None else float(shrink_rate)
    if not 0.0 <= rate < 1.0:
        raise LayoutError(f"shrink rate {rate:g} is outside 0 <= rate < 1")
    V, F = layout.vertex_array(), layout.face_array()
    link_f, link_v, kept = layout.linkage_arrays()
    m = len(F)
    terms, needed, flat_b = build_terms(layout, rate, profile.process)
    c = V[F].mean(axis=1)
    # start at the target pose, each tile perturbed by a reproducible ~1 degree / 0.2 mm, so the
    # minimiser has to pull every tile into place
    rng = np.random.default_rng(seed)
    start = np.concatenate([rng.normal(scale=np.radians(1.0), size=3 * m) * LENGTH_MM, rng.normal(scale=0.2, size=3 * m)])
    report(0.05, "heating")
    x, iterations, converged, energy = solve_residuals(Residuals(terms, c), start, max_iterations, report)
    aligned, errors = aligned_corners(V, F, x)
    w, tau = x[: 3 * m].reshape(-1, 3) / LENGTH_MM, x[3 * m :].reshape(-1, 3)
    R = rotations(w)[0]

    # simulated gap of each retained linkage: mean exit-point distance of its 4 fibres
    S = 4 * int(kept.sum())
    ends = np.einsum("skij,skj->ski", R[terms.spring_t[:S]], terms.spring_p[:S] - c[terms.spring_t[:S]]) + (c + tau)[terms.spring_t[:S]]
    span = np.linalg.norm(ends[:, 0] - ends[:, 1], axis=1).reshape(4, -1).mean(axis=0)
    retained = np.flatnonzero(kept)
    is_open = needed[retained] > rate + 1e-12
    open_list = [
        OpenLinkage(
            linkage=int(link),
            faces=(int(link_f[link, 0]), int(link_f[link, 1])),
            vertices=(int(link_v[link, 0]), int(link_v[link, 1])),
            needed_shrink=float(needed[link]),
            gap_mm=float((needed[link] - rate) * flat_b[link]),
            simulated_gap_mm=float(gap),
        )
        for link, gap in zip(retained[is_open], span[is_open])
    ]
    metrics = PredictionMetrics(
        mean_mm=float(errors.mean()),
        max_mm=float(errors.max()),
        shrink_rate=rate,
        tiles=m,
        linkages=len(link_f),
        retained=int(kept.sum()),
        closed=int(kept.sum()) - len(open_list),
        open=len(open_list),
        needed_shrink_max=float(np.nanmax(needed)) if retained.size else 0.0,
        iterations=iterations,
        converged=converged,
        energy=energy,
    )
    report(1.0, f"mean {metrics.mean_mm:.2f} mm, {len(open_list)} open")
    return Prediction(
        corners_mm=aligned, errors_mm=errors, needed_shrink=needed, flat_connector_mm=flat_b, open_linkages=open_list,
        metrics=metrics, state=x
    )


def aligned_corners(V: np.ndarray, F: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The tile corners (m, 3, 3) mm of the tile poses ``x`` (the solver's state), best rigidly
    aligned onto their target positions, and each corner's distance to it (m, 3) mm."""
    m = len(F)
    c = V[F].mean(axis=1)
    w, tau = x[: 3 * m].reshape(-1, 3) / LENGTH_MM, x[3 * m :].reshape(-1, 3)
    corners = np.einsum("kij,kpj->kpi", rotations(w)[0], V[F] - c[:, None]) + (c + tau)[:, None]
    Ra, ca, cb = _kabsch(corners.reshape(1, -1, 3), V[F].reshape(1, -1, 3))
    aligned = (corners.reshape(-1, 3) - ca[0]) @ Ra[0].T + cb[0]
    return aligned.reshape(m, 3, 3), np.linalg.norm(aligned - V[F].reshape(-1, 3), axis=1).reshape(m, 3)


def save_folded(prediction: Prediction, path: str | os.PathLike) -> None:
    """Write the predicted folded tiles (mid-surface triangles, aligned to the target, mm) as a
    mesh file (STL, OBJ, PLY, ... by extension), atomically.

    Example
    -------
    >>> save_folded(predict_layout(load_layout("layout.json"), resolve_profile("x1-pla")), "folded.stl")
    >>> Path("folded.stl").stat().st_size > 0
    True
    """
    import trimesh

    suffix = os.fspath(path).rsplit(".", 1)[-1].lower() if "." in os.path.basename(os.fspath(path)) else ""
    if suffix not in FOLDED_FORMATS:
        raise MeshError(f"{path}: unsupported output format {suffix!r}; use one of {', '.join(FOLDED_FORMATS)}")
    m = len(prediction.corners_mm)
    mesh = trimesh.Trimesh(prediction.corners_mm.reshape(-1, 3), np.arange(3 * m).reshape(m, 3), process=False)
    with atomic_path(path) as tmp:
        mesh.export(tmp, file_type=suffix)
