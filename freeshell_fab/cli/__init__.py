"""The ``freeshell-fab`` command line.

One typer app; each stage registers its own commands from a module ``freeshell_fab/cli/cmd_*.py``
that defines ``register(app)``, so a stage's CLI lives beside nothing but itself. Shared options
(mesh scaling and remeshing, profile selection) are spelled once, in :mod:`freeshell_fab.cli.options`.

A :class:`~freeshell_fab.errors.FreeshellError` raised anywhere below a command becomes one line on
stderr, ``error: <message>``, and the error's exit code; no traceback.
"""

from __future__ import annotations

import importlib
import pkgutil
from typing import Annotated, Optional

import typer
from typer.core import TyperGroup

from freeshell_fab import __version__
from freeshell_fab.errors import FreeshellError


class _FriendlyErrors(TyperGroup):
    """Turn FreeshellError into a one-line message and an exit code, for every subcommand."""

    def invoke(self, ctx: typer.Context):
        try:
            return super().invoke(ctx)
        except FreeshellError as error:
            typer.echo(f"error: {error}", err=True)
            raise typer.Exit(error.exit_code) from None


app = typer.Typer(
    name="freeshell-fab",
    cls=_FriendlyErrors,
    help="Fabricate curved thin shells on an FDM printer: flatten a mesh into rigid tiles and "
    "thermoshrinkable connectors, slice the flat plate and print it.",
    no_args_is_help=True,
    rich_markup_mode="rich",
    pretty_exceptions_show_locals=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"freeshell-fab {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        Optional[bool],
        typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit."),
    ] = None,
) -> None:
    """Fabricate curved thin shells on an FDM printer, with no supports and no molds."""


def _register_commands() -> None:
    package = importlib.import_module(__name__)
    for info in sorted(pkgutil.iter_modules(package.__path__), key=lambda m: m.name):
        if info.name.startswith("cmd_"):
            importlib.import_module(f"{__name__}.{info.name}").register(app)


_register_commands()


def main() -> None:
    """Console-script entry point."""
    app()
