"""Discrete flattening (paper section 5, Algorithm 1): a curved mesh to rigid 2D tiles.

Pipeline: initial map (harmonic + ARAP; seams cut from the boundary where it squeezes
triangles, see :mod:`~freeshell_fab.flatten.seams`) -> split into tiles -> alignment (magnify by
m, weld) -> contraction with the dynamic weights and auto-cutting (scipy L-BFGS-B) -> rigid snap
-> local refinement (two-step scaling) -> polish on rigid tile poses (shrink window, bevel
clearance, collisions), cutting the linkages whose connector would need more than the material's
rate (never disconnecting the plate) -> metrics. A result that still overlaps or exceeds the
rate is tried again from neighbouring seam levels and at twice the cutting rate; the best is kept.

Gaps are designed from a design rate below the material's rate (``design_fraction`` x rate,
0.8 by default): a linkage at its target gap then needs 0.8 r in chord form, which leaves room
for the spread of gaps a non-developable surface forces on the layout. The tolerance eps_tor
of eq. 6 is per linkage: the gap at which the linkage would need the full rate.

Example
-------
>>> from freeshell_fab.mesh import remesh
>>> V, F = remesh(*make_example("hemisphere"), faces=152)   # 165 faces
>>> layout = flatten(V, F, shrink_rate=0.14, cutting_rate=0.1)
>>> layout.metrics["required_shrink_max"] <= 0.14
True
"""

from __future__ import annotations

import functools
import time

import numpy as np
from scipy.optimize import minimize

from freeshell_fab.flatten.align import align, contract_start, magnification
from freeshell_fab.flatten.budget import Budget, default_time_limit_s
from freeshell_fab.flatten.cutting import auto_cut, cut_threshold
from freeshell_fab.flatten.energies import CentroidDistance, EdgeClearance, Energy, PairTerms
from freeshell_fab.flatten.fused import FusedEnergy
from freeshell_fab.flatten.metrics import (
    BEVEL_CLEARANCE_MM,
    OverlapIndex,
    bevel_gap_mm,
    centroid_distances,
    edge_clearances,
    gaps,
    layout_metrics,
    overlapping_pairs,
    required_shrink,
    separating_edges,
)
from freeshell_fab.flatten.refine import refine_gaps
from freeshell_fab.flatten.rigid import RigidPoses, snap_tiles
from freeshell_fab.flatten.seams import SeamLevel, SeamLevels, iter_trial_order, preferred_area_ratio
from freeshell_fab.flatten.targets import bevel_flat_mm, joinable_groups, linkage_gaps_mm, paper_gap_mm
from freeshell_fab.flatten.tiles import TileGraph, build_tile_graph
from freeshell_fab.layout import Layout
from freeshell_fab.progress import ProgressCallback, no_progress
from freeshell_fab.tilegraph import bridge_side, cut_selected

W_RIGID = 100.0
#: the polish moves only the tiles this many linkages from a problem while that helps
MEND_RINGS = 3
#: Weight (x W_RIGID) of a polish's cap window (see :func:`polish`), below E_bevel's 100. Measured
#: on the 12 Tinmorry and eSun jobs of bench/fidelity.py part 4: 30 adds 6 cut edges in all and
#: every job reaches 96 %; 10 adds 9 and leaves both face jobs near 51 %; 100 adds 5 but leaves
#: the eSun face at 52 %.
CAP_WEIGHT = 30.0
#: E_bevel aims this far (mm) beyond the bevel gap, so the solver's residual stays on the safe side.
BEVEL_MARGIN_MM = 0.02


def dynamic_weight(iteration: int) -> float:
    """w_gap = w_fair = min(100, 10 + 10 N_iter) (paper section 5.2)."""
    return min(100.0, 10.0 + 10.0 * iteration)


