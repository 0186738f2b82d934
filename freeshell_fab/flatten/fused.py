"""The flattening energies fused into one evaluation: the fast path of :mod:`~freeshell_fab.flatten.energies`.

The terms of :mod:`~freeshell_fab.flatten.energies` stay the readable reference (each its own
sparse product); the solver runs this form, which the tests hold to the reference to 1e-10.
Every term becomes one of two kinds over a point set of the tile corners (``3 f + k``) followed
by the tile centroids (``3 m + f``):

- a distance window on a point pair: ``w (min(l - lower, 0) + max(l - upper, 0))^2`` with
  ``l = |Q_a - Q_b|``,
  which is E_rigid/E_gap/E_fair/E_cross (lower = upper = target), E_sep and the one-sided terms
  (upper = inf) and E_collide/E_window (centroid pairs, their window);
- an edge clearance (E_bevel, E_apart): a corner at least ``target`` beyond a tile's edge line.

One call forms all pairs' differences with one sparse product, their residuals with a handful
of whole-array operations on buffers kept between calls, and the gradient with the transposed
product; the edge clearances likewise, with the gradient formed only for the few that are
short. A move of a few tiles (the polish) gets its own small problem (:meth:`for_tiles`).

The loops themselves are compiled (``_fused.c``, built with the package; the numpy form here is
the same evaluation where it could not be built). Measured (``bench/flatten.py --quick``, AMD
EPYC, 2 cores): on the paper models the compiled loops take 15-26 us an evaluation of the
contraction terms against 64-90 us for the numpy form and 88-132 us for the reference (5.0-5.8x),
and 18-33 us of the polish terms against 115-200 and 205-380 us (9.8-11.6x): numpy's gathers,
scatters and per-call dispatch were most of its cost. Where the unknowns are tile poses,
:meth:`FusedEnergy.on_poses` maps poses to corners and the corner gradient back in the same
compiled call. A numba kernel of the pair loop was measured first: 4.6-5.1x the reference, but
importing numba and loading its cached kernel cost 0.65 s of CPU per process, more than a whole
paper-model flattening; the C extension loads in well under a millisecond.

Example
-------
>>> from freeshell_fab.flatten.tiles import build_tile_graph
>>> layout = load_layout("layout.json")
>>> graph, X = build_tile_graph(layout.vertex_array(), layout.face_array()), layout.tile_array()
>>> gap = PairTerms.gap(graph, np.full(graph.n_links, 1.0), layout.linkage_arrays()[2])
>>> reference = Energy((PairTerms.rigid(graph) + gap,))
>>> energy = FusedEnergy.of(reference, graph.n_tiles)
>>> (value, grad), (value_ref, grad_ref) = energy(X.ravel()), reference(X.ravel())
>>> bool(abs(value - value_ref) <= 1e-10 * value_ref)
True
>>> bool(np.abs(grad - grad_ref).max() <= 1e-10 * np.abs(grad_ref).max())
True
>>> local, tiles = energy.for_tiles(np.arange(graph.n_tiles) < 10)   # only these vary: tiles[:10]
>>> shape = graph.canonical[tiles[:10]]
>>> fun = local.on_poses(RigidPoses(shape), X[tiles])  # poses (3 k,) -> (energy, gradient)
>>> fun(RigidPoses(shape).fit(X[tiles[:10]]).ravel())[1].shape
(30,)
"""

from __future__ import annotations

import numpy as np

from freeshell_fab.flatten.energies import CentroidDistance, EdgeClearance, Energy, PairTerms
from freeshell_fab.flatten.rigid import RigidPoses

try:
    from freeshell_fab.flatten._fused import Kernel as _Kernel
except ImportError:  # not built (no C compiler at install): the numpy form of the same loops
    _Kernel = None

_INT = np.int64
COMPILED = _Kernel is not None


