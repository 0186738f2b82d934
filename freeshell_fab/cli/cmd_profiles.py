"""``freeshell-fab profiles list`` and ``profiles show NAME``: what profiles exist and what a preset
resolves to, value by value, with units and where each value came from.

Example
-------
$ freeshell-fab profiles list
$ freeshell-fab profiles show x1-polyterra --temperature 80 --set process.tile_layer_height_mm=0.3
$ freeshell-fab profiles show mk4 --json
"""

from __future__ import annotations

import json
from typing import Annotated, Any

import typer

from freeshell_fab.cli.options import (
    JsonOpt,
    MaterialOpt,
    PrinterOpt,
    ProfilesDirOpt,
    SetOpt,
    TemperatureOpt,
)

#: field-name suffix -> unit shown beside the value (longest suffix first).
_UNITS = (("_mm_s2", "mm/s²"), ("_mm_s", "mm/s"), ("_mm3", "mm³"), ("_mm", "mm"), ("_g_cm3", "g/cm³"),
          ("_c", "°C"), ("_percent", "%"))


def _unit(field: str) -> str:
    return next((unit for suffix, unit in _UNITS if field.endswith(suffix)), "")


def _value(value: Any) -> str:
    if isinstance(value, str) and "\n" in value:
        lines = value.strip("\n").splitlines()
        return f"{lines[0]} … ({len(lines)} lines)"
    if isinstance(value, dict):
        return ", ".join(f"{k:g} °C: {v:g}" for k, v in value.items())
    if isinstance(value, tuple):
        return " - ".join(f"{v:g}" for v in value)
    if isinstance(value, float):
        return f"{value:g}"
    return "" if value is None else str(value)


def _console():
    from rich.console import Console

    # wide enough that paths and G-code first lines stay on one row in pipes and tests
    return Console(width=160, highlight=False)


def _origin(path) -> str:
    from freeshell_fab.profiles.loader import SHIPPED_DIR

    return "shipped" if SHIPPED_DIR in path.resolve().parents else "user"


def profiles_list(profiles_dir: ProfilesDirOpt = None, as_json: JsonOpt = False) -> None:
    """List the printers, materials (with their shrink rates), processes and presets."""
    from rich.table import Table

    from freeshell_fab.profiles.loader import list_profiles, load_material, load_printer, load_process, read_preset

    found = list_profiles(profiles_dir)
    printers = {name: load_printer(path) for name, path in found["printer"].items()}
    materials = {name: load_material(path) for name, path in found["material"].items()}
    processes = {name: load_process(path) for name, path in found["process"].items()}
    presets = {}
    for name, path in found["preset"].items():
        spec = read_preset(path)
        presets[name] = {key: spec[key] for key in ("printer", "material", "process", "description")}
    if as_json:
        out = {
            "printers": {n: {"description": p.description, "bed_mm": [p.bed_x_mm, p.bed_y_mm, p.max_z_mm],
                             "flavor": p.flavor, "can_stream": p.can_stream, "file": str(found["printer"][n])}
                         for n, p in printers.items()},
            "materials": {n: {"vendor": m.vendor, "description": m.description,
                              "shrink_rate": {f"{t:g}": r for t, r in m.shrink_rate.items()},
                              "file": str(found["material"][n])} for n, m in materials.items()},
            "processes": {n: {"file": str(found["process"][n])} for n in processes},
            "presets": {n: {**spec, "file": str(found["preset"][n])} for n, spec in presets.items()},
        }
        typer.echo(json.dumps(out, indent=2))
        return

    console = _console()
    table = Table(title="Printers", title_justify="left")
    for column in ("name", "description", "bed (mm)", "flavour", "streams", "from"):
        table.add_column(column)
    for name, p in printers.items():
        table.add_row(name, p.description, f"{p.bed_x_mm:g} x {p.bed_y_mm:g} x {p.max_z_mm:g}", p.flavor,
                      "yes" if p.can_stream else "no (file)", _origin(found["printer"][name]))
    console.print(table)

    temps = sorted({t for m in materials.values() for t in m.shrink_rate})
    table = Table(title="Materials: shrink rate of 0.06 mm / 100 mm/s connector layers by bath temperature",
                  title_justify="left")
    for column in ("name", "vendor", *(f"{t:g} °C" for t in temps), "from"):
        table.add_column(column, justify="right" if "°C" in column else "left")
    for name, m in materials.items():
        rates = [f"{m.shrink_rate[t]:.2f}" if t in m.shrink_rate else "-" for t in temps]
        table.add_row(name, m.vendor, *rates, _origin(found["material"][name]))
    console.print(table)

    table = Table(title="Processes", title_justify="left")
    for column in ("name", "connector layers", "tile layers", "tile thickness", "bath", "from"):
        table.add_column(column)
    for name, q in processes.items():
        table.add_row(name, f"{q.connector_layer_height_mm:g} mm @ {q.connector_speed_mm_s:g} mm/s",
                      f"{q.tile_layer_height_mm:g} mm @ {q.tile_speed_mm_s:g} mm/s", f"{q.tile_thickness_mm:g} mm",
                      f"{q.bath_temperature_c:g} °C", _origin(found["process"][name]))
    console.print(table)

    table = Table(title="Presets (--profile)", title_justify="left")
    for column in ("name", "printer", "material", "process", "description", "from"):
        table.add_column(column)
    for name, spec in presets.items():
        table.add_row(name, str(spec.get("printer", "")), str(spec.get("material", "")),
                      str(spec.get("process", "default")), spec["description"], _origin(found["preset"][name]))
    console.print(table)