#: scipy L-BFGS-B options of every solve (with ``maxiter``). 5 correction pairs, not 10: the same
#: cuts and no overlaps on the paper models and the growth series, 9 % less time (hyperboloid
#: 0.079 -> 0.072 s)
LBFGS_OPTIONS = {"maxcor": 5, "gtol": 1e-10, "ftol": 1e-13}


def lbfgs_solver(max_iterations: int = 400, rigid: bool = True):
    """A solver ``solve(terms, X, shape) -> X`` running scipy's L-BFGS-B on tiles X (m, 3, 2) mm.

    ``terms`` are reference energy terms (:mod:`~freeshell_fab.flatten.energies`); the solver
    evaluates their :class:`~freeshell_fab.flatten.fused.FusedEnergy`.
    ``rigid=True`` optimises one pose per tile (:class:`RigidPoses` of ``shape``): tiles stay
    exactly congruent and never mirror, and the problem has 3 m instead of 6 m unknowns; with a
    ``moving`` (m,) bool mask only those tiles move and only the terms touching them are
    evaluated, on those tiles and the fixed ones they reach (the polish's rounds, which mend a
    few places).
    ``rigid=False`` is the paper's form: free corners, shape held by the E_rigid term the caller
    includes (``shape`` is then unused).
    """
    options = {"maxiter": max_iterations, **LBFGS_OPTIONS}

    def solve(terms, X: np.ndarray, shape: np.ndarray, moving: np.ndarray | None = None) -> np.ndarray:
        energy = FusedEnergy.of(terms, len(X))
        if not rigid:
            return minimize(energy, X.ravel(), jac=True, method="L-BFGS-B", options=options).x.reshape(X.shape)
        if moving is None:
            tiles, k = np.arange(len(X)), len(X)
        else:  # the other tiles stay put: only the terms that touch a moving tile can change
            energy, tiles = energy.for_tiles(moving)
            k = int(np.count_nonzero(moving))
        poses = RigidPoses(shape[tiles[:k]])
        # the moving tiles first, then the fixed ones their terms reach
        fun = energy.on_poses(poses, X[tiles])
        result = minimize(fun, poses.fit(X[tiles[:k]]).ravel(), jac=True, method="L-BFGS-B", options=options)
        out = X.copy()
        out[tiles[:k]] = poses.corners(result.x.reshape(-1, 3))
        return out

    return solve


def contraction_terms(graph: TileGraph, gap_mm: np.ndarray, retained: np.ndarray, iteration: int, rigid: bool = True) -> PairTerms:
    """Eq. 1 at outer iteration N: 100 E_rigid + w (E_gap + E_fair + E_cross) on retained
    linkages, plus w (E_sep + one-sided E_cross) on cut ones and w E_sep on the vertex fans
    (w = :func:`dynamic_weight`). With ``rigid`` poses E_rigid is identically 0 and left out."""
    w = dynamic_weight(iteration)
    kept, cut = np.flatnonzero(retained), np.flatnonzero(~retained)
    return (
        (PairTerms.empty(3 * graph.n_tiles) if rigid else PairTerms.rigid(graph, 1.0, W_RIGID))
        + PairTerms.gap(graph, gap_mm, kept, weight=w)
        + PairTerms.fair(graph, gap_mm, kept, weight=w)
        + PairTerms.cross(graph, gap_mm, kept, weight=w)
        + PairTerms.separation(graph, gap_mm, cut, weight=w)
        + PairTerms.cross(graph, gap_mm, cut, weight=w, one_sided=True)
        + PairTerms.fan(graph, float(np.mean(gap_mm)) if gap_mm.size else 0.0, weight=w)
    )


def _compression(X: np.ndarray, graph: TileGraph, shrink_rate: float) -> np.ndarray:
    """How far each linkage is pressed together, on the scale of the gap ratio: 1 + (-shrink) /
    rate where its tiles sit closer in 2D than in 3D (negative required shrink), else 0. A
    negative-curvature region flattens too long; cutting such linkages lets it open."""
    shrink = required_shrink(X, graph)
    return np.where(shrink < 0, 1.0 - shrink / shrink_rate, 0.0)


