"""The package graph (docs/package_graph.py): no import cycle, and the stages import downwards only."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tool():
    spec = importlib.util.spec_from_file_location("package_graph", ROOT / "docs" / "package_graph.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def graph(tool):
    return tool.import_graph(ROOT / "freeshell_fab")


def test_the_package_graph_has_no_import_cycle(tool, graph):
    assert tool.find_cycle(graph) is None, " -> ".join(tool.find_cycle(graph))


def test_the_cycle_finder_finds_a_cycle_and_the_import_reader_sees_deferred_imports(tool, tmp_path):
    assert tool.find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) in (["a", "c", "b", "a"], ["a", "b", "c", "a"],
                                                                   ["b", "a", "c", "b"], ["b", "c", "a", "b"],
                                                                   ["c", "b", "a", "c"], ["c", "a", "b", "c"])
    package = tmp_path / "freeshell_fab"
    (package / "low").mkdir(parents=True)
    (package / "low" / "__init__.py").write_text("")
    (package / "low" / "x.py").write_text("def f():\n    from freeshell_fab.high import g\n")
    (package / "high.py").write_text("from .low.x import f\n\ndef g():\n    pass\n")  # relative, as some write it
    found = tool.import_graph(package)
    assert found == {"low": {"high"}, "high": {"low"}} and tool.find_cycle(found) is not None


def test_the_stages_stand_in_the_order_the_data_flows(tool, graph):
    floor = tool.floors(graph)
    # mesh -> layout -> plate -> G-code, then the one pipeline, the job and the commands above it
    assert floor["mesh"] < floor["flatten"] < floor["plate"] < floor["pipeline"] < floor["job"] < floor["cli"]
    assert {"mesh", "flatten", "plate", "slicer"} <= graph["pipeline"]
    for part, imports in graph.items():
        if part != "cli":
            assert "cli" not in imports, part
        if part not in ("cli", "job"):
            assert not {"job", "pipeline"} & imports, part


def test_no_files_import_each_other(tool):
    # the loops there were (plate/ build -> split -> build, flatten's svg <-> parts_svg and
    # core <-> closing, cli's send <-> network bar) are undone: keep it so
    assert tool.file_loops(ROOT / "freeshell_fab") == []
