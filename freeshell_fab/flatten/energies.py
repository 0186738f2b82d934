"""The flattening energies (paper eqs. 2-5) and their analytic gradients.

All three terms have one form: a sum over corner pairs (a, b) of ``w (|X_a - X_b| - t)^2 / E^2``
(E = the mesh's mean edge length, which makes the energy dimensionless):

- E_rigid (eq. 2): the three corner pairs of every tile, target = 3D edge length x magnification;
- E_gap (eq. 3): the two copies of the shared vertices of every retained linkage (e_im, e_jk),
  target = the linkage's gap x gamma;
- E_fair (eqs. 4-5): the two hypotenuses of every retained linkage, target
  sqrt(edge^2 + gap^2), so the short edges stand at right angles to the shared edge (no shear).
  The paper writes the current long-edge length under the root; we use the 3D edge length, which
  the rigid term makes equal to it, so the target is a constant.

Pure distances cannot tell a tile lying beside its neighbour from one lying ON it (a gap of d on
the wrong side has the same length), and the paper has no term for tiles that only share a
vertex. Two additions keep the layout overlap-free:

- E_cross: each tile's corner opposite the shared edge (its apex) to the two shared-edge corners
  of the neighbour, towards their distance in the pair unfolded flat with the gap between the
  tiles. These distances are sign-sensitive: a tile lying on its neighbour, or rotated into it,
  shortens one of them. One-sided for cut linkages;
- E_sep (one-sided, only shorter distances cost): copies of a cut linkage's vertices at least
  its gap apart, and every other pair of corners copying one vertex at least the mean gap.

:class:`CentroidDistance` adds two terms on tile centroids: E_collide (tiles seen overlapping
kept apart) and E_window (a connector's required shrink held inside [0, rate]), used by the
final polish. :class:`EdgeClearance` keeps corners beyond edge lines: E_bevel a retained
neighbour's edge corners by the bevel gap, E_apart an overlapping tile's corners beyond the
other's separating edge.

The variable vector x is the flattened (m, 3, 2) array of tile corners, in mm; corner ``3 f + k``
is vertex k of tile f. Every function returns (energy, gradient (6 m,)).

Example
-------
>>> from freeshell_fab.flatten.tiles import build_tile_graph
>>> layout = load_layout("layout.json")                 # the example mask, 241 tiles
>>> graph, X = build_tile_graph(layout.vertex_array(), layout.face_array()), layout.tile_array()
>>> retained = layout.linkage_arrays()[2]
>>> terms = PairTerms.rigid(graph) + PairTerms.gap(graph, np.full(graph.n_links, 1.0), retained)
>>> energy, grad = terms(X.ravel())
>>> grad.shape                                  # d energy / d corner coordinate
(1446,)
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from freeshell_fab.flatten.tiles import TileGraph

_TILE_PAIRS = np.array([[0, 1], [1, 2], [2, 0]])


@dataclass(frozen=True)
class PairTerms:
    """A weighted sum of squared length residuals over corner pairs, evaluated vectorised.

    ``a``, ``b`` (P,) corner ids; ``target`` (P,) mm; ``weight`` (P,) (already divided by E^2);
    ``one_sided`` (P,) bool: only a length below its target costs. Terms add with ``+``.
    """

    a: np.ndarray
    b: np.ndarray
    target: np.ndarray
    weight: np.ndarray
    one_sided: np.ndarray
    n_corners: int

    def __add__(self, other: "PairTerms") -> "PairTerms":
        return PairTerms(
            *(np.concatenate([getattr(self, k), getattr(other, k)]) for k in ("a", "b", "target", "weight", "one_sided")),
            n_corners=self.n_corners,
        )

    def restricted(self, moving: np.ndarray) -> "PairTerms":
        """Only the pairs with a corner on a ``moving`` (m,) bool tile: the others are constant
        while those tiles alone move."""
        keep = moving[self.a // 3] | moving[self.b // 3]
        return PairTerms(self.a[keep], self.b[keep], self.target[keep], self.weight[keep], self.one_sided[keep], self.n_corners)

    def scaled(self, factor: float) -> "PairTerms":
        """The same terms with every weight multiplied by ``factor``."""
        return PairTerms(self.a, self.b, self.target, self.weight * factor, self.one_sided, self.n_corners)

    @cached_property
    def _difference(self):
        """Sparse (P, corners) operator with +1 at a and -1 at b: d = D X, grad = D^T g."""
        from scipy.sparse import csr_matrix

        # built from its CSR arrays (two entries a row), and D^T used as the CSC view it is:
        # 4x cheaper to build than from coordinates, and the transposed product is faster too
        P = self.a.size
        D = csr_matrix((np.tile([1.0, -1.0], P), np.column_stack([self.a, self.b]).reshape(-1), np.arange(0, 2 * P + 1, 2)),
                       shape=(P, self.n_corners))
        return D, D.T, bool(self.one_sided.any())

    def __call__(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """Energy and gradient at x (flat corner vector, mm)."""
        D, DT, any_one_sided = self._difference
        d = D @ x.reshape(-1, 2)
        length = np.sqrt(np.einsum("ij,ij->i", d, d))
        r = length - self.target
        if any_one_sided:
            r = np.where(self.one_sided, np.minimum(r, 0.0), r)
        wr = self.weight * r
        # d|d|/dX_a = d / |d|; r / |d| stays finite for target 0 (welded copies) as |d| -> 0
        gd = d * (2.0 * wr / np.maximum(length, 1e-12))[:, None]
        return float(np.dot(wr, r)), (DT @ gd).reshape(-1)

    @staticmethod
    def empty(n_corners: int) -> "PairTerms":
        z = np.zeros(0, dtype=np.int64)
        return PairTerms(z, z, np.zeros(0), np.zeros(0), np.zeros(0, dtype=bool), n_corners)

    @staticmethod
    def rigid(graph: TileGraph, magnification: float = 1.0, weight: float = 1.0) -> "PairTerms":
        """E_rigid: tile edges towards their 3D length x ``magnification``."""
        m = graph.n_tiles
        base = 3 * np.arange(m)[:, None]
        a, b = (base + _TILE_PAIRS[:, 0]).reshape(-1), (base + _TILE_PAIRS[:, 1]).reshape(-1)
        target = graph.tile_edges_mm.reshape(-1) * magnification
        w = np.full(a.size, weight / graph.mean_edge_mm**2)
        return PairTerms(a, b, target, w, np.zeros(a.size, dtype=bool), 3 * m)

    @staticmethod
    def gap(graph: TileGraph, gap_mm: np.ndarray, links: np.ndarray, gamma: float = 1.0, weight: float = 1.0) -> "PairTerms":
        """E_gap: both short edges of the selected linkages towards ``gap_mm x gamma``."""
        c = graph.copies[links].reshape(-1, 2)
        target = np.repeat(np.broadcast_to(gap_mm, (graph.n_links,))[links] * gamma, 2)
        w = np.full(c.shape[0], weight / graph.mean_edge_mm**2)
        return PairTerms(c[:, 0], c[:, 1], target, w, np.zeros(c.shape[0], dtype=bool), 3 * graph.n_tiles)

    @staticmethod
    def fair(graph: TileGraph, gap_mm: np.ndarray, links: np.ndarray, weight: float = 1.0) -> "PairTerms":
        """E_fair: both hypotenuses of the selected linkages towards sqrt(edge^2 + gap^2)."""
        c = graph.diagonals[links].reshape(-1, 2)
        gap = np.broadcast_to(gap_mm, (graph.n_links,))[links]
        target = np.repeat(np.sqrt(graph.edge_mm[links] ** 2 + gap**2), 2)
        w = np.full(c.shape[0], weight / graph.mean_edge_mm**2)
        return PairTerms(c[:, 0], c[:, 1], target, w, np.zeros(c.shape[0], dtype=bool), 3 * graph.n_tiles)

    @staticmethod
    def cross(graph: TileGraph, gap_mm: np.ndarray, links: np.ndarray, weight: float = 1.0, one_sided: bool = False) -> "PairTerms":
        """E_cross: each apex to both shared-edge copies of the other tile, towards their distance
        in the unfolded pair with the gap (a corner of g poking into f shortens one of them)."""
        gap = np.broadcast_to(gap_mm, (graph.n_links,))[links]
        E = graph.edge_mm[links]
        pairs, targets = [], []
        for side, other in ((0, 1), (1, 0)):
            p, h = graph.apex_along_mm[links, side], graph.apex_height_mm[links, side]
            up = h + gap
            pairs += [np.stack([graph.apexes[links, side], graph.copies[links, 0, other]], 1),
                      np.stack([graph.apexes[links, side], graph.copies[links, 1, other]], 1)]
            targets += [np.sqrt(p**2 + up**2), np.sqrt((E - p) ** 2 + up**2)]
        c, target = np.concatenate(pairs), np.concatenate(targets)
        w = np.full(len(c), weight / graph.mean_edge_mm**2)
        return PairTerms(c[:, 0], c[:, 1], target, w, np.full(len(c), one_sided), 3 * graph.n_tiles)

    @staticmethod
    def fan(graph: TileGraph, min_gap_mm: float, weight: float = 1.0) -> "PairTerms":
        """E_sep on the fan pairs: corners copying one vertex at least ``min_gap_mm`` apart."""
        c = graph.fan_pairs
        return PairTerms(c[:, 0], c[:, 1], np.full(len(c), min_gap_mm), np.full(len(c), weight / graph.mean_edge_mm**2),
                         np.ones(len(c), dtype=bool), 3 * graph.n_tiles)

    @staticmethod
    def separation(graph: TileGraph, gap_mm: np.ndarray, links: np.ndarray, weight: float = 1.0) -> "PairTerms":
        """E_sep: the copies of the selected (cut) linkages at least ``gap_mm`` apart."""
        c = graph.copies[links].reshape(-1, 2)
        target = np.repeat(np.broadcast_to(gap_mm, (graph.n_links,))[links], 2)
        w = np.full(c.shape[0], weight / graph.mean_edge_mm**2)
        return PairTerms(c[:, 0], c[:, 1], target, w, np.ones(c.shape[0], dtype=bool), 3 * graph.n_tiles)


def rigid_energy(x: np.ndarray, graph: TileGraph, magnification: float = 1.0) -> tuple[float, np.ndarray]:
    """E_rigid (eq. 2) and its gradient at corners x (6 m,) mm; dimensionless.

    >>> from freeshell_fab.flatten.tiles import build_tile_graph
    >>> layout = load_layout("layout.json")
    >>> e, g = rigid_energy(layout.tile_array().ravel(), build_tile_graph(layout.vertex_array(), layout.face_array()))
    >>> bool(e < 1e-20), g.shape                   # the tiles are exact copies of their triangles
    (True, (1446,))
    """
    return PairTerms.rigid(graph, magnification)(x)


def gap_energy(x: np.ndarray, graph: TileGraph, gap_mm: np.ndarray | float, retained: np.ndarray | None = None, gamma: float = 1.0) -> tuple[float, np.ndarray]:
    """E_gap (eq. 3) over the retained linkages (all if None), gap target(s) in mm."""
    links = np.arange(graph.n_links) if retained is None else np.flatnonzero(retained)
    return PairTerms.gap(graph, np.asarray(gap_mm, dtype=float), links, gamma)(x)


def fair_energy(x: np.ndarray, graph: TileGraph, gap_mm: np.ndarray | float, retained: np.ndarray | None = None) -> tuple[float, np.ndarray]:
    """E_fair (eqs. 4-5) over the retained linkages (all if None), gap target(s) in mm."""
    links = np.arange(graph.n_links) if retained is None else np.flatnonzero(retained)
    return PairTerms.fair(graph, np.asarray(gap_mm, dtype=float), links)(x)


@dataclass(frozen=True)
class CentroidDistance:
    """Tile pairs (K, 2) whose centroid distance should lie in [lower, upper] (K,) mm; only a
    distance outside the window costs. ``weight`` (K,) already divided by E^2; ``n_corners`` = 3 m.
    Terms add with ``+``.

    Two uses: E_collide (:meth:`between`, tiles found overlapping keep their centroids at least
    the sum of their centroid-to-edge distances plus the gap apart: closer than that, their
    inner discs and so the tiles overlap) and E_window (:meth:`window`, a connector's required
    shrink 1 - chord / distance held inside [0, rate])."""

    pairs: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    weight: np.ndarray
    n_corners: int

    @staticmethod
    def between(graph: TileGraph, pairs: np.ndarray, gap_mm: float, weight: float = 1.0) -> "CentroidDistance":
        """E_collide for the tile pairs, from each tile's centroid-to-edge distance."""
        c = graph.canonical.mean(axis=1, keepdims=True)
        e = graph.canonical[:, [1, 2, 0]] - graph.canonical
        rel = c - graph.canonical
        reach = np.abs(e[..., 0] * rel[..., 1] - e[..., 1] * rel[..., 0]) / np.linalg.norm(e, axis=2)
        inner = reach.min(axis=1)
        pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        lower = inner[pairs[:, 0]] + inner[pairs[:, 1]] + gap_mm
        return CentroidDistance(pairs, lower, np.full(len(pairs), np.inf), np.full(len(pairs), weight / graph.mean_edge_mm**2),
                                3 * graph.n_tiles)

    @staticmethod
    def window(graph: TileGraph, links: np.ndarray, low_shrink: float | np.ndarray, high_shrink: float | np.ndarray, weight: float = 1.0,
               min_flat_mm: np.ndarray | None = None) -> "CentroidDistance":
        """E_window for the selected linkages: required shrink in [low_shrink, high_shrink] (each a
        number or one per linkage, (L,)), and the centroid distance at least ``min_flat_mm`` (L,) mm
        where given (the bevel clearance)."""
        chord = graph.chord_mm[links]
        low, high = (np.broadcast_to(np.asarray(v, dtype=float), (graph.n_links,))[links] for v in (low_shrink, high_shrink))
        lower = chord / (1.0 - low)
        if min_flat_mm is not None:
            lower = np.maximum(lower, min_flat_mm[links])
        return CentroidDistance(graph.link_faces[links], lower, chord / (1.0 - high),
                                np.full(len(links), weight / graph.mean_edge_mm**2), 3 * graph.n_tiles)

    def restricted(self, moving: np.ndarray) -> "CentroidDistance":
        """Only the pairs with a ``moving`` (m,) bool tile."""
        keep = moving[self.pairs].any(axis=1)
        return CentroidDistance(self.pairs[keep], self.lower[keep], self.upper[keep], self.weight[keep], self.n_corners)

    def __add__(self, other: "CentroidDistance") -> "CentroidDistance":
        return CentroidDistance(*(np.concatenate([getattr(self, k), getattr(other, k)]) for k in ("pairs", "lower", "upper", "weight")),
                                n_corners=self.n_corners)

    @cached_property
    def _difference(self):
        """Sparse (K, corners) operator with +1/3 at the corners of tile f, -1/3 at those of g:
        c_f - c_g = C X, corner gradient = C^T g (one sparse product instead of means and
        bincounts on every evaluation)."""
        from scipy.sparse import csr_matrix

        K = len(self.pairs)
        corners = (3 * self.pairs[:, :, None] + np.arange(3)).reshape(-1)
        signs = np.tile(np.repeat([1.0, -1.0], 3) / 3.0, K)
        C = csr_matrix((signs, corners, np.arange(0, 6 * K + 1, 6)), shape=(K, self.n_corners))
        return C, C.T

    def __call__(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """Energy and gradient at corners x (6 m,) mm."""
        C, CT = self._difference
        d = C @ x.reshape(-1, 2)
        length = np.sqrt(np.einsum("ij,ij->i", d, d))
        r = np.minimum(length - self.lower, 0.0) + np.maximum(length - self.upper, 0.0)
        gd = d * (2.0 * self.weight * r / np.maximum(length, 1e-12))[:, None]
        return float(np.dot(self.weight, r * r)), (CT @ gd).reshape(-1)


def edge_lines(graph: TileGraph, links: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each selected linkage, both tiles' shared edges as lines and the other tile's two
    copies of that edge as points: lines (4 K, 3) corner ids (a, b, apex of the line's tile),
    points (4 K,) corner ids; entry k belongs to linkage ``links[k % K]``."""
    c, apex = graph.copies[links], graph.apexes[links]
    lines, points = [], []
    for side, other in ((0, 1), (1, 0)):
        line = np.stack([c[:, 0, side], c[:, 1, side], apex[:, side]], axis=1)
        for end in (0, 1):
            lines.append(line)
            points.append(c[:, end, other])
    return np.concatenate(lines), np.concatenate(points)


def signed_edge_distances(P: np.ndarray, lines: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Distance (K,) mm of each point beyond its line, positive on the side away from the line's
    apex (outside that tile). P (corners, 2) mm; lines (K, 3) corner ids (a, b, apex); points (K,)
    corner ids."""
    a, b, o, q = P[lines[:, 0]], P[lines[:, 1]], P[lines[:, 2]], P[points]
    ex, ey = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    outward = np.sign((a[:, 0] - o[:, 0]) * ey - (a[:, 1] - o[:, 1]) * ex)
    return outward * ((q[:, 0] - a[:, 0]) * ey - (q[:, 1] - a[:, 1]) * ex) / np.maximum(np.hypot(ex, ey), 1e-12)


@dataclass(frozen=True)
class EdgeClearance:
    """E_bevel: every corner of a retained neighbour at least its linkage's bevel gap beyond the
    tile's shared edge (one-sided, squared, weight already divided by E^2).

    The connector length alone cannot see two tiles turned against each other: one end of the
    shared edge then comes closer than the bevels t tan(phi/2) allow while the centroids stay
    apart. This measures what the plate stage checks: each of the neighbour's two edge corners
    against the tile's edge line, both ways. ``lines`` (K, 3), ``points`` (K,) from
    :func:`edge_lines`; ``target`` (K,) mm.
    """

    lines: np.ndarray
    points: np.ndarray
    target: np.ndarray
    weight: np.ndarray
    n_corners: int

    @staticmethod
    def of(graph: TileGraph, links: np.ndarray, clearance_mm: np.ndarray, weight: float = 1.0) -> "EdgeClearance":
        """E_bevel for the selected linkages, each at least ``clearance_mm`` (L,) mm apart."""
        lines, points = edge_lines(graph, links)
        target = np.tile(np.asarray(clearance_mm, dtype=float)[links], 4)
        return EdgeClearance(lines, points, target, np.full(len(points), weight / graph.mean_edge_mm**2), 3 * graph.n_tiles)

    @staticmethod
    def apart(graph: TileGraph, lines: np.ndarray, points: np.ndarray, clearance_mm: float, weight: float = 1.0) -> "EdgeClearance":
        """E_apart: for each pair, the three corners ``points`` (K, 3) of one tile at least
        ``clearance_mm`` beyond the separating edge ``lines`` (K, 3) of the other."""
        return EdgeClearance(np.repeat(lines, 3, axis=0), points.reshape(-1), np.full(points.size, float(clearance_mm)),
                             np.full(points.size, weight / graph.mean_edge_mm**2), 3 * graph.n_tiles)

    def __add__(self, other: "EdgeClearance") -> "EdgeClearance":
        return EdgeClearance(*(np.concatenate([getattr(self, k), getattr(other, k)]) for k in ("lines", "points", "target", "weight")),
                             n_corners=self.n_corners)

    def restricted(self, moving: np.ndarray) -> "EdgeClearance":
        """Only the entries with a corner on a ``moving`` (m,) bool tile."""
        keep = moving[self.lines[:, 0] // 3] | moving[self.points // 3]
        return EdgeClearance(self.lines[keep], self.points[keep], self.target[keep], self.weight[keep], self.n_corners)

    def __call__(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """Energy and gradient at corners x (6 m,) mm. Only the few entries closer than their
        target cost, so the gradient is formed for those alone."""
        P = x.reshape(-1, 2)
        s = signed_edge_distances(P, self.lines, self.points)
        short = np.flatnonzero(s < self.target)
        grad = np.zeros_like(P)
        if short.size == 0:
            return 0.0, grad.reshape(-1)
        lines, points, r = self.lines[short], self.points[short], s[short] - self.target[short]
        a, b, o, q = P[lines[:, 0]], P[lines[:, 1]], P[lines[:, 2]], P[points]
        e, w = b - a, q - a
        length = np.maximum(np.linalg.norm(e, axis=1), 1e-12)
        outward = np.sign((a[:, 0] - o[:, 0]) * e[:, 1] - (a[:, 1] - o[:, 1]) * e[:, 0])
        cross = w[:, 0] * e[:, 1] - w[:, 1] * e[:, 0]
        # s = outward (w x e) / |e|: ds/dq = n, ds/db = ds/de, ds/da = -n - ds/de
        n = (outward / length)[:, None] * np.stack([e[:, 1], -e[:, 0]], axis=1)
        ds_de = outward[:, None] * (np.stack([-w[:, 1], w[:, 0]], axis=1) / length[:, None] - (cross / length**3)[:, None] * e)
        g = (2.0 * self.weight[short] * r)[:, None]
        ids = np.concatenate([points, lines[:, 0], lines[:, 1]])
        parts = np.concatenate([g * n, g * (-n - ds_de), g * ds_de])
        for k in range(2):
            grad[:, k] = np.bincount(ids, parts[:, k], len(P))
        return float(np.dot(self.weight[short], r * r)), grad.reshape(-1)


@dataclass(frozen=True)
class Energy:
    """A sum of energy terms, each ``term(x) -> (energy, gradient)``."""

    terms: tuple

    def restricted(self, moving: np.ndarray) -> "Energy":
        """The same sum with each term :meth:`restricted` to the ``moving`` (m,) bool tiles."""
        return Energy(tuple(term.restricted(moving) for term in self.terms))

    def __call__(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        energy, grad = self.terms[0](x)
        for term in self.terms[1:]:
            e, g = term(x)
            energy, grad = energy + e, grad + g
        return energy, grad
