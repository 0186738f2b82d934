"""Folding prediction: valid layouts predict their target, weak materials leave linkages open,
the shrink rule, the folded STL and every user-facing error."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from freeshell_fab.errors import LayoutError, MeshError
from freeshell_fab.fidelity.predict import Residuals, build_terms, predict_layout, save_folded
from freeshell_fab.layout import Layout, Linkage, TargetMesh, save_layout
from freeshell_fab.profiles import resolve_profile

#: The model's figures below are for the paper's 75 C bath (jobs heat hotter: see the heat tests).
AT_75 = ["process.heat_temperature_c=75"]


@pytest.fixture(scope="module")
def pla():
    return resolve_profile("x1-pla", overrides=AT_75)


@pytest.fixture(scope="module")
def polyterra():
    return resolve_profile("x1-polyterra", overrides=AT_75)


# ----------------------------------------------------------------------------- test layouts


def interior_edges(F: np.ndarray) -> list[tuple[int, int, int, int]]:
    """(f, g, i, j) for every edge (i, j) shared by faces f and g."""
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    owner = np.tile(np.arange(len(F)), 3)
    key = np.sort(e, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    key, owner = key[order], owner[order]
    same = np.flatnonzero(np.all(key[1:] == key[:-1], axis=1))
    return [(int(owner[k]), int(owner[k + 1]), int(key[k, 0]), int(key[k, 1])) for k in same]


def spread_layout(V: np.ndarray, F: np.ndarray, UV: np.ndarray, lam: float) -> Layout:
    """Tiles at their unrolled positions UV, moved apart by scaling their centroids by lam about the
    origin (the tiles keep their size): every connector then needs a shrink of 1 - 1 / lam."""
    X = UV[F]
    c = X.mean(axis=1, keepdims=True)
    links = [Linkage(faces=(f, g), vertices=(i, j)) for f, g, i, j in interior_edges(F)]
    return Layout(target=TargetMesh(vertices=V.tolist(), faces=F.tolist()), tiles=(X - c + lam * c).tolist(), linkages=links)


def cylinder_strip(lam: float, radius: float = 60.0, columns: int = 6, rows: int = 3, edge: float = 12.0) -> Layout:
    """A polyhedral cylinder strip (exactly developable: its columns are flat rectangles of
    chord width), unrolled exactly and spread by lam."""
    theta = np.arange(columns + 1) * edge / radius
    chord = 2 * radius * np.sin(edge / radius / 2)
    T, Y = np.meshgrid(np.arange(columns + 1), np.arange(rows + 1) * edge, indexing="ij")
    V = np.stack([radius * np.sin(theta[T.ravel()]), Y.ravel(), radius * np.cos(theta[T.ravel()])], 1)
    UV = np.stack([chord * T.ravel(), Y.ravel()], 1)
    UV -= UV.mean(axis=0)
    idx = np.arange((columns + 1) * (rows + 1)).reshape(columns + 1, rows + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    F = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    X = UV[F]
    a, b = X[:, 1] - X[:, 0], X[:, 2] - X[:, 0]
    clockwise = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0] < 0
    F[clockwise] = F[clockwise][:, ::-1]
    return spread_layout(V, F, UV, lam)


def with_tiles(layout: Layout, X: np.ndarray) -> Layout:
    """The layout with its tile corners replaced (validated again)."""
    return Layout.model_validate({**layout.model_dump(), "tiles": X.tolist()})


@pytest.fixture(scope="module")
def cap_layout():
    """A sphere cap (radius 40 mm, ~100 faces) flattened by the flattening stage for PLA."""
    from freeshell_fab.flatten import flatten

    mesh = trimesh.creation.icosphere(subdivisions=2, radius=40.0)
    cap = trimesh.Trimesh(mesh.vertices, mesh.faces[mesh.triangles_center[:, 2] > 15.0])
    cap.remove_unreferenced_vertices()
    return flatten(np.asarray(cap.vertices), np.asarray(cap.faces, dtype=np.int64), shrink_rate=0.14, cutting_rate=0.1)


# ------------------------------------------------------------------------------- the model


def test_needed_shrink_is_the_spread(pla):
    for lam in (1.1, 1.2):
        layout = cylinder_strip(lam)
        _, needed, _ = build_terms(layout, 0.14, pla.process)
        assert np.allclose(needed, 1 - 1 / lam, atol=2e-3)


def test_jacobian_matches_finite_differences(pla):
    layout = cylinder_strip(1.25)
    layout.linkages[3].retained = False  # an interlock tie too
    terms, _, _ = build_terms(layout, 0.14, pla.process)
    V, F = layout.vertex_array(), layout.face_array()
    residuals = Residuals(terms, V[F].mean(axis=1))
    x = np.random.default_rng(0).normal(scale=0.3, size=6 * len(F))
    J = residuals.jacobian(x).toarray()
    h = 1e-6
    numeric = np.stack([(residuals.residuals(x + h * e) - residuals.residuals(x - h * e)) / (2 * h) for e in np.eye(len(x))], 1)
    assert np.abs(J - numeric).max() < 1e-5 * np.abs(numeric).max()


def test_a_valid_layout_folds_into_its_target(pla):
    prediction = predict_layout(cylinder_strip(1.1), pla)
    metrics = prediction.metrics
    assert metrics.converged and metrics.open == 0 and prediction.open_linkages == []
    assert metrics.closed == metrics.retained == 45
    assert metrics.max_mm < 0.1
    assert prediction.errors_mm.shape == (36, 3)


def test_a_flattened_cap_folds_into_its_target(pla, cap_layout):
    prediction = predict_layout(cap_layout, pla)
    assert prediction.metrics.open == 0
    assert prediction.metrics.max_mm < 0.1
    # the folded corners are the target's corners
    V, F = cap_layout.vertex_array(), cap_layout.face_array()
    assert np.abs(prediction.corners_mm - V[F]).max() < 0.1


def test_a_weak_material_leaves_linkages_open(polyterra, pla):
    layout = cylinder_strip(1.1)  # needs 0.091; PolyTerra shrinks 0.04 at 75 C
    prediction = predict_layout(layout, polyterra)
    assert prediction.metrics.shrink_rate == pytest.approx(0.04)
    assert prediction.metrics.open == 45 and prediction.metrics.closed == 0
    for item in prediction.open_linkages:
        assert item.needed_shrink == pytest.approx(1 - 1 / 1.1, abs=2e-3)
        assert item.gap_mm > 0.2  # (0.091 - 0.04) x a ~6 mm connector
        assert item.simulated_gap_mm > 0.05
    # the open gaps push the tiles off the target, far more than a closing layout's error
    assert prediction.metrics.max_mm > 0.3


def test_only_the_connectors_too_weak_stay_open(pla, cap_layout):
    _, needed, _ = build_terms(cap_layout, 0.14, pla.process)
    rate = float(np.nanmedian(needed))
    prediction = predict_layout(cap_layout, pla, shrink_rate=rate, max_iterations=30)
    expected = sorted(int(link) for link in np.flatnonzero(needed > rate + 1e-12))
    assert 0 < len(expected) < int(np.sum(~np.isnan(needed)))
    assert [item.linkage for item in prediction.open_linkages] == expected


def test_shear_beyond_the_slot_clearance_shows_in_the_prediction(pla):
    # slide one column of tiles along the strip's straight edges: the connectors across them run
    # slanted, and once the slant is larger than the slots allow, the closed tiles are pulled askew
    def sheared(shift_mm: float) -> Layout:
        layout = cylinder_strip(1.1)
        X = layout.tile_array()
        X[X[:, :, 0].mean(axis=1) > 0, :, 1] += shift_mm
        return with_tiles(layout, X)

    small = predict_layout(sheared(0.3), pla).metrics
    large = predict_layout(sheared(3.0), pla).metrics
    assert small.max_mm < 0.1
    assert large.max_mm > 0.3


def test_a_mirrored_tile_is_refused(pla):
    layout = cylinder_strip(1.1)
    X = layout.tile_array()
    X[5] = X[5] * np.array([-1.0, 1.0]) + 2 * X[5, :, 0].mean() * np.array([1.0, 0.0])
    with pytest.raises(LayoutError, match="tile 5 is mirrored"):
        predict_layout(with_tiles(layout, X), pla)


def test_save_folded_writes_the_predicted_tiles(tmp_path, pla):
    prediction = predict_layout(cylinder_strip(1.1), pla)
    save_folded(prediction, tmp_path / "folded.stl")
    mesh = trimesh.load(tmp_path / "folded.stl", process=False)
    assert len(mesh.faces) == 36
    assert np.allclose(np.sort(mesh.vertices, axis=0), np.sort(prediction.corners_mm.reshape(-1, 3), axis=0), atol=1e-4)
    with pytest.raises(MeshError, match="folded.xyz"):
        save_folded(prediction, tmp_path / "folded.xyz")


# ------------------------------------------------------------------------------------ the CLI


def one_line_error(result, *needles):
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert "Traceback" not in result.output
    for needle in needles:
        assert needle in lines[0], lines[0]


def test_cli_predict_json_and_folded_stl(cli, tmp_path):
    path = tmp_path / "layout.json"
    save_layout(cylinder_strip(1.1), path)
    out = tmp_path / "folded.stl"
    result = cli("predict", path, "--profile", "x1-polyterra", "-o", out, "--json")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["open"] == len(summary["open_linkages"]) == 45
    assert summary["max_mm"] > summary["mean_mm"] > 0
    assert {"linkage", "faces", "needed_shrink", "gap_mm"} <= set(summary["open_linkages"][0])
    assert len(trimesh.load(out, process=False).faces) == 36
    table = cli("predict", path)
    assert table.exit_code == 0 and "closed" in table.stdout and "open linkages" not in table.stdout


def test_cli_predict_errors(cli, tmp_path):
    path = tmp_path / "layout.json"
    save_layout(cylinder_strip(1.1), path)
    one_line_error(cli("predict", tmp_path / "none.json"), "none.json", "no such file")
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "something-else"}')
    one_line_error(cli("predict", bad), "bad.json", "format")
    one_line_error(cli("predict", path, "-o", tmp_path / "folded.gcode"), "folded.gcode")
    one_line_error(cli("predict", path, "--shrink", "1.5"), "--shrink")
    one_line_error(cli("predict", path, "--profile", "no-such-preset"), "no-such-preset")
    one_line_error(cli("predict", path, "--temperature", "95"), "95")
    layout = cylinder_strip(1.1)
    X = layout.tile_array()
    X[7] = X[7, ::-1]  # same corners, clockwise: a mirrored copy of the triangle
    save_layout(with_tiles(layout, X), path)
    one_line_error(cli("predict", path), "tile 7 is mirrored")


# ------------------------------------------------------------------ the simulated prints


EXACT = ["material.shrink_spread.75=0", "printer.xy_tolerance_mm=0", "process.bath_tolerance_c=0"]


@pytest.mark.parametrize("preset", ["x1-pla", "x1-polyterra"])
def test_zero_spread_gives_todays_prediction(cap_layout, preset):
    from freeshell_fab.fidelity.tolerances import predict_tolerances

    exact = resolve_profile(preset, overrides=EXACT)
    today = predict_layout(cap_layout, exact)
    result = predict_tolerances(cap_layout, exact, samples=3)
    assert result.nominal.metrics == today.metrics
    m = result.metrics
    for band, value in ((m.mean_mm, today.metrics.mean_mm), (m.max_mm, today.metrics.max_mm)):
        assert [band.low_mm, band.expected_mm, band.high_mm] == pytest.approx([value] * 3, rel=1e-12)  # every print is the nominal one
    kept = ~np.isnan(result.close_probability)
    opened = {o.linkage for o in today.open_linkages}
    assert {int(link) for link in np.flatnonzero(kept & (result.close_probability == 0.0))} == opened
    assert np.all((result.close_probability[kept] == 0.0) | (result.close_probability[kept] == 1.0))
    assert m.all_close_probability == (0.0 if opened else 1.0)
    assert m.expected_open == pytest.approx(len(opened))


def test_a_layout_with_margin_closes_in_every_print(pla):
    from freeshell_fab.fidelity.tolerances import predict_tolerances

    # needs 0.091, PLA gives 0.14 +- 0.01; the 7.7 mm connectors printed +-0.07 mm long add
    # +-0.008 to the need and the bath +-0.008 to the rate: each fails beyond 3.2 sd, 1 in 1800
    result = predict_tolerances(cylinder_strip(1.1), pla, samples=3)
    assert 0.98 < result.metrics.all_close_probability < 0.995 and result.warning is None
    assert result.metrics.prints_all_closed == 3 and result.metrics.max_mm.high_mm < 0.01


def test_a_spread_that_makes_closing_impossible_predicts_open_linkages(pla):
    from freeshell_fab.fidelity.tolerances import predict_tolerances

    layout = cylinder_strip(1.1)
    wild = resolve_profile("x1-pla", overrides=["material.shrink_spread.75=0.15", *AT_75])  # +-0.15 about 0.14
    calm = predict_tolerances(layout, pla, samples=2)
    result = predict_tolerances(layout, wild, samples=3)
    m = result.metrics
    # 45 connectors each closing with P = Phi(0.049 / 0.15) = 0.63: all of them in ~1e-9 of prints
    assert m.all_close_probability < 1e-6 and m.prints_all_closed == 0
    assert m.expected_open == pytest.approx(45 * (1 - 0.628), rel=0.05)
    assert len(m.likely_open) == 10 and all(0.55 < o.close_probability < 0.7 for o in m.likely_open)
    assert m.mean_mm.low_mm > 10 * calm.metrics.mean_mm.high_mm  # open gaps show in every print
    assert "close every connector" in result.warning and "closest to 95%" in result.warning
    # one step each (76 C is measured, a quarter more cuts is one, 0.01 more shrink), closest first
    assert [o.change for o in m.options] == ["more shrink", "hotter bath", "more cuts"]
    assert m.all_close_probability < m.options[-1].probability <= m.options[0].probability < 0.95


def test_a_weak_material_leaves_its_known_linkages_open_in_every_print(cap_layout, polyterra):
    from freeshell_fab.fidelity.tolerances import predict_tolerances

    # the cap was flattened for PLA (0.14); PolyTerra shrinks 0.04 +- 0.01 at 75 C
    result = predict_tolerances(cap_layout, polyterra, samples=3)
    m = result.metrics
    opened = {o.linkage for o in result.nominal.open_linkages}
    # 4 spreads beyond 0.044 (76 C)
    needing = {int(link) for link in np.flatnonzero(result.nominal.needed_shrink > 0.09)}
    assert needing and needing <= opened
    assert np.all(result.close_probability[sorted(needing)] < 1e-4)
    assert m.all_close_probability < 1e-9 and m.expected_open >= len(needing)
    assert {o.linkage for o in m.likely_open} <= opened
    assert m.mean_mm.low_mm > 0.1 and m.max_mm.low_mm > 0.5  # mm off in every print
    assert "shrinks too little" in result.warning


def test_closing_probabilities_are_those_of_the_drawn_prints(cap_layout):
    """The exact probabilities (Gauss-Legendre over the bath, normal connectors) against a brute
    force count of the closing rule over 40,000 drawn prints."""
    from freeshell_fab.fidelity.tolerances import close_probabilities

    profile = resolve_profile("x1-pla", overrides=["material.shrink_spread.75=0.02", "printer.xy_tolerance_mm=0.3",
                                                   "process.bath_tolerance_c=1.5", *AT_75])
    _, needed, b = build_terms(cap_layout, 0.14, profile.process)
    each, every = close_probabilities(needed, b, profile)
    kept = ~np.isnan(needed)
    rng = np.random.default_rng(0)
    n = 40_000
    T = 75 + rng.uniform(-1.5, 1.5, (n, 1))
    rate = np.interp(T, [70, 75, 80], [0.10, 0.14, 0.18]) + rng.normal(0, 0.02, (n, int(kept.sum())))
    stretch = rng.normal(0, np.sqrt(2) * 0.3, rate.shape)
    path = (1 - needed[kept]) * b[kept]
    closes = rate >= 1 - path / (b[kept] + stretch)
    assert np.abs(closes.mean(axis=0) - each[kept]).max() < 0.015  # 3 binomial sd at 40,000 draws
    assert closes.all(axis=1).mean() == pytest.approx(every, abs=0.01)


def test_cli_predict_adds_the_monte_carlo_figures(cli, tmp_path):
    path = tmp_path / "layout.json"
    save_layout(cylinder_strip(1.1), path)
    result = cli("predict", path, "--profile", "x1-pla", "--set", "material.shrink_spread.75=0.05", "--samples", "3", "--json")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert {"mean_mm", "max_mm", "open_linkages"} <= set(summary)  # today's figures stay
    mc = summary["monte_carlo"]
    assert mc["samples"] == 3 and mc["seed"] == 0 and mc["shrink_spread"] == 0.05
    for figure in ("mean_mm", "p95_mm", "max_mm"):
        assert mc[figure]["low_mm"] <= mc[figure]["expected_mm"] <= mc[figure]["high_mm"]
    assert len(mc["close_probability"]) == len(cylinder_strip(1.1).linkages)
    assert 0 < mc["all_close_probability"] < 0.95 and mc["likely_open"] and mc["warning"]
    assert "close every connector" in result.stderr
    again = json.loads(cli("predict", path, "--profile", "x1-pla", "--set", "material.shrink_spread.75=0.05", "--samples", "3",
                           "--json").stdout)
    assert again["monte_carlo"] == mc  # seeded
    nominal = json.loads(cli("predict", path, "--samples", "0", "--json").stdout)
    assert "monte_carlo" not in nominal and nominal["mean_mm"] == summary["mean_mm"]
    table = cli("predict", path, "--samples", "2")
    assert table.exit_code == 0 and "simulated prints" in table.stdout
    one_line_error(cli("predict", path, "--shrink", "0.1", "--samples", "2"), "--shrink", "--samples 0")
    one_line_error(cli("predict", path, "--samples", "-1"), "--samples")
