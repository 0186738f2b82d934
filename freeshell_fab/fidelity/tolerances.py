"""Will it close? The prediction of :mod:`~freeshell_fab.fidelity.predict` with the tolerances of
real printing: a Monte Carlo over simulated prints.

What varies from one print to the next (all drawn with one seed):

* the bath temperature: uniform within ``process.bath_tolerance_c`` (default +-1 C) of
  ``process.bath_temperature_c``, one value per print, through the material's shrink curve
  (held at its end values just beyond the measured range);
* each connector's shrink rate: normal about that curve with the material's
  ``shrink_spread`` at that temperature (a standard deviation; DEFAULT_SHRINK_SPREAD = 0.01 when
  the profile measured none);
* each connector's printed length: its gap is bounded by two printed edges, each off by a normal
  error of ``printer.xy_tolerance_mm`` (standard deviation, default 0.05 mm), so the connector is
  ``N(0, 2 xy^2)`` longer.

A connector closes when its rate reaches the shrink it needs with that length
(``needed = 1 - path / printed length``, see :mod:`.predict`). Given the bath temperature these
are independent events, so the probability that each linkage closes, and that every one does,
is computed by quadrature, without sampling noise (:func:`close_probabilities`). The shape of
each simulated print is the quasi-static model of :mod:`.predict` (rigid tiles, bevels stopping
each other) with that print's rates and lengths: a print whose connectors all close folds into
the nominal shape, and so does a print drawn without any spread;
otherwise the model is solved again from the nominal shape, with the tiles of the open linkages
perturbed by a reproducible ~1 degree / 0.2 mm (an open connector is a stationary point of the
closed shape), for at most ``sample_iterations`` Levenberg-Marquardt steps. By then the largest
corner deviation has settled within ~20 %; the mean keeps creeping along a nearly free mode of
the model (the energy changes by ~1 %), so the figures are the model's, not finer than that.

Each print gives the mean, 95th percentile and max distance (mm) of its tile corners to the
target after best rigid alignment; the result gives, for each figure, its average over the
simulated prints and the band holding 90 % of them (5th to 95th percentile).

Example
-------
>>> result = predict_tolerances(load_layout("layout.json"), resolve_profile("x1-pla"), samples=8)
>>> round(result.metrics.all_close_probability, 2), round(result.metrics.max_mm.high_mm, 2)
(0.99, 0.0)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import BaseModel, Field

from freeshell_fab.fidelity.predict import (
    LENGTH_MM,
    Prediction,
    Residuals,
    aligned_corners,
    build_terms,
    predict_layout,
    solve_residuals,
)
from freeshell_fab.layout import Layout
from freeshell_fab.profiles import Profile
from freeshell_fab.progress import ProgressCallback, no_progress

#: Simulated prints by default: 5.6 s CPU for the 241-face example mask, 3-4 s for the paper's
#: smaller models (bench/fidelity.py; a shared, loaded 2-core EPYC), 4-19x the nominal prediction.
DEFAULT_SAMPLES = 8
#: Levenberg-Marquardt steps per simulated print (the nominal prediction takes up to 200).
SAMPLE_ITERATIONS = 20
#: The job warns when the chance that every connector closes is below this.
CLOSE_WARNING = 0.95
#: Linkages listed as the most likely to stay open.
LIKELY_OPEN_SHOWN = 10
#: Gauss-Legendre nodes over the bath temperature band, Gauss-Hermite nodes over a printed length.
_BATH_NODES, _LENGTH_NODES = 16, 48


class DeviationBand(BaseModel):
    """One deviation figure over the simulated prints (mm): its average and the band holding 90 %
    of the prints (5th and 95th percentile)."""

    expected_mm: float
    low_mm: float
    high_mm: float


class LinkageOdds(BaseModel):
    """A retained linkage (index into ``layout.linkages``, its faces and edge vertices), the shrink
    it needs as designed, and the probability that its connector closes."""

    linkage: int
    faces: tuple[int, int]
    vertices: tuple[int, int]
    needed_shrink: float
    close_probability: float


class ClosingOption(BaseModel):
    """One step that would raise the chance that every connector closes, and the chance with it:
    ``change`` is ``hotter bath`` (1 C hotter, where the material is measured), ``more cuts`` (a
    quarter more cut edges, at least one, at the riskiest linkages that are not bridges) or ``more
    shrink`` (a material shrinking 0.01 more)."""

    change: Literal["hotter bath", "more cuts", "more shrink"]
    description: str
    probability: float


class ToleranceMetrics(BaseModel):
    """The Monte Carlo's figures: what varied (standard deviations / band), the exact closing
    probabilities, the simulated prints' deviation from the target (mm) and the linkages most
    likely to stay open (least likely to close first)."""

    samples: int
    seed: int
    bath_temperature_c: float = Field(description="the bath the prints are heated in (the profile's heat temperature)")
    design_temperature_c: float | None = Field(default=None, description="the coolest bath the layout was designed for")
    bath_tolerance_c: float
    shrink_rate: float
    shrink_spread: float
    xy_tolerance_mm: float
    all_close_probability: float
    expected_open: float
    prints_all_closed: int
    mean_mm: DeviationBand
    p95_mm: DeviationBand
    max_mm: DeviationBand
    likely_open: list[LinkageOdds]
    iterations_max: int
    options: list[ClosingOption] = Field(default_factory=list, description="below CLOSE_WARNING: what would come closer, closest first")


@dataclass(frozen=True)
class TolerancePrediction:
    """Result of :func:`predict_tolerances`: the nominal :class:`~.predict.Prediction`, the
    Monte Carlo metrics, the closing probability of every linkage (L,) (NaN for cut ones), and
    one typical simulated print (the one with the median mean deviation): its aligned corners
    (m, 3, 3) mm and their distances to the target (m, 3) mm."""

    nominal: Prediction
    metrics: ToleranceMetrics
    close_probability: np.ndarray
    typical_corners_mm: np.ndarray
    typical_errors_mm: np.ndarray

    @property
    def warning(self) -> str | None:
        """One line for the user when the chance that every connector closes is below
        CLOSE_WARNING, else None."""
        m = self.metrics
        if m.all_close_probability >= CLOSE_WARNING:
            return None
        worst = ", ".join(f"{o.linkage} ({o.close_probability:.0%})" for o in m.likely_open[:3])
        advice = "the material shrinks too little for this layout; " if self.nominal.open_linkages else ""
        if m.options:
            closest, *others = m.options
            advice += f"closest to {CLOSE_WARNING:.0%}: {closest.description} ({closest.probability:.0%})"
            advice += "".join(f", then {o.description} ({o.probability:.0%})" for o in others)
        else:
            advice += "use a material that shrinks more"
        return (f"only {m.all_close_probability:.0%} of prints close every connector heated at {m.bath_temperature_c:g} C "
                f"(expected {m.expected_open:.1f} open; least likely to close: linkage {worst}); {advice}")

    @property
    def verdict(self) -> str:
        """The chance that every connector closes, in one line.

        >>> predict_tolerances(load_layout("layout.json"), resolve_profile("x1-pla"), samples=0).verdict
        'every connector closes in 99.3% of prints heated at 79 C'
        """
        m = self.metrics
        return f"every connector closes in {m.all_close_probability:.1%} of prints heated at {m.bath_temperature_c:g} C"


def _normal_cdf(z: np.ndarray) -> np.ndarray:
    from scipy.special import ndtr

    return ndtr(z)


def _length_sd(profile: Profile) -> float:
    """Standard deviation (mm) of a printed connector's length: both anchors off by the printer's
    XY tolerance."""
    return float(np.sqrt(2.0) * profile.printer.xy_tolerance_mm)


def _bath_nodes(profile: Profile) -> tuple[np.ndarray, np.ndarray]:
    """Bath temperatures (C) and weights (summing to 1) integrating over the uniform band about
    the heat temperature (:meth:`~freeshell_fab.profiles.Profile.heat_temperature_c`)."""
    T0, tol = profile.heat_temperature_c(), profile.process.bath_tolerance_c
    if tol == 0:
        return np.array([T0]), np.array([1.0])
    nodes, weights = np.polynomial.legendre.leggauss(_BATH_NODES)
    return T0 + tol * nodes, weights / 2.0


def close_probabilities(needed: np.ndarray, flat_b: np.ndarray, profile: Profile) -> tuple[np.ndarray, float]:
    """The probability that each retained connector closes (L,) (NaN for cut linkages) and that
    every one does, for the needed shrinks ``needed`` (L,) and flat lengths ``flat_b`` (L,) mm of
    :func:`~.predict.build_terms` and the profile's spreads (see the module docstring).

    A connector printed ``delta`` longer needs ``1 - path / (b + delta)``; with its rate normal
    (sd s) that closes with probability Phi((rate - need) / s), averaged over delta by
    Gauss-Hermite (or, with s = 0, the closed form P(delta <= path / (1 - rate) - b)); the bath is
    integrated by Gauss-Legendre, and given the bath the connectors are independent.

    Example
    -------
    >>> from freeshell_fab.fidelity.predict import connector_needs
    >>> profile = resolve_profile("x1-pla")
    >>> needed, flat_b = connector_needs(load_layout("layout.json"), profile.process)
    >>> each, every = close_probabilities(needed, flat_b, profile)
    >>> each.shape, round(float(every), 3)              # per connector, and all of them at once
    ((330,), 0.993)
    """
    kept = ~np.isnan(needed)
    need, b = needed[kept], flat_b[kept]
    path = (1.0 - need) * b
    temps, weights = _bath_nodes(profile)
    material = profile.material
    rate = np.array([material.shrink_rate_near(t) for t in temps])[:, None, None]  # (T, 1, 1)
    spread = np.array([material.shrink_spread_at(t) for t in temps])[:, None, None]
    length_sd = _length_sd(profile)
    if length_sd > 0 and np.all(spread > 0):
        nodes, node_weights = np.polynomial.hermite_e.hermegauss(_LENGTH_NODES)  # probabilists' Hermite
        node_weights = node_weights / node_weights.sum()
        printed = np.maximum(b[None, :] + length_sd * nodes[:, None], 1e-9)  # (D, L)
        closes = (_normal_cdf((rate - (1.0 - path / printed)[None]) / spread) * node_weights[None, :, None]).sum(axis=1)
    elif length_sd > 0:  # rates exact: the length alone decides
        closes = _normal_cdf((path / (1.0 - rate[:, 0]) - b) / length_sd)
    else:
        margin = rate[:, 0] - need
        closes = np.where(spread[:, 0] > 0, _normal_cdf(margin / np.where(spread[:, 0] > 0, spread[:, 0], 1.0)),
                          (margin >= -1e-12).astype(float))
    each = np.full(len(needed), np.nan)
    each[kept] = weights @ closes
    return each, float(weights @ np.prod(closes, axis=1))


def need_for_probability(path_mm: np.ndarray, probability: float | np.ndarray, profile: Profile) -> np.ndarray:
    """The needed shrink (L,) at which each connector closes with ``probability`` (a number or
    (L,)), for connectors whose fibres run ``path_mm`` (L,) mm folded (``(1 - need) b``, fixed
    by the target shape): the flat length b = path / (1 - need) is what the layout chooses. The
    inverse of :func:`close_probabilities`' per-linkage odds, by bisection (to 1e-6).

    >>> round(float(need_for_probability(np.array([7.0]), 0.9999, resolve_profile("x1-pla"))[0]), 4)  # heated at 79 C
    0.1225
    """
    low, high = np.full(len(path_mm), -0.5), np.full(len(path_mm), 0.9)
    while np.max(high - low, initial=0.0) > 1e-6:
        mid = 0.5 * (low + high)
        closes = close_probabilities(mid, path_mm / (1.0 - mid), profile)[0] >= probability
        low, high = np.where(closes, mid, low), np.where(closes, high, mid)
    return low


def closing_options(layout: Layout, needed: np.ndarray, flat_b: np.ndarray, profile: Profile) -> list[ClosingOption]:
    """What one step each would make of the chance that every connector closes (see
    :class:`ClosingOption`), for a layout's needed shrinks and flat lengths (L,) (NaN where cut):
    closest first.

    >>> from freeshell_fab.fidelity.predict import connector_needs
    >>> layout, profile = load_layout("layout.json"), resolve_profile("x1-pla").heated_at(75)
    >>> needed, flat = connector_needs(layout, profile.process)
    >>> [o.change for o in closing_options(layout, needed, flat, profile)]
    ['more shrink', 'hotter bath', 'more cuts']
    """
    from freeshell_fab.tilegraph import cut_selected

    options = []
    material, process = profile.material, profile.process
    heat = profile.heat_temperature_c()
    hotter = heat + 1.0
    if hotter + process.bath_tolerance_c <= max(material.shrink_rate) + 1e-9:
        options.append(ClosingOption(change="hotter bath", description=f"a bath at {hotter:g} C",
                                     probability=close_probabilities(needed, flat_b, profile.heated_at(hotter))[1]))
    link_faces, _, kept = layout.linkage_arrays()
    each = close_probabilities(needed, flat_b, profile)[0]
    risk = np.where(kept, -np.log(np.maximum(np.nan_to_num(each, nan=1.0), 1e-300)), 0.0)
    more = max(1, int(np.ceil(0.25 * np.count_nonzero(~kept))))
    # the most that can be cut without splitting the plate (the riskiest first), then the riskiest of those
    cuttable = np.flatnonzero(kept & ~cut_selected(len(layout.tiles), link_faces, kept, risk))
    chosen = cuttable[np.argsort(-risk[cuttable], kind="stable")][:more]
    if chosen.size:
        fewer = needed.copy()
        fewer[chosen] = np.nan
        options.append(ClosingOption(change="more cuts", description=f"{chosen.size} more cut edges at the riskiest linkages",
                                     probability=close_probabilities(fewer, flat_b, profile)[1]))
    stronger = material.model_copy(update={
        "shrink_rate": {t: min(r + 0.01, 0.99) for t, r in material.shrink_rate.items()}})
    options.append(ClosingOption(change="more shrink", description=f"a material that shrinks 0.01 more ({material.shrink_rate_near(heat) + 0.01:.3f} at {heat:g} C)",
                                 probability=close_probabilities(needed, flat_b, profile.model_copy(update={"material": stronger}))[1]))
    return sorted(options, key=lambda o: -o.probability)


def predict_tolerances(
    layout: Layout,
    profile: Profile,
    samples: int = DEFAULT_SAMPLES,
    seed: int = 0,
    max_iterations: int = 200,
    sample_iterations: int = SAMPLE_ITERATIONS,
    progress: ProgressCallback | None = None,
) -> TolerancePrediction:
    """Simulate ``samples`` prints of ``layout`` with ``profile``'s tolerances (seeded by
    ``seed``) on top of the nominal prediction (``max_iterations`` for it); see the module
    docstring. ``samples=0`` gives the exact closing probabilities and the nominal shape only.

    Example
    -------
    >>> result = predict_tolerances(load_layout("layout.json"), resolve_profile("x1-polyterra"), samples=4)
    >>> result.metrics.all_close_probability
    0.0
    """
    report = progress or no_progress
    if samples < 0:
        raise ValueError(f"samples must be >= 0, got {samples}")
    nominal = predict_layout(layout, profile, max_iterations=max_iterations, seed=seed,
                             progress=lambda f, m: report(0.3 * f, f"nominal: {m}"))
    rate = nominal.metrics.shrink_rate
    each, every = close_probabilities(nominal.needed_shrink, nominal.flat_connector_mm, profile)

    V, F = layout.vertex_array(), layout.face_array()
    link_f, link_v, kept = layout.linkage_arrays()
    c = V[F].mean(axis=1)
    m = len(F)
    L = len(link_f)
    nominal_open = np.zeros(L, dtype=bool)
    nominal_open[[o.linkage for o in nominal.open_linkages]] = True
    material, process = profile.material, profile.process
    heat = profile.heat_temperature_c()
    rng = np.random.default_rng(seed)
    figures, shapes, all_closed, iterations_max = [], [], 0, 0
    for k in range(samples):
        temperature = heat + rng.uniform(-1.0, 1.0) * process.bath_tolerance_c
        rates = np.clip(material.shrink_rate_near(temperature)
                        + rng.normal(size=L) * material.shrink_spread_at(temperature), 0.0, 0.999)
        stretch = rng.normal(size=L) * _length_sd(profile)
        terms, sample_needed, _ = build_terms(layout, rates, process, stretch)
        opened = kept & (sample_needed > rates + 1e-12)
        all_closed += not opened.any()
        same = np.all(rates == rate) and not stretch.any()  # no spread at all: the nominal print
        if same or (not opened.any() and not nominal_open.any()):  # or every connector pulls tight
            corners, errors = nominal.corners_mm, nominal.errors_mm
        else:
            tiles = np.unique(link_f[opened])
            start = nominal.state.copy().reshape(2, m, 3)
            start[0, tiles] += rng.normal(scale=np.radians(1.0), size=(len(tiles), 3)) * LENGTH_MM
            start[1, tiles] += rng.normal(scale=0.2, size=(len(tiles), 3))
            x, iterations, _, _ = solve_residuals(Residuals(terms, c), start.ravel(), sample_iterations, no_progress)
            iterations_max = max(iterations_max, iterations)
            corners, errors = aligned_corners(V, F, x)
        figures.append((errors.mean(), np.percentile(errors, 95), errors.max()))
        shapes.append((corners, errors))
        report(0.3 + 0.7 * (k + 1) / samples, f"print {k + 1}/{samples}: {int(opened.sum())} open")
    if not samples:  # the nominal shape stands for every print
        figures = [(nominal.errors_mm.mean(), np.percentile(nominal.errors_mm, 95), nominal.errors_mm.max())]
        shapes = [(nominal.corners_mm, nominal.errors_mm)]
    table = np.array(figures)

    def band(column: int) -> DeviationBand:
        values = table[:, column]
        return DeviationBand(expected_mm=float(values.mean()), low_mm=float(np.percentile(values, 5)),
                             high_mm=float(np.percentile(values, 95)))

    retained = np.flatnonzero(kept)
    order = retained[np.argsort(each[retained], kind="stable")]
    likely = [
        LinkageOdds(linkage=int(link), faces=(int(link_f[link, 0]), int(link_f[link, 1])),
                    vertices=(int(link_v[link, 0]), int(link_v[link, 1])),
                    needed_shrink=float(nominal.needed_shrink[link]), close_probability=float(each[link]))
        for link in order[:LIKELY_OPEN_SHOWN] if each[link] < 1.0 - 1e-9
    ]
    metrics = ToleranceMetrics(
        samples=samples,
        seed=seed,
        bath_temperature_c=heat,
        design_temperature_c=process.bath_temperature_c,
        bath_tolerance_c=process.bath_tolerance_c,
        shrink_rate=rate,
        shrink_spread=material.shrink_spread_at(heat),
        xy_tolerance_mm=profile.printer.xy_tolerance_mm,
        all_close_probability=every,
        expected_open=float(np.nansum(1.0 - each)),
        prints_all_closed=all_closed,
        mean_mm=band(0),
        p95_mm=band(1),
        max_mm=band(2),
        likely_open=likely,
        iterations_max=iterations_max,
        options=closing_options(layout, nominal.needed_shrink, nominal.flat_connector_mm, profile) if every < CLOSE_WARNING else [],
    )
    typical = int(np.argsort(table[:, 0])[len(table) // 2])
    report(1.0, f"all close in {every:.0%} of prints")
    return TolerancePrediction(nominal=nominal, metrics=metrics, close_probability=each,
                               typical_corners_mm=shapes[typical][0], typical_errors_mm=shapes[typical][1])
