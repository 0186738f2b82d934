"""Designed to close: a margin per linkage, where the closing probability asks for one.

:func:`flatten_mesh` is the flattening with a profile (:func:`~freeshell_fab.flatten.core.flatten`)
followed by this design (:func:`close_layout`).

The flattening (:mod:`.core`) fills every retained linkage up to the material's rate at the design
bath (``process.bath_temperature_c``, the paper's 75 C lower limit). The prediction
(:mod:`~freeshell_fab.fidelity.tolerances`) draws each connector's rate with the material's spread,
the bath within +-``bath_tolerance_c`` and each printed length within the printer's XY tolerance,
so a connector designed at the edge closes about half the time and a plate of a few hundred
mostly stays open. Two margins, in this order:

1. **A hotter bath** (:meth:`~freeshell_fab.profiles.Profile.heat_temperature_c`): heat at the
   hottest temperature whose band the material's rates are measured for (79 C for PLA, measured
   to 80 C), never extrapolated. A connector that gets more shrink than it needs loses nothing
   (its tiles touch and stop), and the paper notes that hotter water shrinks more and deforms
   more accurately. It costs no cut edge.
2. **A margin per linkage** (:func:`close_layout`), only where the chance is still short: each
   linkage's risk is ``-ln P(it closes)``, and every connector closes with probability at least
   ``exp(-sum of the risks)`` (the connectors only share the bath, and each closes more often in a
   hotter one, so their odds are positively correlated and the product of the odds is a lower bound).
   The risks are "water-filled" to the aim: the largest level rho with ``sum(min(risk, rho))``
   within ``-ln AIM_PROBABILITY``; each linkage above it gets the needed shrink at which its own
   risk is rho (short connectors get the lower caps: they feel the XY tolerance most), never below
   what its bevels allow. The final contraction of the paper (the rigid polish of :func:`.core.polish`)
   then runs again with those caps as one more one-sided window and with the gap targets of the
   capped linkages lowered to match, so only the gaps that matter shrink; no cap asks a pair to
   come closer than its edges' bevel clearance allows as the pair stands, and a bridge still beyond
   its cap after the polish is pulled straight on (:func:`.core.pull_bridges`) only as far as its
   bevels allow as the polish left it (the polish may turn a pair: pulled to the cap regardless, the
   face scan on eSun went up to 0.13 mm into its bevel clearance in every round, so no round was
   valid and the job kept the flattened layout's 41 %). Only while the chance stays below
   ``ACCEPT_PROBABILITY`` are linkages cut, a third of the riskiest that a cut would need at a
   time (a cut lets its neighbours relax), and the plate is never split.

Measured with ``bench/fidelity.py --closing`` (AMD EPYC, 2 cores, load 1.6-1.8): the
four examples at the job's default edge, the mask at the demo's 241 faces and face.obj at 200 mm /
250 faces, on every preset but PolyTerra (the five PLA printers and x1-bamboo design alike):

============  ==================  ==============  =========================  =========================
material      as flattened, 75 C  same, at 79 C   closing design             cut edges it added
============  ==================  ==============  =========================  =========================
PLA, Bamboo   0.4-14.3 %          96.8-99.7 %     99.0-99.7 %                none (0-44 margins)
Polylite      23.0-54.0 %         100 %           100 %                      none
Sanlv         4.5-23.8 %          100 %           100 %                      none
Tinmorry      0.0-5.5 %           11.3-55.9 %     96.9-99.6 %                face +2 (69 -> 71)
eSun          0.0-1.9 %           3.5-41.6 %      96.1-99.0 %                hemisphere +2 (27 -> 29),
                                                                             demo mask +1, face +1
============  ==================  ==============  =========================  =========================

Holding the bridges' pull to their bevels (every shape above on x1-pla, -polylite, -sanlv,
-tinmorry and -esun, designed as tests/test_closing.py does, before and after in one run) changes
only the face on eSun: 40.7 % (72 cuts) -> 96.1 % (73; the first polish gave 95.2 % with 72,
below ACCEPT_PROBABILITY, so one cut), and without the compiled kernel 54.2 % (71) -> 98.3 % (72).

A single global margin instead (flattening for the rate less m, heated alike) needs m = 0.02-0.03
on Tinmorry and eSun and costs more cuts: hemisphere 33 / 31 (the margins per linkage: 25 / 29),
hyperboloid 27 / 32 (11 / 14), demo mask 18 / 29 (15 / 18), and on the face no valid eSun layout
reaches 95 % (m = 0.02-0.04 leave overlaps). The closing design takes 0.0-0.7 s of CPU on PLA and
0.2-3.3 s on the weak materials, against 0.1-0.4 s for the flattening.

Example
-------
>>> from freeshell_fab.examples import make_example
>>> from freeshell_fab.flatten import flatten
>>> from freeshell_fab.mesh import remesh
>>> from freeshell_fab.profiles import resolve_profile
>>> V, F = remesh(*make_example("car"), faces=188)
>>> layout = close_layout(flatten(V, F, shrink_rate=0.13), resolve_profile("x1-tinmorry"))
>>> c = layout.metrics["closing"]
>>> round(c["probability_heated"], 3), round(c["probability"], 3), c["cuts_added"]
(0.267, 0.996, 0)
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np
from pydantic import BaseModel, Field

from freeshell_fab.flatten.metrics import bevel_gap_mm, centroid_distances, edge_clearances, layout_metrics
from freeshell_fab.flatten.targets import bevel_flat_mm, linkage_gaps_mm
from freeshell_fab.flatten.tiles import build_tile_graph
from freeshell_fab.progress import ProgressCallback, no_progress
from freeshell_fab.tilegraph import cut_selected

if TYPE_CHECKING:
    from freeshell_fab.flatten.budget import Budget
    from freeshell_fab.layout import Layout
    from freeshell_fab.mesh import PreparedMesh
    from freeshell_fab.profiles import Profile

#: The closing pass aims at this chance that every connector closes, moving tiles only.
AIM_PROBABILITY = 0.99
#: It cuts linkages only while the chance is below this (the job warns below 0.95).
ACCEPT_PROBABILITY = 0.96
#: Rounds of the pass at most: each a polish with the caps, after a cut where one is needed.
ROUNDS = 10
#: A cut round cuts this share of the riskiest linkages whose cut alone would reach the accepted chance.
CUT_SHARE = 1.0 / 3.0
#: A cap stays this far (in needed shrink) above the shrink at which a shear-free pair meets its bevels.
BEVEL_FLOOR = 0.01
#: A closing layout may cut into the bevels' printing clearance (metrics.BEVEL_CLEARANCE_MM) by at most
#: this (mm) more than the flattening did (the plate reports, and does not refuse, tiles that touch
#: less than 0.2 mm deep: plate.build.OVERLAP_TOLERANCE_MM).
BEVEL_SLACK_MM = 0.02
#: A bridge beyond its cap is pulled to this (in needed shrink) below it (pull_bridges' margin).
PULL_MARGIN = 0.005


class ClosingDesign(BaseModel):
    """What the closing design chose and what it cost: the design and heat bath (degrees C), the
    material's rate over the heat band, the chance that every connector closes (the paper's layout
    heated at the design bath, the same layout at the heat bath, the final layout), the cut edges of
    the flattening and those the closing added, the linkages given a margin, the smallest margin
    (the coolest heat rate less the largest needed shrink) and the rounds run."""

    design_temperature_c: float
    heat_temperature_c: float
    bath_tolerance_c: float
    heat_rate: tuple[float, float] = Field(description="the material's rate at the coolest and hottest bath of the heat band")
    probability_design_bath: float = Field(description="the flattened layout heated at the design bath")
    probability_heated: float = Field(description="the flattened layout heated at the heat bath")
    probability: float = Field(description="the final layout heated at the heat bath")
    cuts_flattened: int
    cuts_added: int
    tightened: int = Field(description="linkages whose needed shrink was capped below the rate")
    margin: float = Field(description="coolest heat rate less the largest needed shrink")
    rounds: int
    seconds: float


def close_layout(layout: "Layout", profile: "Profile", budget: "Budget | None" = None,
                 progress: ProgressCallback | None = None) -> "Layout":
    """The closing design of a flattened ``layout`` for ``profile`` (see the module docstring).

    ``layout`` comes from :func:`.core.flatten` at the rate ``layout.params["shrink_rate"]``; the
    prediction heats it at ``profile.heat_temperature_c()``. Returns the layout with the tiles moved
    (rigidly: congruence stays exact) and cut where closing needed it, its metrics recomputed and
    ``metrics["closing"]`` the :class:`ClosingDesign`. A layout that already closes in at least
    AIM_PROBABILITY of prints, or is not valid to begin with (shrink violations, overlaps, a split
    plate), keeps its tiles and gets the figures. A ``budget`` that runs out stops the rounds.
    """
    from freeshell_fab.fidelity.predict import connector_needs
    from freeshell_fab.fidelity.tolerances import close_probabilities
    from freeshell_fab.flatten.core import make_layout

    start, cpu_start = time.perf_counter(), time.process_time()
    report = progress or no_progress
    closer = _Closer(layout, profile)
    _, _, retained = layout.linkage_arrays()
    X = layout.tile_array()
    risk, _, heated = closer.odds(X, retained)
    needed, flat = connector_needs(layout, profile.process)
    at_design = close_probabilities(needed, flat, profile.heated_at(profile.process.bath_temperature_c))[1]
    base = layout.metrics
    state, rounds = (X, retained, heated, np.full(closer.graph.n_links, closer.rate)), 0
    if heated < AIM_PROBABILITY and retained.any() and base.get("connected", True) and not (
            base.get("shrink_violations", 0) or base.get("overlapping_pairs", 0)):
        state, rounds = closer.run(X, retained, risk, budget, report)
    X, retained, every, cap = state
    metrics = {**base, **layout_metrics(X, closer.graph, retained, closer.rate, closer.thickness)}
    heat, tolerance = profile.heat_temperature_c(), profile.process.bath_tolerance_c
    cold = profile.material.shrink_rate_near(heat - tolerance)
    closed = make_layout(closer.V, closer.F, X, closer.graph, retained, layout.params, metrics)
    needed = connector_needs(closed, profile.process)[0]
    cuts = int(base.get("cut", int((~layout.linkage_arrays()[2]).sum())))
    design = ClosingDesign(
        design_temperature_c=profile.process.bath_temperature_c, heat_temperature_c=heat, bath_tolerance_c=tolerance,
        heat_rate=(cold, profile.material.shrink_rate_near(heat + tolerance)),
        probability_design_bath=at_design, probability_heated=heated, probability=every,
        cuts_flattened=cuts, cuts_added=int(metrics["cut"]) - cuts, tightened=int(np.count_nonzero(retained & (cap < closer.rate))),
        margin=float(cold - np.nanmax(needed)) if retained.any() else cold,
        rounds=rounds, seconds=time.perf_counter() - start,
    )
    metrics["closing"] = design.model_dump()
    for key, spent in (("seconds", design.seconds), ("cpu_seconds", time.process_time() - cpu_start)):
        if key in metrics:
            metrics[key] += spent
    report(1.0, closing_summary(design, int(metrics["cut"])))
    return closed.model_copy(update={"metrics": metrics})


def closing_summary(design: ClosingDesign, cuts: int) -> str:
    """One line for the flatten stage: the cuts, the bath and why, the margins, the chance.

    >>> design = ClosingDesign(design_temperature_c=75, heat_temperature_c=79, bath_tolerance_c=1,
    ...     heat_rate=(0.164, 0.18), probability_design_bath=0.074, probability_heated=0.993, probability=0.993,
    ...     cuts_flattened=15, cuts_added=0, tightened=0, margin=0.03, rounds=0, seconds=0.1)
    >>> closing_summary(design, 15)
    '15 cut; heated at 79 C (at 75 C 7.4%): all close in 99.3%'
    """
    added = f" (+{design.cuts_added} to close)" if design.cuts_added else ""
    why = (f" (at {design.design_temperature_c:g} C {design.probability_design_bath:.1%})"
           if design.heat_temperature_c != design.design_temperature_c else "")
    margins = f", {design.tightened} linkages with margins" if design.tightened else ""
    return f"{cuts} cut{added}; heated at {design.heat_temperature_c:g} C{why}{margins}: all close in {design.probability:.1%}"


def _water_level(risk: np.ndarray, total: float) -> float:
    """The largest rho with sum(min(risk, rho)) <= total (risk >= 0)."""
    low, high = 0.0, float(risk.max(initial=0.0))
    for _ in range(60):
        mid = 0.5 * (low + high)
        low, high = (mid, high) if np.minimum(risk, mid).sum() <= total else (low, mid)
    return low


def _rank(probability: float, cuts: int) -> tuple:
    """Order of the closing pass's states: those reaching ACCEPT_PROBABILITY first, by the fewest
    cuts, then the chance; the others by the chance, then the fewest cuts."""
    if probability >= ACCEPT_PROBABILITY:
        return (1, -cuts, probability)
    return (0, probability, -cuts)


class _Closer:
    """The pieces of one closing pass: the tile graph and the bounds of a layout, the profile's odds."""

    def __init__(self, layout: "Layout", profile: "Profile"):
        from freeshell_fab.flatten.core import default_solver_iterations
        from freeshell_fab.flatten.seams import preferred_area_ratio

        self.layout, self.profile = layout, profile
        self.V, self.F = layout.vertex_array(), layout.face_array()
        self.graph = graph = build_tile_graph(self.V, self.F)
        self.rate, self.thickness = float(layout.params["shrink_rate"]), float(layout.params["tile_thickness_mm"])
        self.gaps = linkage_gaps_mm(graph, float(layout.params["design_rate"]), self.thickness)
        self.bevel_flat, self.bevel_gap = bevel_flat_mm(graph, self.thickness), bevel_gap_mm(graph, self.thickness)
        # a cap never below the shrink at which a shear-free pair meets its bevels
        self.floor = np.minimum(1.0 - graph.chord_mm / self.bevel_flat + BEVEL_FLOOR, self.rate)
        # how far each linkage may cut into its bevel clearance: what it did before, and the slack
        self.allowed = np.maximum(self.bevel_gap - edge_clearances(layout.tile_array(), graph), 0.0) + BEVEL_SLACK_MM
        faces = graph.n_tiles
        self.solver_iterations = default_solver_iterations(faces, preferred_area_ratio(faces))

    def odds(self, X: np.ndarray, retained: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """Each linkage's risk -ln P(it closes) (L,) (0 for cut ones), its folded fibre path (L,) mm
        (the flat length it needs is path / (1 - need)), and the chance that every one closes."""
        from freeshell_fab.fidelity.predict import connector_needs
        from freeshell_fab.fidelity.tolerances import close_probabilities
        from freeshell_fab.flatten.core import make_layout

        needed, flat = connector_needs(make_layout(self.V, self.F, X, self.graph, retained, self.layout.params, {}),
                                       self.profile.process)
        each, every = close_probabilities(needed, flat, self.profile)
        risk = np.where(retained, -np.log(np.maximum(np.nan_to_num(each, nan=1.0), 1e-300)), 0.0)
        return risk, np.nan_to_num((1.0 - needed) * flat), every

    def caps(self, X: np.ndarray, retained: np.ndarray, risk: np.ndarray, path: np.ndarray, cap: np.ndarray) -> np.ndarray:
        """The needed shrink (L,) each linkage should not exceed (chord form, as the flattening
        measures it): the water level of the risks for those above it, never below what the bevels
        allow (shear-free, or as the pair now stands), never above the rate."""
        from freeshell_fab.fidelity.tolerances import need_for_probability

        graph = self.graph
        level = _water_level(risk, -np.log(AIM_PROBABILITY))
        risky = retained & (risk > level)
        need = np.full(graph.n_links, np.nan)
        need[risky] = need_for_probability(path[risky], np.exp(-level), self.profile)
        # in chord form: the same largest flat length path / (1 - need)
        chord_cap = 1.0 - graph.chord_mm * (1.0 - need) / np.where(risky, np.maximum(path, 1e-9), 1.0)
        return np.maximum(np.where(risky, chord_cap, cap), np.minimum(np.maximum(self.floor, self.reach(X)), self.rate))

    def reach(self, X: np.ndarray) -> np.ndarray:
        """The needed shrink (L,) at which each pair, coming straight on as it now stands, reaches
        its bevel clearance (its edges come no closer than its centroids do)."""
        room = np.maximum(edge_clearances(X, self.graph) - self.bevel_gap, 0.0)
        return 1.0 - self.graph.chord_mm / np.maximum(centroid_distances(X, self.graph) - room, 1e-9)

    def cut(self, retained: np.ndarray, risk: np.ndarray) -> np.ndarray:
        """Cut CUT_SHARE of the riskiest linkages whose cut alone would bring the chance to
        ACCEPT_PROBABILITY (bridges are not cut: the next riskiest then), among those carrying at
        least 1 % of the risk. Returns the new retained mask (unchanged if none can be cut)."""
        graph, order = self.graph, np.argsort(-risk)
        needed = int(np.searchsorted(np.cumsum(risk[order]), risk.sum() + np.log(ACCEPT_PROBABILITY))) + 1
        candidates = retained & (risk > 0.01 * risk.sum())
        cut, count = retained, max(1, int(needed * CUT_SHARE))
        while np.array_equal(cut, retained) and count < 2 * graph.n_links:
            chosen = np.zeros(graph.n_links, dtype=bool)
            chosen[order[:count]] = True
            cut = cut_selected(graph.n_tiles, graph.link_faces, retained, np.where(chosen & candidates, risk, 0.0))
            count *= 2
        return cut

    def valid(self, X: np.ndarray, retained: np.ndarray) -> bool:
        """In one piece, within [0, rate], no overlaps, and no linkage deeper into its bevel
        clearance than it was plus BEVEL_SLACK_MM."""
        m = layout_metrics(X, self.graph, retained, self.rate, self.thickness)
        deeper = retained & (self.bevel_gap - edge_clearances(X, self.graph) > self.allowed)
        return bool(m["connected"] and not m["shrink_violations"] and not m["overlapping_pairs"] and not deeper.any())

    def run(self, X: np.ndarray, retained: np.ndarray, risk: np.ndarray, budget: "Budget | None",
            report: ProgressCallback) -> tuple[tuple, int]:
        """The rounds: ((tiles, retained, chance, caps) of the best valid state, rounds run)."""
        from freeshell_fab.flatten.core import polish, pull_bridges

        graph = self.graph
        aim, accept = -np.log(AIM_PROBABILITY), -np.log(ACCEPT_PROBABILITY)
        cap = np.full(graph.n_links, self.rate)
        every = float(np.exp(-risk.sum()))
        path = self.odds(X, retained)[1]
        best, best_rank = (X, retained, every, cap), _rank(every, int((~retained).sum()))
        polished, valid, rounds = 0, True, 0
        for rounds in range(1, ROUNDS + 1):
            if valid and (risk.sum() <= aim or (risk.sum() <= accept and polished >= 2)):
                break
            if budget is not None and budget.spent(f"rounds {rounds}-{ROUNDS} not run"):
                break
            if risk.sum() > accept and polished:  # the polish alone was not enough: cut where closing needs it
                cut = self.cut(retained, risk)
                if np.array_equal(cut, retained):
                    break
                retained = cut
                risk, path, every = self.odds(X, retained)
            report(1.0, f"closing round {rounds}: every connector closes in {every:.1%}, {int((~retained).sum())} cut")
            cap = self.caps(X, retained, risk, path, cap)
            gaps = np.minimum(self.gaps, linkage_gaps_mm(graph, np.clip(cap - 0.01, 0.0, self.rate), self.thickness))
            X, retained = polish(X, graph, gaps, retained, np.zeros((0, 2), dtype=np.int64), self.rate, 8,
                                 self.solver_iterations, self.bevel_flat, self.bevel_gap, budget=budget, cap=cap,
                                 cut_each_round=False)
            # a bridge beyond its cap comes closer only as far as its bevels allow as it now stands
            # (the polish may have turned it): pull_bridges aims PULL_MARGIN below the limit given
            X = pull_bridges(X, graph, retained, np.minimum(np.maximum(cap, self.reach(X) + PULL_MARGIN), self.rate),
                             margin=PULL_MARGIN, budget=budget)
            polished += 1
            risk, path, every = self.odds(X, retained)
            valid = self.valid(X, retained)
            rank = _rank(every, int((~retained).sum()))
            if valid and rank > best_rank:
                best, best_rank = (X, retained, every, cap), rank
        return best, rounds


def flatten_mesh(
    prepared: "PreparedMesh",
    profile: "Profile",
    shrink_rate: float | None = None,
    cutting_rate: float | None = None,
    progress: ProgressCallback | None = None,
    **options,
) -> Layout:
    """Flatten a prepared mesh with a profile's material and process values, designed to close.

    ``shrink_rate`` defaults to ``profile.shrink_rate()`` (rate at the bath temperature less the
    margin), ``cutting_rate`` to ``profile.process.cutting_rate``, the tile thickness to
    ``profile.process.tile_thickness_mm``; other keyword options go to :func:`~freeshell_fab.flatten.core.flatten`. With the
    profile's own rate the layout then gets the closing design of :func:`close_layout`
    (``metrics["closing"]``: the heat bath, the
    chance that every connector closes, the cuts it cost), within what is left of the time limit;
    a ``shrink_rate`` given is a design by hand and is flattened as the paper does, no more.

    >>> layout = flatten_mesh(prepare_mesh("mask.obj", MeshOptions(faces=241)), resolve_profile("mk4-pla"))
    >>> layout.metrics["cut"], layout.metrics["closing"]["heat_temperature_c"]
    (15, 79.0)
    """
    from freeshell_fab.flatten.budget import Budget
    from freeshell_fab.flatten.core import flatten

    options.setdefault("tile_thickness_mm", profile.process.tile_thickness_mm)
    layout = flatten(
        prepared.vertices,
        prepared.faces,
        shrink_rate=profile.shrink_rate() if shrink_rate is None else shrink_rate,
        cutting_rate=profile.process.cutting_rate if cutting_rate is None else cutting_rate,
        progress=progress,
        **options,
    )
    if shrink_rate is not None:
        return layout
    budget = Budget(max(layout.metrics["time_limit_s"] - layout.metrics["seconds"], 0.0))
    budget.stage = "closing"
    closed = close_layout(layout, profile, budget=budget, progress=progress)
    if budget.unfinished:
        closed.metrics["unfinished"] = closed.metrics.get("unfinished", []) + budget.unfinished
    return closed
