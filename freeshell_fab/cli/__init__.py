"""The ``freeshell-fab`` command line.

One typer app; each stage registers its own commands from a module ``freeshell_fab/cli/cmd_*.py``
that defines ``register(app)``, so a stage's CLI lives beside nothing but itself. They are listed in
:data:`COMMAND_MODULES` in the order of the data flow, which is the order ``--help`` shows. Shared options
(mesh scaling and remeshing, profile selection) are spelled once, in :mod:`freeshell_fab.cli.options`.

A :class:`~freeshell_fab.errors.FreeshellError` raised anywhere below a command becomes one line on
stderr, ``error: <message>``, and the error's exit code; no traceback. An ``OSError`` that reaches
the top (a path the operating system refused) is one line too, ``error: <path>: <reason>``, exit 2.
"""

from __future__ import annotations

import time

_LOADED = time.perf_counter()  # before typer: the start-up clock where /proc cannot tell the process's age

import importlib  # noqa: E402
from typing import Annotated, Optional  # noqa: E402

import typer  # noqa: E402
from typer.core import TyperGroup  # noqa: E402

from freeshell_fab import __version__  # noqa: E402
from freeshell_fab.errors import FreeshellError  # noqa: E402


def startup_seconds() -> float:
    """Seconds since this process started: the interpreter, the imports, the option parsing up to
    now. From /proc/self/stat on Linux (10 ms ticks), elsewhere since this module loaded.

    >>> startup_seconds() > 0
    True
    """
    try:
        import os

        with open("/proc/self/stat") as stat:
            started = int(stat.read().rsplit(")", 1)[1].split()[19]) / os.sysconf("SC_CLK_TCK")
        return max(time.clock_gettime(time.CLOCK_BOOTTIME) - started, 0.0)
    except (OSError, ValueError, IndexError, AttributeError):
        return time.perf_counter() - _LOADED


class _FriendlyErrors(TyperGroup):
    """Turn FreeshellError into a one-line message and an exit code, for every subcommand."""

    def invoke(self, ctx: typer.Context):
        try:
            return super().invoke(ctx)
        except FreeshellError as error:
            typer.echo(f"error: {error}", err=True)
            raise typer.Exit(error.exit_code) from None
        except OSError as error:  # a file the OS refused that no writer named: still one line
            where = f"{error.filename}: " if error.filename else ""
            typer.echo(f"error: {where}{error.strerror or error}", err=True)
            raise typer.Exit(2) from None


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


#: mesh -> layout -> plate -> toolpaths -> G-code -> printer, then the whole job, then the tools around it.
COMMAND_MODULES = (
    "cmd_mesh",  # mesh, example
    "cmd_flatten",  # flatten
    "cmd_plate",  # plate
    "cmd_slice",  # slice
    "cmd_preview",  # preview
    "cmd_send",  # send
    "cmd_print",  # print
    "cmd_calibrate",  # calibrate ...
    "cmd_evaluate",  # predict, evaluate
    "cmd_profiles",  # profiles ...
)


def _register_commands() -> None:
    for name in COMMAND_MODULES:
        importlib.import_module(f"{__name__}.{name}").register(app)


_register_commands()


def main() -> None:
    """Console-script entry point."""
    app()
