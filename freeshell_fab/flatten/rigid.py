"""Rigid snap: make every tile exactly congruent to its target triangle.

A vectorised 2D Procrustes fit per tile (rotation + translation, no reflection) of the target
triangle laid flat onto the tile's current corners.

Example
-------
>>> from freeshell_fab.flatten.initial import initial_map
>>> from freeshell_fab.flatten.tiles import build_tile_graph, split_tiles
>>> V, F = make_example("hemisphere")
>>> graph = build_tile_graph(V, F)
>>> X = snap_tiles(split_tiles(initial_map(V, F), F), graph.canonical)  # (m, 3, 2) mm
>>> bool(congruence_error(X, graph.canonical).max() < 1e-9)            # mm
True
"""

from __future__ import annotations

import numpy as np


def fit_rigid(X: np.ndarray, canonical: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Best proper rigid motion of each canonical triangle onto X, in least squares.

    Input: X, canonical (m, 3, 2) mm. Output: (cos (m,), sin (m,), translation (m, 2) mm) with
    ``X ~ R canonical + t`` per tile.
    """
    cx, cp = X.mean(axis=1), canonical.mean(axis=1)
    q, p = X - cx[:, None], canonical - cp[:, None]
    dot = np.einsum("mkd,mkd->m", p, q)
    cross = (p[..., 0] * q[..., 1] - p[..., 1] * q[..., 0]).sum(axis=1)
    angle = np.arctan2(cross, dot)
    c, s = np.cos(angle), np.sin(angle)
    rotated_cp = np.stack([c * cp[:, 0] - s * cp[:, 1], s * cp[:, 0] + c * cp[:, 1]], 1)
    return c, s, cx - rotated_cp


def apply_rigid(canonical: np.ndarray, c: np.ndarray, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``R canonical + t`` per tile: (m, 3, 2) mm."""
    x, y = canonical[..., 0], canonical[..., 1]
    return np.stack([c[:, None] * x - s[:, None] * y, s[:, None] * x + c[:, None] * y], -1) + t[:, None]


def snap_tiles(X: np.ndarray, canonical: np.ndarray) -> np.ndarray:
    """Replace each tile by its target triangle, placed by :func:`fit_rigid`: (m, 3, 2) mm.

    >>> tile = np.array([[[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]]])
    >>> snap_tiles(tile + [5.0, 2.0], tile).round(6)   # the target moved onto the tile
    array([[[ 5.,  2.],
            [15.,  2.],
            [ 5., 12.]]])
    """
    return apply_rigid(canonical, *fit_rigid(X, canonical))


def congruence_error(X: np.ndarray, canonical: np.ndarray) -> np.ndarray:
    """Per tile, the largest corner distance (mm) between the tile and its best rigid fit of the
    target triangle (0 = exactly congruent, mirror images are not congruent). Output (m,)."""
    fitted = snap_tiles(X, canonical)
    return np.linalg.norm(fitted - X, axis=2).max(axis=1)


class RigidPoses:
    """Tiles as rigid bodies: a pose (angle rad, x mm, y mm) per tile instead of 6 free corners.

    Corners are ``R(angle) (shape - centroid) + (x, y)``, so every tile stays exactly congruent to
    ``shape`` (m, 3, 2) and can never be mirrored. :meth:`pull_back` turns a corner gradient into
    a pose gradient (chain rule: d/dangle = sum_k g_k . perp(X_k - t)).

    >>> tile = np.array([[[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]]])
    >>> poses = RigidPoses(tile)
    >>> poses.corners(poses.fit(tile + [5.0, 2.0])).round(6)
    array([[[ 5.,  2.],
            [15.,  2.],
            [ 5., 12.]]])
    """

    def __init__(self, shape: np.ndarray):
        self.local = shape - shape.mean(axis=1, keepdims=True)

    def fit(self, X: np.ndarray) -> np.ndarray:
        """Least-squares poses (m, 3) of the shape onto corners X (m, 3, 2)."""
        c, s, _ = fit_rigid(X, self.local)
        return np.column_stack([np.arctan2(s, c), X.mean(axis=1)])

    def corners(self, p: np.ndarray) -> np.ndarray:
        """Corners (m, 3, 2) mm of poses p (m, 3)."""
        return apply_rigid(self.local, np.cos(p[:, 0]), np.sin(p[:, 0]), p[:, 1:])

    def pull_back(self, p: np.ndarray, X: np.ndarray, grad_X: np.ndarray) -> np.ndarray:
        """Pose gradient (m, 3) from the corner gradient grad_X (m, 3, 2) at poses p, corners X."""
        arm = X - p[:, None, 1:]
        g_angle = (grad_X[..., 1] * arm[..., 0] - grad_X[..., 0] * arm[..., 1]).sum(axis=1)
        return np.column_stack([g_angle, grad_X.sum(axis=1)])
