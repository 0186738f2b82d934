"""Load, compose and save profile TOML files.

Files live in ``profiles/{printers,materials,processes,presets}/<name>.toml`` at the repository top
level (shipped; installed as the package ``freeshell_fab.shipped_profiles``), and optionally in the
same sub-folders of a user directory (``--profiles-dir`` or the ``FREESHELL_PROFILES`` environment
variable), whose files replace shipped ones of the same name.

A preset names a ``printer``, a ``material`` and optionally a ``process`` (default ``default``).
Each may instead be a table naming the profile with ``profile = "<name>"`` and overriding single
values (``[process]`` alone may leave ``profile`` out)::

    printer = "x1"
    [material]
    profile = "pla"
    nozzle_temp_c = 215.0
    [process]
    bath_temperature_c = 78.0

Resolution order, later wins: the profile files, the preset's tables (a ``[printer]`` or
``[material]`` table is dropped when ``--printer`` / ``--material`` replaces that profile),
``--set section.field=value``, ``--temperature``. :attr:`Profile.sources` records for every field
where its value came from. The resolved printer must be able to run the process (speeds, line
width) and, unless disabled, the material must have a measured shrink rate at the bath temperature.

Every problem is a :class:`~freeshell_fab.errors.ProfileError` with a one-line message naming the
file, the field and the allowed range.

Example
-------
>>> profile = resolve_profile("x1-pla", overrides=["process.tile_layer_height_mm=0.3", "process.connector_thickness_mm=0.6"], temperature_c=80)
>>> profile.shrink_rate(), profile.sources["process.tile_layer_height_mm"]
(0.18, '--set')
"""

from __future__ import annotations

import difflib
import importlib.resources
import os
import tomllib
from pathlib import Path
from typing import Any

import annotated_types
import tomli_w
from pydantic import BaseModel, ValidationError

from freeshell_fab.errors import ProfileError
from freeshell_fab.fileio import write_text_atomic
from freeshell_fab.profiles.models import MaterialProfile, PrinterProfile, ProcessProfile, Profile

#: The shipped profile files: the repository's top-level ``profiles/`` folder, which setup.py maps to
#: this package (an editable install points at the folder itself, a wheel holds a copy).
SHIPPED_DIR = Path(importlib.resources.files("freeshell_fab.shipped_profiles"))

#: kind -> (sub-folder, model); a preset has no model of its own.
KINDS: dict[str, tuple[str, type[BaseModel] | None]] = {
    "printer": ("printers", PrinterProfile),
    "material": ("materials", MaterialProfile),
    "process": ("processes", ProcessProfile),
    "preset": ("presets", None),
}
SECTIONS = ("printer", "material", "process")
DEFAULT_PRESET = "x1-pla"
DEFAULT_PROCESS = "default"
_PRESET_KEYS = {"description", *SECTIONS}


# ----------------------------------------------------------------------------- locating files


#: Where ``calibrate record`` writes measured profiles when no directory is given; read when it exists,
#: so a recorded filament is used by the next ``flatten`` without extra flags.
DEFAULT_USER_DIR = Path("~/.config/freeshell-fab/profiles")


def _user_dir(profiles_dir: str | os.PathLike | None) -> Path | None:
    """The user profile directory: the argument, else $FREESHELL_PROFILES, else
    ``~/.config/freeshell-fab/profiles`` if it exists, else none."""
    if profiles_dir is None:
        profiles_dir = os.environ.get("FREESHELL_PROFILES") or None
    if profiles_dir is None:
        default = DEFAULT_USER_DIR.expanduser()
        return default if default.is_dir() else None
    path = Path(profiles_dir).expanduser()
    if not path.is_dir():
        raise ProfileError(f"{path}: profiles directory not found (from --profiles-dir or FREESHELL_PROFILES)")
    return path


