"""``freeshell-fab preview``: draw a G-code file's paths as SVG (connectors and tiles coloured).

Example
-------
$ freeshell-fab preview plate.gcode -o preview.svg --layer 6
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer


def register(app: typer.Typer) -> None:
    """Add the ``preview`` command to the app."""
    app.command("preview")(preview_command)


def preview_command(
    gcode: Annotated[Path, typer.Argument(metavar="GCODE", help="A .gcode or .gcode.3mf file written by 'slice'.")],
    output: Annotated[Path, typer.Option("--output", "-o", metavar="FILE.svg", help="SVG picture to write.")],
    layer: Annotated[Optional[int], typer.Option("--layer", metavar="N", help="Draw only layer N (0-based; default: all layers, top view).")] = None,
) -> None:
    """Draw the toolpaths of a G-code file: connectors blue, tile perimeters orange, tile infill
    yellow, travels thin grey (single layer)."""
    from freeshell_fab.errors import SliceError
    from freeshell_fab.fileio import write_text_atomic
    from freeshell_fab.slicer.parse import read_gcode
    from freeshell_fab.slicer.preview import render_svg

    if output.suffix.lower() != ".svg":
        raise SliceError(f"{output}: the preview is an SVG picture; name it .svg")
    moves = read_gcode(gcode)
    write_text_atomic(output, render_svg(moves, layer=layer, name=gcode.name))
    typer.echo(f"{output}: {'layer ' + str(layer) if layer is not None else 'all layers'} of {gcode.name}", err=True)
