"""Every default job closes (issue 24): designed as the job designs it, each example shape and the
face scan (200 mm, 250 faces), on every preset whose material shrinks enough, closes every
connector in at least 95 % of prints by the project's own prediction, is a valid layout, and
costs at most a quarter more cut edges than the paper's flattening of the same mesh.

The job's layout depends on the material's rates and spreads, the process and the printer's XY
tolerance only: presets that share them (the five PLA printers and x1-bamboo, with the same
rates) are designed once and checked under each name.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np
import pytest

from freeshell_fab.examples import make_example
from freeshell_fab.fidelity.predict import connector_needs
from freeshell_fab.fidelity.tolerances import close_probabilities
from freeshell_fab.mesh import MeshOptions, prepare_mesh, save_mesh
from freeshell_fab.profiles import resolve_profile
from test_flatten_layout import _check_acceptance

SHAPES = ("hemisphere", "hyperboloid", "car", "mask", "face", "demo")
PRESETS = ("x1-pla", "mk4-pla", "mk3s-pla", "ender3-pla", "cr10-s5-pla", "x1-bamboo", "x1-polylite", "x1-tinmorry",
           "x1-esun", "x1-sanlv")


@functools.cache
def _example(name: str, folder: str) -> Path:
    path = Path(folder) / f"{name}.obj"
    save_mesh(path, *make_example(name))
    return path


@functools.cache
def _designed(shape: str, what: tuple, folder: str, meshes: str = ""):
    """The job's mesh stage and its flattening for a preset with the material, process and XY
    tolerance ``what`` stands for: (profile, layout). ``meshes``: the shared meshes' folder."""
    from freeshell_fab.flatten import flatten_mesh
    from freeshell_fab.pipeline import prepare_target  # every command's mesh stage: an edge whose tiles can join

    profile = resolve_profile(what[0])
    if shape == "face":
        prepared = prepare_mesh(Path(meshes) / "face.obj", MeshOptions(size_mm=200, faces=250))
    elif shape == "demo":  # make demo: the example mask at the paper's 241 faces
        prepared = prepare_mesh(_example("mask", folder), MeshOptions(faces=241))
    else:
        prepared = prepare_target(_example(shape, folder), MeshOptions(), profile).prepared
    return profile, flatten_mesh(prepared, profile)


@pytest.fixture(scope="module")
def examples(tmp_path_factory) -> str:
    return str(tmp_path_factory.mktemp("examples"))


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("shape", SHAPES)
def test_every_default_job_closes(shape, preset, examples, request):
    meshes = str(request.getfixturevalue("shared_meshes")) if shape == "face" else ""
    named = resolve_profile(preset)
    what = (min(p for p in PRESETS if _same(resolve_profile(p), named)),)
    profile, layout = _designed(shape, what, examples, meshes)
    closing = layout.metrics["closing"]
    # the project's own prediction, computed afresh on the layout with this preset's profile
    needed, flat = connector_needs(layout, named.process)
    every = close_probabilities(needed, flat, named)[1]
    assert every >= 0.95 and every == pytest.approx(closing["probability"], abs=1e-12)
    # valid: within the rate it was designed for, no overlaps, connected, congruent
    _check_acceptance(layout, layout.params["shrink_rate"])
    assert layout.metrics["max_congruence_error_mm"] < 1e-9 and layout.params["shrink_rate"] == named.shrink_rate()
    # at most a quarter more cut edges than the paper's flattening of the same mesh
    assert layout.metrics["cut"] <= math.floor(1.25 * closing["cuts_flattened"])
    # heated within the material's measured rates, never extrapolated
    rates = named.material.shrink_rate
    assert min(rates) <= closing["heat_temperature_c"] - named.process.bath_tolerance_c
    assert closing["heat_temperature_c"] + named.process.bath_tolerance_c <= max(rates)


def _same(a, b) -> bool:
    """Presets whose jobs design and predict alike."""
    return (a.material.shrink_rate == b.material.shrink_rate and a.material.shrink_spread == b.material.shrink_spread
            and a.process == b.process and a.printer.xy_tolerance_mm == b.printer.xy_tolerance_mm)


def test_closing_design_moves_only_the_gaps_that_matter(examples):
    """Tinmorry (0.13 at 75 C, 0.14 at 80 C) gains only 0.008 from the hot bath: the margins go
    to the linkages at risk, and the tiles stay congruent while they move."""
    profile, layout = _designed("mask", ("x1-tinmorry",), examples)
    closing = layout.metrics["closing"]
    assert closing["probability_heated"] < 0.5 <= 0.95 <= closing["probability"]
    assert 0 < closing["tightened"] <= layout.metrics["retained"]
    needed, flat = connector_needs(layout, profile.process)
    assert closing["margin"] == pytest.approx(closing["heat_rate"][0] - np.nanmax(needed))