def _display(path: Path) -> str:
    """A short path for messages: relative to the working directory when below it."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def _names(kind: str, profiles_dir: str | os.PathLike | None = None) -> dict[str, Path]:
    """name -> file of every profile of ``kind``; user files replace shipped ones by name."""
    folder = KINDS[kind][0]
    found = {p.stem: p for p in sorted((SHIPPED_DIR / folder).glob("*.toml"))}
    user = _user_dir(profiles_dir)
    if user is not None:
        found.update({p.stem: p for p in sorted((user / folder).glob("*.toml"))})
    return dict(sorted(found.items()))


def profile_path(kind: str, name: str | os.PathLike, profiles_dir: str | os.PathLike | None = None) -> Path:
    """The TOML file of a ``kind`` ("printer", "material", "process", "preset") profile ``name``.

    ``name`` may also be a path to a ``.toml`` file. Unknown names raise ProfileError listing the
    names that exist (closest first).

    >>> profile_path("material", "polyterra").name
    'polyterra.toml'
    """
    text = str(name)
    if text.endswith(".toml") or os.sep in text:
        path = Path(text).expanduser()
        if not path.is_file():
            raise ProfileError(f"{path}: {kind} profile file not found")
        return path
    found = _names(kind, profiles_dir)
    if text not in found:
        close = difflib.get_close_matches(text, list(found), n=3, cutoff=0.5)
        hint = f"did you mean {', '.join(close)}? " if close else ""
        raise ProfileError(f"unknown {kind} '{text}': {hint}available: {', '.join(found) or 'none'}")
    return found[text]


def list_profiles(profiles_dir: str | os.PathLike | None = None) -> dict[str, dict[str, Path]]:
    """Every available profile: ``{"printer": {name: path}, "material": ..., "process": ...,
    "preset": ...}``, user files (``profiles_dir`` or $FREESHELL_PROFILES) replacing shipped ones.

    >>> sorted(list_profiles()["printer"])
    ['cr10-s5', 'ender3', 'generic-marlin', 'mk3s', 'mk4', 'voron24', 'x1']
    """
    return {kind: _names(kind, profiles_dir) for kind in KINDS}


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as handle:
            return tomllib.load(handle)
    except tomllib.TOMLDecodeError as error:
        # tomllib's message already ends with "(at line N, column M)"
        raise ProfileError(f"{_display(path)}: TOML syntax error: {error}") from None
    except OSError as error:
        raise ProfileError(f"{_display(path)}: cannot read: {error.strerror}") from None


# ----------------------------------------------------------------------------- validation messages


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, str):
        return repr(value) if len(value) <= 40 else repr(value[:37] + "...")
    if isinstance(value, (dict, list, tuple)):
        return "{...}" if isinstance(value, dict) else "[...]"
    return str(value)


def _allowed(model: type[BaseModel], field: str) -> str:
    """The allowed range of a numeric field from its Field(ge/gt/le/lt) constraints, e.g. '0.12-0.32'."""
    info = model.model_fields.get(field)
    if info is None:
        return ""
    lo = hi = None
    for item in info.metadata:
        if isinstance(item, annotated_types.Ge):
            lo = (">=", item.ge)
        elif isinstance(item, annotated_types.Gt):
            lo = (">", item.gt)
        elif isinstance(item, annotated_types.Le):
            hi = ("<=", item.le)
        elif isinstance(item, annotated_types.Lt):
            hi = ("<", item.lt)
    if lo and hi and lo[0] == ">=" and hi[0] == "<=":
        return f"allowed {lo[1]:g}-{hi[1]:g}"
    parts = [f"{op} {bound:g}" for op, bound in (lo, hi) if op]
    return "allowed " + " and ".join(parts) if parts else ""


def _validation_message(error: ValidationError, model: type[BaseModel], section: str, sources: dict[str, str]) -> str:
    """One line for the first pydantic error: '<file>: <section.field> = <value>: <why> (<allowed>)'."""
    errors = error.errors(include_url=False)
    first = errors[0]
    loc = [str(part) for part in first["loc"]]
    field = loc[0] if loc else ""
    key = f"{section}.{'.'.join(loc)}" if loc else section
    more = f" (and {len(errors) - 1} more problem{'s' if len(errors) > 2 else ''})" if len(errors) > 1 else ""
    kind = first["type"]
    if not loc:  # a model validator, e.g. layers that do not stack: name the files of the fields it mentions
        msg = first["msg"].removeprefix("Value error, ")
        named = [f for f in model.model_fields if f in msg]
        origin = sorted({sources.get(f"{section}.{f}", "default") for f in named} - {"default"})
        where = ", ".join(origin) if origin else "defaults"
        return f"{where}: {section}: {msg}{more}"
    origin = sources.get(f"{section}.{field}", sources.get(f"{section}.*", "default"))
    if kind == "extra_forbidden":
        known = list(model.model_fields)
        close = difflib.get_close_matches(field, known, n=3, cutoff=0.6)
        hint = f"did you mean {', '.join(f'{section}.{c}' for c in close)}?" if close else f"known fields: {', '.join(known)}"
        return f"{origin}: unknown field {key}: {hint}{more}"
    if kind == "missing":
        return f"{origin}: {key} is required but missing{more}"
    ctx = first.get("ctx") or {}
    bound = {"greater_than_equal": (">=", "ge"), "greater_than": (">", "gt"), "less_than_equal": ("<=", "le"), "less_than": ("<", "lt")}
    if kind in bound:
        op, name = bound[kind]
        allowed = _allowed(model, field)
        why = f"must be {op} {_fmt(ctx.get(name))}" + (f" ({allowed})" if allowed else "")
    else:
        why = first["msg"].removeprefix("Value error, ")
    shown = first.get("input")
    value = "" if isinstance(shown, dict) or (isinstance(shown, str) and "\n" in shown) else f" = {_fmt(shown)}"
    return f"{origin}: {key}{value}: {why}{more}"


def _build(model: type[BaseModel], data: dict[str, Any], section: str, sources: dict[str, str]) -> BaseModel:
    try:
        return model.model_validate(data)
    except ValidationError as error:
        raise ProfileError(_validation_message(error, model, section, sources)) from None


def _load(kind: str, name: str | os.PathLike, profiles_dir: str | os.PathLike | None) -> tuple[dict[str, Any], str]:
    """Raw data of a printer/material/process file (with ``name`` set from the file name) and its display path."""
    path = profile_path(kind, name, profiles_dir)
    data = _read_toml(path)
    where = _display(path)
    if kind in ("printer", "material"):
        stated = data.get("name", path.stem)
        if stated != path.stem:
            raise ProfileError(f"{where}: {kind}.name = {stated!r}: must match the file name {path.stem!r}")
        data["name"] = path.stem
    return data, where


def load_printer(name: str | os.PathLike, profiles_dir: str | os.PathLike | None = None) -> PrinterProfile:
    """Load and validate a printer profile by name (``"x1"``) or path (``"my/printer.toml"``).

    >>> load_printer("x1").bed_x_mm
    256.0
    """
    data, where = _load("printer", name, profiles_dir)
    return _build(PrinterProfile, data, "printer", {"printer.*": where})


def load_material(name: str | os.PathLike, profiles_dir: str | os.PathLike | None = None) -> MaterialProfile:
    """Load and validate a material profile by name (``"polyterra"``) or path.

    >>> load_material("sanlv").shrink_rate_at(77.5)   # interpolated between 75 and 80 C
    0.175
    """
    data, where = _load("material", name, profiles_dir)
    return _build(MaterialProfile, data, "material", {"material.*": where})


def load_process(name: str | os.PathLike = DEFAULT_PROCESS, profiles_dir: str | os.PathLike | None = None) -> ProcessProfile:
    """Load and validate a process profile by name (``"default"``) or path.

    >>> load_process().connector_layer_height_mm
    0.06
    """
    data, where = _load("process", name, profiles_dir)
    return _build(ProcessProfile, data, "process", {"process.*": where})


# ----------------------------------------------------------------------------- overrides


def _parse_value(text: str) -> Any:
    """A --set value as a TOML scalar (0.3, true, "x", [190, 230], {70 = 0.1}); a bare word stays a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _parse_override(item: str, fields: dict[str, list[str]]) -> tuple[str, str, str | None, Any]:
    """'section.field=value' (or 'material.shrink_rate.<temp>=value') -> (section, field, subkey, value)."""
    key, sep, raw = item.partition("=")
    key = key.strip()
    if not sep or not raw.strip():
        raise ProfileError(f"--set {item!r}: expected section.field=value, e.g. process.tile_speed_mm_s=120")
    section, dot, rest = key.partition(".")
    if section not in SECTIONS or not dot:
        close = difflib.get_close_matches(section, SECTIONS, n=1)
        hint = f"did you mean {close[0]}? " if close else ""
        raise ProfileError(f"--set {key}: unknown section {section!r}: {hint}sections are {', '.join(SECTIONS)}")
    field, _, sub = rest.partition(".")
    if field not in fields[section]:
        names = [f"{section}.{f}" for f in fields[section]]
        close = difflib.get_close_matches(key, names, n=3, cutoff=0.6)
        hint = f"did you mean {', '.join(close)}?" if close else f"known fields: {', '.join(fields[section])}"
        raise ProfileError(f"--set {key}: unknown field {field!r}: {hint}")
    if sub and field not in ("shrink_rate", "shrink_spread"):
        raise ProfileError(f"--set {key}: {section}.{field} has no sub-keys")
    return section, field, sub or None, _parse_value(raw.strip())