def profiles_show(
    name: Annotated[str, typer.Argument(help="A preset (x1-pla), or a printer, material or process name.")],
    printer: PrinterOpt = None,
    material: MaterialOpt = None,
    overrides: SetOpt = None,
    profiles_dir: ProfilesDirOpt = None,
    temperature: TemperatureOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Show the resolved values of a preset, with units and where each value came from."""
    from rich.table import Table

    from freeshell_fab.errors import ProfileError
    from freeshell_fab.profiles.loader import list_profiles, load_material, load_printer, load_process, resolve_profile

    found = list_profiles(profiles_dir)
    single = {"printer": load_printer, "material": load_material, "process": load_process}
    kind = next((k for k in single if name in found[k]), None) if name not in found["preset"] else None
    if kind is not None:
        if printer or material or overrides or temperature is not None:
            raise ProfileError(f"'{name}' is a {kind} profile: --printer/--material/--set/--temperature apply to presets only")
        model = single[kind](found[kind][name])
        path = str(found[kind][name])
        sections = {kind: model}
        sources = {f"{kind}.{field}": path for field in model.model_fields_set}
        extra: dict[str, Any] = {}
    elif name not in found["preset"] and not name.endswith(".toml"):
        every = sorted(set().union(*(found[k] for k in found)))
        raise ProfileError(f"unknown profile '{name}': presets are {', '.join(found['preset'])}; "
                           f"all names: {', '.join(every)}")
    else:
        profile = resolve_profile(name, printer=printer, material=material, overrides=overrides or [],
                                  profiles_dir=profiles_dir, temperature_c=temperature)
        sections = {"printer": profile.printer, "material": profile.material, "process": profile.process}
        sources = profile.sources
        temp = profile.process.bath_temperature_c
        heat = profile.heat_temperature_c()
        extra = {"shrink_rate_at_bath": profile.shrink_rate(), "bath_temperature_c": temp, "heat_temperature_c": heat,
                 "shrink_rate_at_heat": profile.material.shrink_rate_near(heat)}

    if as_json:
        out: dict[str, Any] = {"name": name}
        for section, model in sections.items():
            out[section] = {field: {"value": value, "unit": _unit(field),
                                    "source": sources.get(f"{section}.{field}", "default")}
                            for field, value in model.model_dump(mode="json").items()}
        out.update(extra)
        typer.echo(json.dumps(out, indent=2))
        return

    console = _console()
    for section, model in sections.items():
        table = Table(title=f"{section}: {getattr(model, 'name', name)}", title_justify="left")
        for column in ("field", "value", "unit", "from"):
            table.add_column(column)
        for field in type(model).model_fields:
            table.add_row(f"{section}.{field}", _value(getattr(model, field)), _unit(field),
                          sources.get(f"{section}.{field}", "default"))
        console.print(table)
    if extra:
        console.print(f"shrink rate the layout may use at {extra['bath_temperature_c']:g} °C: "
                      f"[bold]{extra['shrink_rate_at_bath']:.3g}[/bold] (material rate less the safety margin); "
                      f"the plate is heated at {extra['heat_temperature_c']:g} °C, where it shrinks "
                      f"{extra['shrink_rate_at_heat']:.3g}")


def register(app: typer.Typer) -> None:
    """Add the ``profiles`` command group to the CLI."""
    group = typer.Typer(help="Printer, material, process profiles and presets.", no_args_is_help=True)
    group.command("list")(profiles_list)
    group.command("show")(profiles_show)
    app.add_typer(group, name="profiles")