class FusedEnergy:
    """A sum of energy terms on ``n_tiles`` tiles as one function ``x (6 m,) mm -> (energy, gradient)``.

    Pairs (P,): ``a``, ``b`` point ids (corner ``3 f + k`` or centroid ``3 m + f``), ``lower``,
    ``upper`` mm (the window of lengths that costs nothing) and ``weight`` (already divided by
    E^2). Edge clearances (K,): ``lines`` (K, 3) corner ids (a, b, apex), ``points`` (K,) corner
    ids, ``target`` mm, ``edge_weight``. Build it with :meth:`of` from reference terms.
    ``compiled`` picks the compiled loops (default: where they were built, :data:`COMPILED`) or
    the numpy form.
    """

    def __init__(self, n_tiles: int, a: np.ndarray, b: np.ndarray, lower: np.ndarray, upper: np.ndarray, weight: np.ndarray,
                 lines: np.ndarray, points: np.ndarray, target: np.ndarray, edge_weight: np.ndarray, compiled: bool | None = None):
        if compiled and _Kernel is None:
            raise RuntimeError("the compiled flattening energy was not built (freeshell_fab/flatten/_fused.c): reinstall with a C compiler")
        self.compiled = COMPILED if compiled is None else bool(compiled)
        self.n_tiles = int(n_tiles)
        a, b = np.asarray(a, dtype=_INT), np.asarray(b, dtype=_INT)
        # pairs in the order of their first point: gathers and scatters then walk the points
        # once instead of once a term (16k faces: 6.6-7.6 -> 5.8-6.0 ms an evaluation, loaded machine)
        order = np.argsort(np.minimum(a, b), kind="stable")
        self.a, self.b = a[order], b[order]
        self.lower, self.upper = np.asarray(lower, dtype=float)[order], np.asarray(upper, dtype=float)[order]
        self.weight = np.asarray(weight, dtype=float)[order]
        self.lines, self.points = np.asarray(lines, dtype=_INT).reshape(-1, 3), np.asarray(points, dtype=_INT)
        self.target, self.edge_weight = np.asarray(target, dtype=float), np.asarray(edge_weight, dtype=float)
        n_corners = 3 * self.n_tiles
        self._centroids = bool(self.a.size) and bool(max(self.a.max(), self.b.max()) >= n_corners)
        self._n_points = n_corners + (self.n_tiles if self._centroids else 0)
        if self.compiled:
            self._kernel = _Kernel(self.n_tiles, self.a, self.b, self.lower, self.upper, self.weight, np.ascontiguousarray(self.lines),
                                   self.points, self.target, self.edge_weight)
        else:
            self._kernel = None
            self._prepare_numpy()

    def _prepare_numpy(self) -> None:
        """The sparse products and buffers of the numpy form."""
        P, n = self.a.size, self._n_points
        # each pair's difference Q_a - Q_b as one sparse product on the interleaved point vector,
        # rows [d_x (P), d_y (P)], and the gradient scatter as its transpose: one product each for
        # all the terms (np.take and np.bincount cost about as much: 499k against 554k
        # instructions a call on the hyperboloid, the bincount alone 2 ns an entry)
        self._difference = _differences(np.concatenate([2 * self.a, 2 * self.a + 1]), np.concatenate([2 * self.b, 2 * self.b + 1]), 2 * n)
        self._scatter = self._difference.T
        self._square, self._length, self._r, self._wr = np.empty(2 * P), np.empty(P), np.empty(P), np.empty(P)
        self._points = np.empty(2 * n)
        # an edge clearance's edge e = b - a, arm w = q - a and f = a - apex as one sparse
        # product, rows [e_x, e_y, w_x, w_y, f_x, f_y] (K each); its transpose maps the
        # gradient on (e, w) back to the corners
        K = self.points.size
        a_, b_, o_, q_ = (2 * self.lines[:, 0], 2 * self.lines[:, 1], 2 * self.lines[:, 2], 2 * self.points)
        ends = [(b_, a_), (q_, a_), (a_, o_)]
        plus = np.concatenate([p + c for p, _ in ends for c in (0, 1)])
        minus = np.concatenate([m + c for _, m in ends for c in (0, 1)])
        self._edge_difference = _differences(plus, minus, 2 * n)
        self._edge_scatter = _differences(plus[: 4 * K], minus[: 4 * K], 2 * n).T
        self._edge_grad = np.zeros(4 * K)

    @classmethod
    def of(cls, terms, n_tiles: int, compiled: bool | None = None) -> "FusedEnergy":
        """Fuse reference terms: a :class:`PairTerms`, :class:`CentroidDistance`,
        :class:`EdgeClearance`, an :class:`Energy` of them, or a sequence of any of these."""
        pairs, edges = [], []
        for term in _leaves(terms):
            if isinstance(term, PairTerms):
                pairs.append((term.a, term.b, term.target, np.where(term.one_sided, np.inf, term.target), term.weight))
            elif isinstance(term, CentroidDistance):
                base = 3 * n_tiles
                pairs.append((base + term.pairs[:, 0], base + term.pairs[:, 1], term.lower, term.upper, term.weight))
            elif isinstance(term, EdgeClearance):
                edges.append((term.lines, term.points, term.target, term.weight))
            else:
                raise TypeError(f"cannot fuse a {type(term).__name__}")
        a, b, lower, upper, weight = (np.concatenate([p[k] for p in pairs]) if pairs else np.zeros(0) for k in range(5))
        lines, points, target, edge_weight = (np.concatenate([e[k] for e in edges]) if edges else np.zeros((0, 3) if k == 0 else 0)
                                              for k in range(4))
        return cls(n_tiles, a, b, lower, upper, weight, lines, points, target, edge_weight, compiled)

    def _tile_of(self, ids: np.ndarray) -> np.ndarray:
        """Tile of each point id (corner or centroid)."""
        n_corners = 3 * self.n_tiles
        return np.where(ids < n_corners, ids // 3, ids - n_corners)

    def for_tiles(self, moving: np.ndarray) -> tuple["FusedEnergy", np.ndarray]:
        """The terms that a move of the ``moving`` (m,) bool tiles can change, on their own tiles.

        Output: (energy on the local tiles, ``tiles`` (k',) their global ids): the moving tiles
        first (in order), then the fixed tiles those terms reach, whose corners the caller keeps
        constant. The energy differs from the whole one by a constant; its gradient on the moving
        tiles is the same."""
        moving = np.asarray(moving, dtype=bool)
        pa, pb = self._tile_of(self.a), self._tile_of(self.b)
        keep = moving[pa] | moving[pb]
        el, ep = self.lines[:, 0] // 3, self.points // 3
        keep_edge = moving[el] | moving[ep]
        touched = np.zeros(self.n_tiles, dtype=bool)
        touched[np.concatenate([pa[keep], pb[keep], el[keep_edge], ep[keep_edge]])] = True
        tiles = np.concatenate([np.flatnonzero(moving), np.flatnonzero(touched & ~moving)])
        local = np.full(self.n_tiles, -1, dtype=_INT)
        local[tiles] = np.arange(len(tiles))
        k, n_corners = len(tiles), 3 * self.n_tiles

        def renumber(ids: np.ndarray) -> np.ndarray:
            corner = ids < n_corners
            return np.where(corner, 3 * local[np.where(corner, ids // 3, 0)] + ids % 3,
                            3 * k + local[np.where(corner, 0, ids - n_corners)])

        fused = FusedEnergy(k, renumber(self.a[keep]), renumber(self.b[keep]), self.lower[keep], self.upper[keep], self.weight[keep],
                            renumber(self.lines[keep_edge].reshape(-1)).reshape(-1, 3), renumber(self.points[keep_edge]),
                            self.target[keep_edge], self.edge_weight[keep_edge], self.compiled)
        return fused, tiles

    def on_poses(self, poses: RigidPoses, corners: np.ndarray):
        """The energy as a function of the poses of the first k tiles, the others held at ``corners``.

        Input: ``poses`` the :class:`RigidPoses` of tiles ``0 .. k-1``, ``corners`` (n, 3, 2) mm of
        all the tiles (those of the first k are not read). Output: ``fun(p (3 k,)) -> (energy,
        gradient (3 k,))``, p as in :class:`RigidPoses` (angle rad, x mm, y mm per tile)."""
        k = len(poses.local)
        if self._kernel is not None:
            local, fixed = np.ascontiguousarray(poses.local, dtype=float).ravel(), np.ascontiguousarray(corners, dtype=float).ravel()
            kernel = self._kernel

            def compiled(flat: np.ndarray) -> tuple[float, np.ndarray]:
                grad = np.empty(3 * k)
                return kernel.poses(np.ascontiguousarray(flat, dtype=float), local, fixed, grad), grad

            return compiled
        X = np.array(corners, dtype=float)

        def fun(flat: np.ndarray) -> tuple[float, np.ndarray]:
            p = flat.reshape(-1, 3)
            X[:k] = poses.corners(p)
            value, grad = self(X.reshape(-1))
            return value, poses.pull_back(p, X[:k], grad.reshape(X.shape)[:k]).ravel()

        return fun

    def __call__(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """Energy and gradient (6 m,) at tile corners x (6 m,) mm."""
        n_corner_values = 6 * self.n_tiles
        if self._kernel is not None:
            grad = np.empty(n_corner_values)
            return self._kernel.corners(np.ascontiguousarray(x, dtype=float), grad), grad
        Q = self._points  # interleaved (x, y) per point: corners, then centroids
        Q[:n_corner_values] = x
        if self._centroids:
            X = Q[:n_corner_values].reshape(-1, 6)
            C = Q[n_corner_values:].reshape(-1, 2)
            np.add(X[:, 0:2], X[:, 2:4], out=C)
            C += X[:, 4:6]
            C *= 1.0 / 3.0
        energy, grad = 0.0, None
        P = self.a.size
        if P:
            square, length, r, wr = self._square, self._length, self._r, self._wr
            d = self._difference @ Q  # [d_x, d_y]
            np.multiply(d, d, out=square)
            np.add(square[:P], square[P:], out=length)
            np.sqrt(length, out=length)
            # the residual, how far outside its window: min(l - lower, 0) + max(l - upper, 0),
            # which also holds a window whose lower end lies above its upper one
            np.subtract(length, self.lower, out=r)
            np.minimum(r, 0.0, out=r)
            np.subtract(length, self.upper, out=wr)
            np.maximum(wr, 0.0, out=wr)
            r += wr
            np.multiply(self.weight, r, out=wr)
            energy = float(np.dot(wr, r))
            # d|d|/dQ_a = d / |d|; w r / |d| stays finite for target 0 (welded copies) as |d| -> 0
            np.maximum(length, 1e-12, out=length)
            np.divide(wr, length, out=wr)
            wr *= 2.0
            np.multiply(d.reshape(2, P), wr, out=square.reshape(2, P))
            grad = self._scatter @ square
        if self.points.size:
            e, g = self._edges(Q)
            energy += e
            if g is not None:
                grad = g if grad is None else grad + g
        if grad is None:
            return energy, np.zeros(n_corner_values)
        if self._centroids:  # a centroid's gradient goes a third to each of its tile's corners
            grad[:n_corner_values].reshape(-1, 3, 2)[:] += grad[n_corner_values:].reshape(-1, 1, 2) / 3.0
        return energy, grad[:n_corner_values]

    def _edges(self, Q: np.ndarray) -> tuple[float, np.ndarray | None]:
        """E_bevel / E_apart on the flat point vector Q: (energy, gradient on Q or None if none is short)."""
        K = self.points.size
        ex, ey, wx, wy, fx, fy = (self._edge_difference @ Q).reshape(6, K)
        outward = np.sign(fx * ey - fy * ex)
        cross = wx * ey - wy * ex
        length = np.sqrt(ex * ex + ey * ey)
        np.maximum(length, 1e-12, out=length)
        r = outward * cross / length - self.target
        short = np.flatnonzero(r < 0.0)
        if short.size == 0:
            return 0.0, None
        r, ex, ey, wx, wy, cross, outward, length = (v[short] for v in (r, ex, ey, wx, wy, cross, outward, length))
        coef = 2.0 * self.edge_weight[short] * r * outward / length
        # s = outward (w x e) / |e|: ds/dw = outward (e_y, -e_x) / |e|,
        # ds/de = outward ((-w_y, w_x) / |e| - (w x e) e / |e|^3)
        bend = cross / (length * length)
        g = self._edge_grad
        g[:] = 0.0
        g[short] = coef * (-wy - bend * ex)
        g[K + short] = coef * (wx - bend * ey)
        g[2 * K + short] = coef * ey
        g[3 * K + short] = -coef * ex
        return float(np.dot(self.edge_weight[short], r * r)), self._edge_scatter @ g


def _differences(plus: np.ndarray, minus: np.ndarray, columns: int):
    """Sparse (R, columns) matrix whose row r takes x[plus[r]] - x[minus[r]], built from its CSR
    arrays (two entries a row): at 16k faces 8x cheaper than from coordinates. Its transpose
    (the CSC view, no copy) adds a row's value to one and takes it from the other."""
    from scipy.sparse import csr_matrix

    R = plus.size
    indices = np.stack([plus, minus], axis=1).reshape(-1)
    return csr_matrix((np.tile([1.0, -1.0], R), indices, np.arange(0, 2 * R + 1, 2)), shape=(R, columns))


def _leaves(terms):
    """The reference terms inside ``terms`` (an Energy, a sequence, or one term), in order."""
    if isinstance(terms, Energy):
        terms = terms.terms
    if isinstance(terms, (list, tuple)):
        for term in terms:
            yield from _leaves(term)
    else:
        yield terms