# ----------------------------------------------------------------------------- presets


def read_preset(name: str | os.PathLike, profiles_dir: str | os.PathLike | None = None) -> dict[str, Any]:
    """A preset file, checked: ``{"printer": name, "material": name, "process": name,
    "description": str, "overrides": {section: {field: value}}, "file": display path}``.

    >>> read_preset("x1-polyterra")["material"]
    'polyterra'
    """
    path = profile_path("preset", name, profiles_dir)
    where = _display(path)
    spec = _read_toml(path)
    unknown = sorted(set(spec) - _PRESET_KEYS)
    if unknown:
        raise ProfileError(
            f"{where}: unknown preset key {unknown[0]!r}: allowed are printer, material, process "
            f"(a name, or a table with profile = NAME and field overrides) and description"
        )
    out: dict[str, Any] = {"description": str(spec.get("description", "")), "overrides": {}, "file": where}
    for section in SECTIONS:
        fallback = DEFAULT_PROCESS if section == "process" else None
        entry = spec.get(section, fallback)
        if isinstance(entry, dict):  # [section] table: profile = "<name>" plus field overrides
            out["overrides"][section] = {k: v for k, v in entry.items() if k != "profile"}
            entry = entry.get("profile", fallback)
        if entry is None:
            raise ProfileError(f"{where}: preset.{section} is required (the name of a {section} profile)")
        if not isinstance(entry, str):
            raise ProfileError(f"{where}: preset.{section} = {_fmt(entry)}: must be a profile name (a string)")
        out[section] = entry
    return out


