"""Fixtures for the docstring examples of ``freeshell_fab`` (``--doctest-modules``, part of ``make test``).

Each example runs in a fresh temporary folder holding the files the examples read, made once per
session by the real job: ``mask.obj`` (the example mask), ``mask-job/`` (``freeshell-fab print
mask.obj --faces 241 --profile mk4-pla --port mock://``), and from it ``layout.json`` and
``plate.gcode``; also ``scan.xyz``, a noisy scan of the mask, moved. The names an example uses
without importing them are numpy as ``np``, ``Path``, ``make_example``, ``load_layout``,
``save_layout`` and the public functions of ``freeshell_fab.profiles``, ``.mesh``, ``.flatten``,
``.plate`` and ``.slicer``.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from _pytest.doctest import DoctestItem


def _names() -> dict:
    """The names an example may use without importing them."""
    import numpy as np

    import freeshell_fab.flatten as flatten_package
    import freeshell_fab.layout as layout_module
    import freeshell_fab.mesh as mesh
    import freeshell_fab.plate as plate_package
    import freeshell_fab.profiles as profiles
    import freeshell_fab.slicer as slicer
    from freeshell_fab.examples import make_example

    names: dict = {"np": np, "Path": Path, "make_example": make_example, "load_layout": layout_module.load_layout,
                   "save_layout": layout_module.save_layout}
    for module in (profiles, mesh, flatten_package, plate_package, slicer):
        names.update({name: getattr(module, name) for name in module.__all__})
    return names


@pytest.fixture(scope="session")
def doctest_files(tmp_path_factory) -> Path:
    """The folder of input files for the examples (see the module docstring), made once."""
    import numpy as np
    import trimesh
    from typer.testing import CliRunner

    from freeshell_fab.cli import app
    from freeshell_fab.examples import make_example
    from freeshell_fab.mesh import save_mesh

    folder = tmp_path_factory.mktemp("doctest-files")
    V, F = make_example("mask")
    save_mesh(folder / "mask.obj", V, F)
    job = folder / "mask-job"
    result = CliRunner().invoke(app, ["print", str(folder / "mask.obj"), "--faces", "241", "--profile", "mk4-pla",
                                      "--port", "mock://", "--out", str(job)], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    (folder / "layout.json").symlink_to(job / "layout.json")
    (folder / "plate.gcode").symlink_to(job / "plate.gcode")
    # a scan of the printed mask: 2000 points on it with N(0, 0.1 mm) noise, turned 20 degrees and moved
    points, _ = trimesh.sample.sample_surface(trimesh.Trimesh(V, F, process=False), 2000, seed=1)
    turn = trimesh.transformations.rotation_matrix(np.radians(20.0), [0.0, 0.0, 1.0])[:3, :3]
    noisy = points + np.random.default_rng(1).normal(0.0, 0.1, points.shape)
    np.savetxt(folder / "scan.xyz", noisy @ turn.T + [5.0, -3.0, 2.0], fmt="%.4f")
    return folder


@pytest.fixture(autouse=True)
def _doctest_folder(request, tmp_path):
    """A docstring example runs in its own folder, beside links to the input files."""
    if not isinstance(request.node, DoctestItem):
        yield
        return
    files = request.getfixturevalue("doctest_files")
    for path in files.iterdir():
        if path.is_dir():  # a real folder of links: an example may write into it
            (tmp_path / path.name).mkdir()
            for inner in path.iterdir():
                (tmp_path / path.name / inner.name).symlink_to(inner)
        else:
            (tmp_path / path.name).symlink_to(path)
    request.getfixturevalue("doctest_namespace").update(_names())
    monkeypatch = request.getfixturevalue("monkeypatch")
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("FREESHELL_PROFILES", raising=False)  # the shipped profiles only
    monkeypatch.setattr("freeshell_fab.profiles.loader.DEFAULT_USER_DIR", tmp_path / "no-user-profiles")
    yield