def _unheld_overlaps(X: np.ndarray, graph: TileGraph, retained: np.ndarray) -> np.ndarray:
    """Overlapping tile pairs (K, 2), sorted, that are not joined by a retained linkage."""
    pairs = np.sort(overlapping_pairs(X), axis=1)
    m = graph.n_tiles
    held = np.sort(graph.link_faces[retained], axis=1)
    return pairs[~np.isin(pairs[:, 0] * m + pairs[:, 1], held[:, 0] * m + held[:, 1])]


def cut_beyond_rate(X: np.ndarray, graph: TileGraph, retained: np.ndarray, shrink_rate: float) -> np.ndarray:
    """Cut the retained linkages whose required shrink is outside [0, rate], worst first, as far
    as the tile graph stays connected. Output: the new retained mask (L,)."""
    shrink = required_shrink(X, graph)
    excess = np.where(shrink > shrink_rate, shrink - shrink_rate, np.where(shrink < 0, -shrink, 0.0))
    return cut_selected(graph.n_tiles, graph.link_faces, retained, excess)


def polish(X: np.ndarray, graph: TileGraph, gap_mm: np.ndarray, retained: np.ndarray, collisions: np.ndarray,
           shrink_rate: float, iteration: int, solver_iterations: int, bevel_flat: np.ndarray,
           bevel_gap: np.ndarray, margin: float = 0.005, rounds: int = 8, budget: Budget | None = None,
           report: "_Trial | None" = None, cap: np.ndarray | None = None, cut_each_round: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Final rounds on rigid tile poses (congruence stays exact). Each round cuts the linkages
    beyond the rate (:func:`cut_beyond_rate`), then, if some retained linkage is still outside
    [0, rate] or closer than its bevels allow (``bevel_flat`` (L,) mm centroid distance,
    ``bevel_gap`` (L,) mm edge clearance), or some tiles overlap, solves the contraction terms at
    full weight plus E_window (every retained connector's required shrink held inside
    [margin, rate - margin], its length at least ``bevel_flat``), E_bevel (edge corners beyond
    ``bevel_gap``), E_collide and E_apart (:meth:`EdgeClearance.apart`) on every non-neighbour
    pair seen overlapping and a 10x one-sided E_cross on every neighbour pair seen overlapping. A round moves only the tiles within
    ``MEND_RINGS`` linkages of a problem, unless the last local round did not reduce the problem
    tiles: then all of them. A ``budget`` that runs out stops the rounds; ``report`` shows each.
    ``shrink_rate`` is a number or one per linkage (L,); ``cap`` (L,), where given, is a smaller
    required shrink a second, weaker window (``CAP_WEIGHT``) aims at (a linkage beyond it counts as
    a problem), while only the rate cuts; ``cut_each_round=False`` cuts beyond the rate only at the
    end (from a valid layout, a linkage pushed out in one round comes back in the next).
    Input tiles (m, 3, 2) mm; output (tiles, retained mask)."""
    solve = lbfgs_solver(solver_iterations, rigid=True)
    rate = np.broadcast_to(np.asarray(shrink_rate, dtype=float), (graph.n_links,))
    high = rate if cap is None else np.minimum(cap, rate)
    pressed = np.zeros(graph.n_links, dtype=bool)
    keys = np.sort(graph.link_faces, axis=1) @ [graph.n_tiles, 1]
    previous, local = None, False  # problem tiles before the last round, and whether it was local
    parted = np.zeros((0, 2), dtype=np.int64)
    for round_ in range(rounds):
        if cut_each_round:
            retained = cut_beyond_rate(X, graph, retained, shrink_rate)
        shrink = required_shrink(X, graph)[retained]
        too_close = ((centroid_distances(X, graph) < bevel_flat - 1e-3) | (edge_clearances(X, graph) < bevel_gap - 1e-3))[retained]
        outside = (shrink < 0) | (shrink > high[retained])
        overlaps = np.sort(overlapping_pairs(X), axis=1)
        if not (np.any(outside | too_close) or len(overlaps)):
            break
        if budget is not None and budget.spent(f"polish after round {round_} of {rounds}"):
            break
        if report is not None:
            report(0.92 + 0.06 * round_ / rounds, f"polish round {round_ + 1}/{rounds}, {len(overlaps)} overlapping pairs")
        # neighbours lying on each other: their cross distances, one-sided and 10x stronger
        pressed |= np.isin(keys, overlaps @ [graph.n_tiles, 1])
        collisions = np.unique(np.concatenate([collisions, _unheld_overlaps(X, graph, retained)]), axis=0)
        pairs = (contraction_terms(graph, gap_mm, retained, iteration, rigid=True),
                 PairTerms.cross(graph, gap_mm, np.flatnonzero(pressed), 10.0 * W_RIGID, one_sided=True))
        # the centroid terms as one: each is a sparse product per evaluation
        centroids = CentroidDistance.window(graph, np.flatnonzero(retained), margin, rate - margin, 100.0 * W_RIGID,
                                            min_flat_mm=bevel_flat)
        if cap is not None:
            centroids += CentroidDistance.window(graph, np.flatnonzero(retained), margin, high - margin, CAP_WEIGHT * W_RIGID)
        if len(collisions):
            centroids += CentroidDistance.between(graph, collisions, float(gap_mm.mean()), W_RIGID)
        bevels = EdgeClearance.of(graph, np.flatnonzero(retained), bevel_gap + BEVEL_MARGIN_MM, 100.0 * W_RIGID)
        # every pair seen overlapping is held apart along its current separating edge: a
        # centroid distance cannot part tiles that share a vertex (measured on the face scan's
        # seam levels: overlapping pairs 30/7/3/11/10/0/16/17/15 -> 14/1/0/5/5/0/3/3/4)
        parted = np.unique(np.concatenate([parted, overlaps]), axis=0)
        if len(parted):
            bevels += EdgeClearance.apart(graph, *separating_edges(X, parted), BEVEL_CLEARANCE_MM, 100.0 * W_RIGID)
        trouble = np.zeros(graph.n_tiles, dtype=bool)
        trouble[graph.link_faces[retained][outside | too_close].ravel()] = True
        trouble[overlaps.ravel()] = True
        # mend locally while that helps (the first round too: after refinement the problems are a
        # few places); a problem that moves whole branches needs a global round
        count = int(trouble.sum())
        local = previous is None or not local or count < previous
        X = solve(Energy(pairs + (centroids, bevels)), X, graph.canonical, _rings(graph, trouble, MEND_RINGS) if local else None)
        previous = count
    return X, cut_beyond_rate(X, graph, retained, shrink_rate)


def _rings(graph: TileGraph, tiles: np.ndarray, rings: int) -> np.ndarray:
    """The tiles (m,) bool within ``rings`` linkage steps of the ``tiles`` (m,) bool."""
    from scipy.sparse import coo_matrix

    f, g = graph.link_faces[:, 0], graph.link_faces[:, 1]
    adjacency = coo_matrix((np.ones(2 * len(f)), (np.concatenate([f, g]), np.concatenate([g, f]))),
                           shape=(graph.n_tiles, graph.n_tiles)).tocsr()
    near = tiles.copy()
    for _ in range(rings):
        near |= (adjacency @ near.astype(float)) > 0
    return near


def flatten(
    V: np.ndarray,
    F: np.ndarray,
    shrink_rate: float = 0.14,
    cutting_rate: float = 0.1,
    target_gap_mm: float | None = None,
    progress: ProgressCallback | None = None,
    *,
    tile_thickness_mm: float = 2.4,
    design_fraction: float = 0.8,
    max_iterations: int = 8,
    solver_iterations: int | None = None,
    rigid: bool = False,
    time_limit_s: float | None = None,
) -> Layout:
    """Flatten a target mesh into a layout of rigid tiles.

    Inputs: V (n, 3) mm, F (m, 3) int (a manifold mesh with at least one boundary loop);
    ``shrink_rate`` the material's connector shrink at the bath temperature (0..1);
    ``cutting_rate`` c of eq. 6; ``target_gap_mm`` a uniform gap (mm; default: per linkage from
    ``design_fraction x shrink_rate``); ``tile_thickness_mm`` t for the bevel bound
    t tan(phi/2) + clearance; ``max_iterations`` outer iterations; ``solver_iterations``
    L-BFGS-B iterations per solve (default: :func:`default_solver_iterations`); ``rigid`` optimise rigid tile poses in the alignment and
    contraction too (default False: the paper's free corners held by E_rigid, then a rigid snap).
    Measured on the four paper models (hemisphere/hyperboloid/car/mask, compiled energy): both
    meet the acceptance; rigid poses cut 44/9/0/15 linkages against 26/15/0/15 at 0.73-1.7x the
    time, so neither is better on all four. The final polish always
    uses rigid poses, so tiles are congruent to ~1e-13 mm either way. ``time_limit_s`` the
    wall-time budget (default :func:`~freeshell_fab.flatten.budget.default_time_limit_s`,
    ``math.inf`` for none): when it runs out, the run stops where it is and returns the best
    layout so far, ``metrics["unfinished"]`` saying what it did not finish.
    Output: a :class:`Layout` with params and metrics (see :func:`layout_metrics`), its
    ``seconds`` the wall time of this call. Retained linkages needing a shrink outside
    [0, shrink_rate] are cut when the plate stays connected; ``metrics["shrink_violations"]``
    counts those that could not be.

    >>> from freeshell_fab.mesh import remesh
    >>> layout = flatten(*remesh(*make_example("hemisphere"), faces=152), shrink_rate=0.14)
    >>> layout.metrics["connected"], layout.metrics["overlapping_pairs"]
    (True, 0)
    """
    start, cpu_start = time.perf_counter(), time.process_time()
    V = np.asarray(V, dtype=float)
    F = np.asarray(F, dtype=np.int64)
    if not 0.0 < shrink_rate < 1.0:
        raise ValueError(f"shrink_rate {shrink_rate} is outside (0, 1)")
    budget = Budget(default_time_limit_s(len(F)) if time_limit_s is None else time_limit_s)
    report = progress or no_progress
    report(0.0, "initial map")
    # L-BFGS-B's small vector operations run 6x slower with threaded BLAS on this size of problem
    with _threadpools().limit(limits=1, user_api="blas"):
        preferred = preferred_area_ratio(len(F))
        levels = SeamLevels(V, F, stop_ratio=min(preferred + 0.1, 0.95))
        if solver_iterations is None:
            solver_iterations = default_solver_iterations(len(F), preferred)
        # each seam level at the given cutting rate, then at twice it: cutting more per outer
        # iteration leaves fewer tiles pressed onto each other. Measured on nine scans at 145-408
        # faces: 4 of them free of overlaps at the one rate, 6 with the second (the others need more)
        rates = tuple(dict.fromkeys((cutting_rate, min(2.0 * cutting_rate, 1.0))))
        graph = build_tile_graph(V, F)
        groups = joinable_groups(graph, shrink_rate, tile_thickness_mm)[0]
        # no trial can keep every connector within the rate when groups > 1: one is enough to show it
        most = 1 if groups > 1 else TRIAL_LEVELS * len(rates)
        trials = ((level, rate) for level in iter_trial_order(levels, preferred, TRIAL_LEVELS) for rate in rates)
        best, count, aligned = None, 0, {}
        for level, rate in trials:
            budget.stage = ""
            if count == most or (best is not None and budget.spent(f"further trials (up to {most - count}) not run")):
                break
            count += 1
            trial = _Trial(count, most, level, rate, report)
            budget.stage = f"trial {count}/{most}"
            layout = _flatten(V, F, graph, groups, levels[level], shrink_rate, rate, target_gap_mm, trial, tile_thickness_mm,
                              design_fraction, max_iterations, solver_iterations, rigid, budget, aligned.setdefault(level, {}))
            if best is None or _defects(layout) < _defects(best):
                best = layout
            if _defects(best) == (0, 0):
                break
    best.metrics["trials"] = count  # flattenings run (seam levels x cutting rates)
    best.metrics["time_limit_s"] = budget.limit_s
    best.metrics["unfinished"] = budget.unfinished  # what the time limit cut short, if anything
    best.metrics["seconds"] = time.perf_counter() - start
    # CPU time of this process: what the wall time would be on an otherwise idle core
    best.metrics["cpu_seconds"] = time.process_time() - cpu_start
    report(1.0, f"{best.metrics['cut']} cut" + (", stopped at the time limit" if budget.unfinished else ""))
    return best


#: seam levels a flattening tries at most (each at two cutting rates)
TRIAL_LEVELS = 4


class _Trial:
    """Progress of one trial (seam level x cutting rate) out of at most ``most``: its steps report
    fractions of the trial, shown as a fraction of the whole run with what it is doing."""

    def __init__(self, number: int, most: int, level: int, rate: float, report: ProgressCallback):
        self.number, self.most, self._report = number, most, report
        self.name = f"trial {number}/{most} (seam level {level}, cutting rate {rate:g})"

    def __call__(self, fraction: float, message: str) -> None:
        self._report((self.number - 1 + fraction) / self.most, f"{self.name}: {message}")


def default_solver_iterations(faces: int, preferred_ratio: float) -> int:
    """L-BFGS-B iterations per solve: 60 sqrt(faces / 250) within 60..240 from a start that may
    squeeze triangles to 0.7 of their area, 60 from one that keeps 0.93 (large meshes, see
    :func:`~freeshell_fab.flatten.seams.preferred_area_ratio`). Measured: 60 meets the acceptance
    on the paper models in 40 % less time than 120, while at 1k faces from the uncut start 120
    cut 153 linkages against 254; from seams the hemisphere at 12 mm edges needs no more, 16k
    faces: 60 iterations 16.8 s / 861 cuts, 120 30.3 s / 873, 240 58 s / 784, none overlapping."""
    if preferred_ratio >= 0.9:
        return 60
    return int(np.clip(60.0 * np.sqrt(faces / 250.0), 60, 240))


def _defects(layout: Layout) -> tuple[int, int]:
    """What keeps a layout from the acceptance: (shrink violations + a split plate, overlaps)."""
    m = layout.metrics
    return m["shrink_violations"] + (0 if m["connected"] else 1000), m["overlapping_pairs"]


@functools.cache
def _threadpools():
    """One threadpoolctl controller per process: building it scans the loaded libraries, which
    took 4 ms per :func:`flatten` call (measured) against 0.02 ms for a limit on a kept one."""
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


def pull_bridges(X: np.ndarray, graph: TileGraph, retained: np.ndarray, shrink_rate: float | np.ndarray,
                 margin: float = 0.005, budget: Budget | None = None, report: "_Trial | None" = None) -> np.ndarray:
    """Fix the retained linkages still outside [0, rate] after polishing: they are bridges of the
    tile graph (cutting one would split the plate), so move the smaller side rigidly along the
    connector axis until its connector needs ``rate - margin`` (or ``margin`` if it was pressed
    together). Linkages inside the moved side keep their shrink exactly; a move that would make
    more tiles overlap is not made (only pairs across the side's boundary can change: they are
    counted on an :class:`OverlapIndex`, not on the whole layout). ``shrink_rate``: a number or
    one per linkage (L,). A ``budget`` that runs out stops the pulls. Input and output tiles
    (m, 3, 2) mm.

    >>> from freeshell_fab.flatten.metrics import required_shrink
    >>> from freeshell_fab.flatten.tiles import build_tile_graph
    >>> layout = load_layout("layout.json")
    >>> graph, retained = build_tile_graph(layout.vertex_array(), layout.face_array()), layout.linkage_arrays()[2]
    >>> X = pull_bridges(layout.tile_array(), graph, retained, 0.14)
    >>> bool(required_shrink(X, graph)[retained].max() <= 0.14)
    True
    """
    shrink = required_shrink(X, graph)
    rate = np.broadcast_to(np.asarray(shrink_rate, dtype=float), (graph.n_links,))
    outside = np.flatnonzero(retained & ((shrink > rate) | (shrink < 0.0)))
    index = OverlapIndex(X)
    for done, link in enumerate(outside):
        if budget is not None and budget.spent(f"{len(outside) - done} of {len(outside)} bridge linkages beyond the rate not pulled"):
            break
        if report is not None and done % 20 == 0:
            report(0.98, f"pulling bridge linkages {done + 1}/{len(outside)}")
        side = bridge_side(graph.n_tiles, graph.link_faces, retained, link)
        if side is None:
            continue
        f, g = graph.link_faces[link]
        mover, anchor = (g, f) if side[g] else (f, g)
        axis = X[mover].mean(axis=0) - X[anchor].mean(axis=0)
        flat = float(np.linalg.norm(axis))
        wanted = graph.chord_mm[link] / (1.0 - np.clip(shrink[link], margin, rate[link] - margin))
        tiles = np.flatnonzero(side)
        moved = X[tiles] + (wanted - flat) * axis / flat
        if index.between(tiles, moved) <= index.between(tiles, X[tiles]):
            X = X.copy()
            X[tiles] = moved
            index = OverlapIndex(X)
    return X


def _flatten(V: np.ndarray, F: np.ndarray, graph: TileGraph, groups: int, level: SeamLevel, shrink_rate, cutting_rate, target_gap_mm,
             report: "_Trial", tile_thickness_mm, design_fraction, max_iterations, solver_iterations, rigid, budget: Budget,
             shared: dict) -> Layout:
    """One flattening of the tile ``graph`` from the initial map ``level`` (its seam linkages start
    cut); ``groups`` its :func:`joinable_groups`. ``shared`` keeps what does not depend on the
    cutting rate between the trials of one level: the alignment and the first contraction solve."""
    design_rate = design_fraction * shrink_rate

    gap_mm = linkage_gaps_mm(graph, design_rate, tile_thickness_mm, target_gap_mm)
    # the gap at which a linkage needs the full rate: the tolerance eps_tor of eq. 6, per linkage
    limit_mm = np.maximum(linkage_gaps_mm(graph, shrink_rate, tile_thickness_mm), gap_mm)
    d = float(gap_mm.mean()) if graph.n_links else paper_gap_mm(graph.mean_edge_mm, design_rate)
    solve = lbfgs_solver(solver_iterations, rigid)

    report(0.1, "alignment")
    mag = magnification(d, graph.mean_edge_mm)
    bevel_flat = bevel_flat_mm(graph, tile_thickness_mm)
    n = len(V)
    on_seam = np.isin(np.sort(graph.link_vertices, axis=1) @ [n, 1], level.seam_edges @ [n, 1])
    tolerance = float(limit_mm.mean()) / d - 1.0
    if "aligned" not in shared:  # the alignment does not cut (see align), so no rate enters it
        centre = level.corners.reshape(-1, 2).mean(axis=0)
        X = centre + (level.corners - centre) * mag
        # where the bevels need more gap than the rate can close, no connector can ever hold the
        # pair: cut those linkages from the start (as far as the plate stays in one piece)
        retained = cut_selected(graph.n_tiles, graph.link_faces, ~on_seam,
                                np.maximum(bevel_flat - graph.chord_mm / (1.0 - shrink_rate), 0.0))
        aligned, retained = align(X, graph, d, retained, cutting_rate, solve, tolerance, rigid=rigid)
        shared["aligned"] = contract_start(aligned, graph), retained
    X, retained = shared["aligned"]

    iterations = -1
    collisions = np.zeros((0, 2), dtype=np.int64)
    for iteration in range(max_iterations):
        if budget.spent(f"contraction after iteration {iteration} of {max_iterations}"):
            break
        iterations = iteration
        report(0.3 + 0.6 * iteration / max_iterations, f"contraction iteration {iteration + 1}/{max_iterations}, {int((~retained).sum())} cut")
        if iteration == 0 and "first solve" in shared:
            X = shared["first solve"]
        else:
            terms = contraction_terms(graph, gap_mm, retained, iteration, rigid)
            if len(collisions):
                terms = Energy((terms, CentroidDistance.between(graph, collisions, d, dynamic_weight(iteration))))
            X = solve(terms, X, graph.canonical)
            if iteration == 0:  # nor into the first solve: the rate only chooses what to cut after it
                shared["first solve"] = X
        ratio = np.maximum(gaps(X, graph) / limit_mm, _compression(X, graph, shrink_rate))
        a_max = float(ratio[retained].max()) if retained.any() else 0.0
        # overlapping tiles that no linkage term holds apart get a centroid separation from now on
        found = _unheld_overlaps(X, graph, retained)
        collisions = np.unique(np.concatenate([collisions, found]), axis=0)
        if a_max <= 1.0 and len(found) == 0:
            break
        retained = auto_cut(graph.n_tiles, graph.link_faces, retained, ratio, cut_threshold(1.0, ratio, retained, cutting_rate, 0.0))

    report(0.92, "refinement")
    X = snap_tiles(X, graph.canonical)
    X = refine_gaps(X, graph, retained, float(gap_mm[retained].mean()) if retained.any() else d)
    X, retained = polish(X, graph, gap_mm, retained, collisions, shrink_rate, max_iterations, solver_iterations, bevel_flat,
                         bevel_gap_mm(graph, tile_thickness_mm), budget=budget, report=report)
    X = pull_bridges(X, graph, retained, shrink_rate, budget=budget, report=report)
    metrics = layout_metrics(X, graph, retained, shrink_rate, tile_thickness_mm)
    metrics["outer_iterations"] = iterations + 1
    metrics["seam_cuts"] = int(on_seam.sum())
    metrics["joinable_groups"] = groups

    params = {
        "shrink_rate": shrink_rate,
        "design_rate": design_rate,
        "target_gap_mm": d,
        "paper_gap_mm": paper_gap_mm(graph.mean_edge_mm, design_rate),
        "cutting_rate": cutting_rate,
        "mean_edge_mm": graph.mean_edge_mm,
        "tile_thickness_mm": tile_thickness_mm,
        "magnification": mag,
        "tolerance": tolerance,
    }
    return make_layout(V, F, X, graph, retained, params, metrics)


def make_layout(V: np.ndarray, F: np.ndarray, X: np.ndarray, graph: TileGraph, retained: np.ndarray, params: dict, metrics: dict) -> Layout:
    """Assemble the :class:`Layout` model from arrays (mm), validated in one call: the linkages
    as plain dicts, not one model call each (0.9 s of pydantic at 16k faces, 0.1 s so)."""
    links = [{"faces": (f, g), "vertices": (i, j), "retained": k}
             for (f, g), (i, j), k in zip(graph.link_faces.tolist(), graph.link_vertices.tolist(), retained.tolist())]
    return Layout.model_validate({"target": {"vertices": V.tolist(), "faces": F.tolist()}, "tiles": X.tolist(), "linkages": links,
                                  "params": params, "metrics": metrics})