def resolve_profile(
    preset: str | None = DEFAULT_PRESET,
    *,
    printer: str | None = None,
    material: str | None = None,
    overrides: list[str] | tuple[str, ...] = (),
    profiles_dir: str | os.PathLike | None = None,
    temperature_c: float | None = None,
    process: str | None = None,
    check_temperature: bool = True,
) -> Profile:
    """Resolve a preset into one validated :class:`Profile`.

    Inputs: ``preset`` name or path (default ``x1-pla``); ``printer`` / ``material`` / ``process``
    names replace the preset's; ``overrides`` are ``section.field=value`` strings (TOML scalars;
    ``material.shrink_rate.<temp C>=rate`` sets one measured point); ``temperature_c`` (degrees C)
    sets ``process.bath_temperature_c``; ``profiles_dir`` (else $FREESHELL_PROFILES) holds user
    profiles that replace shipped ones by name. With ``check_temperature`` the bath temperature
    must lie within the material's measured range (no extrapolation of the shrink rate).

    Output: a frozen Profile whose ``sources`` maps every ``section.field`` to a file path,
    ``--set``, ``--temperature`` or ``default``. Raises ProfileError (one line) on any problem.

    >>> resolve_profile("mk4-pla", material="sanlv", temperature_c=77.5).shrink_rate()
    0.175
    """
    preset_name = preset or DEFAULT_PRESET
    spec = read_preset(preset_name, profiles_dir)
    preset_where = spec["file"]
    names = {"printer": printer, "material": material, "process": process}
    tables = dict(spec["overrides"])
    for section in SECTIONS:
        if names[section] is None:
            names[section] = spec[section]
        elif section != "process":
            tables.pop(section, None)  # the preset's tweaks belong to the profile it named, not to the replacement

    models = {"printer": PrinterProfile, "material": MaterialProfile, "process": ProcessProfile}
    fields = {section: list(models[section].model_fields) for section in SECTIONS}
    data: dict[str, dict[str, Any]] = {}
    sources: dict[str, str] = {}
    for section in SECTIONS:
        data[section], where = _load(section, names[section], profiles_dir)
        sources.update({f"{section}.{f}": where for f in data[section]})
        sources[f"{section}.*"] = where  # names the file for a field that is missing from it
        for field, value in tables.get(section, {}).items():
            data[section][field] = value
            sources[f"{section}.{field}"] = preset_where

    for item in overrides:
        section, field, sub, value = _parse_override(item, fields)
        if sub is not None:  # one measured point of material.shrink_rate / shrink_spread, keyed by its temperature
            try:
                rates = {float(t): r for t, r in dict(data[section].get(field, {})).items()}
                rates[float(sub)] = value
            except ValueError:
                raise ProfileError(f"--set {item.partition('=')[0]}: the key after {field} is a bath "
                                   f"temperature in C, e.g. material.{field}.77.5=0.17") from None
            value = rates
        data[section][field] = value
        sources[f"{section}.{field}"] = "--set"
    if temperature_c is not None:
        data["process"]["bath_temperature_c"] = temperature_c
        sources["process.bath_temperature_c"] = "--temperature"

    built = {section: _build(models[section], data[section], section, sources) for section in SECTIONS}
    sources = {key: origin for key, origin in sources.items() if not key.endswith(".*")}
    for section in SECTIONS:
        for field in fields[section]:
            sources.setdefault(f"{section}.{field}", "default")
    profile = Profile(name=Path(preset_name).stem, sources=dict(sorted(sources.items())), **built)
    _check_compatible(profile)
    if check_temperature:
        _check_bath_temperature(profile)
    return profile


