"""Local refinement (paper section 5.2): the two-step scaling with an adaptive learning rate.

Step 1 scales every tile by lambda about its centroid, step 2 scales the whole layout by
1 / lambda about the origin: tile sizes are unchanged (rigidity is kept exactly) and only the
gaps change. lambda = 1 + r_learn eps |eps|, eps = mean gap - target (mm), the paper's update in
which |eps| is the adaptive part; r_learn itself doubles while eps keeps its sign and halves
when it flips, so the loop converges in a few dozen cheap vectorised steps.

Example
-------
>>> from freeshell_fab.flatten.tiles import build_tile_graph
>>> layout = load_layout("layout.json")                 # the example mask, 241 tiles
>>> graph, X = build_tile_graph(layout.vertex_array(), layout.face_array()), layout.tile_array()
>>> retained = layout.linkage_arrays()[2]
>>> X = refine_gaps(X, graph, retained, target_gap_mm=0.87)
>>> bool(abs(gaps(X, graph)[retained].mean() - 0.87) < 1e-4)
True
"""

from __future__ import annotations

import numpy as np

from freeshell_fab.flatten.metrics import gaps
from freeshell_fab.flatten.tiles import TileGraph


def two_step_scale(X: np.ndarray, lam: float) -> np.ndarray:
    """Scale tiles about their centroids by ``lam``, then the layout about the origin by 1/lam."""
    c = X.mean(axis=1, keepdims=True)
    return ((X - c) * lam + c) / lam


def refine_gaps(
    X: np.ndarray,
    graph: TileGraph,
    retained: np.ndarray,
    target_gap_mm: float,
    learning_rate: float | None = None,
    tolerance_mm: float = 1e-5,
    max_iterations: int = 200,
) -> np.ndarray:
    """Move the mean gap of the retained linkages to ``target_gap_mm`` (mm) by two-step scaling.

    Input: X (m, 3, 2) mm, retained (L,) bool. ``learning_rate`` r_learn in 1/mm^2 (default:
    1 / (E eps_0), about a full step at the start). Output: the refined tiles (m, 3, 2) mm,
    each congruent to its input tile.
    """
    if not retained.any():
        return X
    loss = float(gaps(X, graph)[retained].mean()) - target_gap_mm
    rate = learning_rate if learning_rate is not None else 1.0 / (graph.mean_edge_mm * max(abs(loss), 1e-9))
    for _ in range(max_iterations):
        if abs(loss) <= tolerance_mm:
            break
        trial = two_step_scale(X, 1.0 + loss * abs(loss) * rate)
        new_loss = float(gaps(trial, graph)[retained].mean()) - target_gap_mm
        if abs(new_loss) >= abs(loss):  # overshoot or no progress: smaller step, keep X
            rate *= 0.5
            continue
        rate *= 2.0 if np.sign(new_loss) == np.sign(loss) else 0.5
        X, loss = trial, new_loss
    return X
