"""Options shared by every command, spelled once.

Mesh options (``--size``, ``--scale``, ``--edge``, ``--faces``, ``--no-remesh``) go to
:func:`freeshell_fab.mesh.prepare_mesh`; profile options (``--profile``, ``--printer``,
``--material``, ``--set``, ``--profiles-dir``, ``--temperature``) go to
:func:`freeshell_fab.profiles.resolve_profile`. A command declares the ones it takes with these
``Annotated`` types and turns them into typed settings with :func:`mesh_options` and
:func:`profile_from_options`.

Heavy libraries are imported inside the functions so ``--help`` stays fast.

Example
-------
>>> from typer.testing import CliRunner
>>> demo = typer.Typer()
>>> @demo.command()
... def show(mesh: Path, size: SizeOpt = None, scale: ScaleOpt = None, edge: EdgeOpt = None,
...          faces: FacesOpt = None, profile: ProfileOpt = DEFAULT_PRESET, overrides: SetOpt = None):
...     print(mesh_options(size, scale, edge, faces))
...     resolved = profile_from_options(profile, overrides=overrides)
...     print(resolved.printer.name, resolved.material.name, resolved.process.tile_layer_height_mm)
>>> print(CliRunner().invoke(demo, ["mask.obj", "--size", "200", "--faces", "250", "--profile", "mk4-pla",
...                                 "--set", "process.tile_layer_height_mm=0.12"]).output)
MeshOptions(size_mm=200.0, scale=None, edge_mm=None, faces=250, remesh=True)
mk4 pla 0.12
<BLANKLINE>
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Optional

import typer

if TYPE_CHECKING:
    from freeshell_fab.mesh import MeshOptions
    from freeshell_fab.profiles import Profile

DEFAULT_PRESET = "x1-pla"

_MESH = "Mesh"
_PROFILE = "Profile"

SizeOpt = Annotated[
    Optional[float],
    typer.Option("--size", metavar="MM", help="Scale the mesh so its longest bounding-box side is MM.", rich_help_panel=_MESH),
]
ScaleOpt = Annotated[
    Optional[float],
    typer.Option("--scale", metavar="K", help="Multiply the mesh coordinates by K (default: input units are mm).", rich_help_panel=_MESH),
]
EdgeOpt = Annotated[
    Optional[float],
    typer.Option("--edge", metavar="MM", help="Remesh to this edge length in mm (default 12).", rich_help_panel=_MESH),
]
FacesOpt = Annotated[
    Optional[int],
    typer.Option("--faces", metavar="N", help="Remesh to about N faces (instead of --edge).", rich_help_panel=_MESH),
]
NoRemeshOpt = Annotated[
    bool,
    typer.Option("--no-remesh", help="Use the mesh as it is (already at a printable edge length).", rich_help_panel=_MESH),
]

ProfileOpt = Annotated[
    str,
    typer.Option("--profile", metavar="PRESET", help="Preset naming a printer and a material, e.g. x1-pla, mk4-pla.", rich_help_panel=_PROFILE),
]
PrinterOpt = Annotated[
    Optional[str],
    typer.Option("--printer", metavar="NAME", help="Use this printer profile instead of the preset's.", rich_help_panel=_PROFILE),
]
MaterialOpt = Annotated[
    Optional[str],
    typer.Option("--material", metavar="NAME", help="Use this material profile instead of the preset's.", rich_help_panel=_PROFILE),
]
SetOpt = Annotated[
    Optional[list[str]],
    typer.Option("--set", metavar="KEY=VALUE", help="Override one profile value, e.g. process.tile_layer_height_mm=0.3 (repeatable).", rich_help_panel=_PROFILE),
]
ProfilesDirOpt = Annotated[
    Optional[Path],
    typer.Option("--profiles-dir", envvar="FREESHELL_PROFILES", metavar="DIR", help="User profiles that override the shipped ones by name.", rich_help_panel=_PROFILE),
]
TemperatureOpt = Annotated[
    Optional[float],
    typer.Option("--temperature", metavar="C", help="Bath temperature in degrees C (default: the process profile's, 75).", rich_help_panel=_PROFILE),
]

JsonOpt = Annotated[bool, typer.Option("--json", help="Print the result as JSON on stdout.")]
MaxPlateOpt = Annotated[
    Optional[str],
    typer.Option("--max-plate", metavar="WxD", help="Largest part in mm, e.g. 120x120 (a small pot): a larger layout is split into parts (default: the bed).", rich_help_panel=_PROFILE),
]


def max_plate(text: str | None) -> tuple[float, float] | None:
    """``--max-plate`` as (width, depth) mm, or None; a bad value is a PlateError (exit 2)."""
    from freeshell_fab.plate.split import parse_plate_size

    return None if text is None else parse_plate_size(text)


def mesh_options(
    size: float | None, scale: float | None, edge: float | None, faces: int | None, no_remesh: bool = False
) -> "MeshOptions":
    """Typed mesh-stage settings from the shared CLI options (validated by MeshOptions)."""
    from freeshell_fab.mesh import MeshOptions

    return MeshOptions(size_mm=size, scale=scale, edge_mm=edge, faces=faces, remesh=not no_remesh)


def profile_from_options(
    profile: str | None,
    printer: str | None = None,
    material: str | None = None,
    overrides: list[str] | None = None,
    profiles_dir: Path | None = None,
    temperature: float | None = None,
) -> "Profile":
    """Resolve the shared profile options into one :class:`Profile` (raises ProfileError)."""
    from freeshell_fab.profiles import resolve_profile

    return resolve_profile(
        profile,
        printer=printer,
        material=material,
        overrides=overrides or [],
        profiles_dir=profiles_dir,
        temperature_c=temperature,
    )