def _check_compatible(profile: Profile) -> None:
    """The process must be printable on the printer: speeds within its limit, a line width its
    nozzle can lay (0.75-2 x the nozzle diameter, the usual slicer bounds)."""
    printer, process, src = profile.printer, profile.process, profile.sources
    for field in ("connector_speed_mm_s", "tile_speed_mm_s", "first_layer_speed_mm_s"):
        speed = getattr(process, field)
        if speed > printer.max_print_speed_mm_s:
            raise ProfileError(
                f"{src[f'process.{field}']}: process.{field} = {speed:g}: above printer "
                f"'{printer.name}' max_print_speed_mm_s {printer.max_print_speed_mm_s:g} "
                f"(allowed up to {printer.max_print_speed_mm_s:g} on this printer)"
            )
    lo, hi = 0.75 * printer.nozzle_diameter_mm, 2.0 * printer.nozzle_diameter_mm
    if not lo <= process.line_width_mm <= hi:
        raise ProfileError(
            f"{src['process.line_width_mm']}: process.line_width_mm = {process.line_width_mm:g}: a "
            f"{printer.nozzle_diameter_mm:g} mm nozzle lays {lo:g}-{hi:g} mm lines (allowed {lo:g}-{hi:g})"
        )


def _check_bath_temperature(profile: Profile) -> None:
    """The design bath and the heat bath (where set) within the material's measured rates."""
    temps = list(profile.material.shrink_rate)
    for field in ("bath_temperature_c", "heat_temperature_c"):
        temp = getattr(profile.process, field)
        if temp is None or temps[0] <= temp <= temps[-1]:
            continue
        origin = profile.sources.get(f"process.{field}", "default")
        raise ProfileError(
            f"{origin}: process.{field} = {temp:g}: material '{profile.material.name}' has shrink "
            f"rates measured at {', '.join(f'{t:g}' for t in temps)} C only (allowed {temps[0]:g}-{temps[-1]:g}); "
            f"rates are not extrapolated: choose a temperature in that range or record a measurement "
            f"with 'freeshell-fab calibrate record'"
        )


# ----------------------------------------------------------------------------- writing


def profile_to_toml(model: BaseModel) -> str:
    """A printer/material/process model as TOML text that loads back to an equal model.

    TOML has no null: fields that are None are left out (they load back as their None default).

    >>> print(profile_to_toml(load_material("pla")).splitlines()[0])
    name = "pla"
    """
    data = model.model_dump(mode="python", exclude_none=True)
    if isinstance(model, MaterialProfile):
        for table in ("shrink_rate", "shrink_spread"):  # TOML keys are strings
            data[table] = {f"{temp:g}": value for temp, value in data[table].items()}
    data = {key: list(value) if isinstance(value, tuple) else value for key, value in data.items()}
    # scalars first, tables last, as TOML requires
    ordered = dict(sorted(data.items(), key=lambda item: isinstance(item[1], dict)))
    return tomli_w.dumps(ordered, multiline_strings=True)


def save_material(material: MaterialProfile, path: str | os.PathLike) -> Path:
    """Write ``material`` as TOML to ``path`` atomically (e.g. ``<profiles-dir>/materials/<name>.toml``,
    which then overrides a shipped material of that name). Returns the path.

    >>> save_material(load_material("pla").model_copy(update={"shrink_rate": {75.0: 0.15}}), "me/materials/pla.toml")
    PosixPath('me/materials/pla.toml')
    """
    target = Path(path)
    if target.suffix != ".toml":
        raise ProfileError(f"{target}: a material profile file must end in .toml")
    if target.stem != material.name:
        raise ProfileError(f"{target}: file name must match material.name {material.name!r} (profiles are found by file name)")
    write_text_atomic(target, profile_to_toml(material))
    return target
