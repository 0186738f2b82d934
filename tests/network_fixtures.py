"""Helpers of the network printer tests: the CLI in-process, its error lines, ``assert_no_secret``
(their plates are the ``small_plates`` fixture in conftest.py)."""

from __future__ import annotations

from pathlib import Path

from typer.testing import CliRunner


def run_cli(*args):
    from freeshell_fab.cli import app

    return CliRunner().invoke(app, [str(a) for a in args], catch_exceptions=False)


def error_lines(result) -> list[str]:
    """The ``error:`` lines of a CLI run."""
    return [line for line in result.output.splitlines() if line.startswith("error:")]


def assert_no_secret(secret: str, result=None, folders=()) -> None:
    """``secret`` is in no output of the run and in no file of ``folders``."""
    if result is not None:
        assert secret not in result.output
    for folder in folders:
        for path in Path(folder).rglob("*"):
            if path.is_file():
                assert secret.encode() not in path.read_bytes(), f"{secret!r} written to {path}"
