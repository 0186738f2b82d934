"""Every command with only its required arguments, on every shipped preset and printer.

A default must never be refused: each run exits 0, or, where no output is possible with that
profile (a material that shrinks too little to close any gap), exits 2 with one line that names
the fix. The inputs are a small cap (the example hemisphere at 30 mm, ~25 tiles at the profile's
12 mm edges) and the files the commands themselves make from it.
"""

from __future__ import annotations

import re

import pytest

from freeshell_fab.profiles.loader import SHIPPED_DIR

PRESETS = sorted(p.stem for p in (SHIPPED_DIR / "presets").glob("*.toml"))
PRINTERS = sorted(p.stem for p in (SHIPPED_DIR / "printers").glob("*.toml"))
#: (option, value) pairs: each preset alone, and each printer with the default preset's material
PROFILES = [("--profile", p) for p in PRESETS] + [("--printer", p) for p in PRINTERS]

#: Profiles that cannot make a plate with every default, and the fix their one-line error names.
#: Polyterra shrinks 0.04 at the default 75 C bath (Table 2): no gap a connector can close.
REFUSED = {("--profile", "x1-polyterra"): re.compile("another filament|a material that shrinks more")}

#: Commands that take a profile, as argument lists (after the profile option is added).
PROFILE_COMMANDS = {
    "flatten": lambda f: ["flatten", f["mesh"], "-o", f["out"] / "layout.json"],
    "plate": lambda f: ["plate", f["mesh"], "-o", f["out"] / "plate.3mf"],
    "slice": lambda f: ["slice", f["mesh"], "-o", f["out"] / "plate.gcode"],
    "print": lambda f: ["print", f["mesh"], "--out", f["out"] / "job"],
    "predict": lambda f: ["predict", f["layout"]],
    "calibrate gap-rate": lambda f: ["calibrate", "gap-rate", "-o", f["out"] / "gap.gcode"],
    "calibrate shrink": lambda f: ["calibrate", "shrink", "-o", f["out"] / "shrink.gcode"],
    "calibrate tile-speed": lambda f: ["calibrate", "tile-speed", "-o", f["out"] / "speed.gcode"],
    "calibrate record": lambda f: ["calibrate", "record", "--material", "pla", "--test", "shrink",
                                   "-m", "75:20:17.2", "--profiles-dir", f["out"] / "profiles"],
}
#: Commands that take no profile.
PLAIN_COMMANDS = {
    "example": lambda f: ["example", "mask", "-o", f["out"] / "mask.obj"],
    "mesh": lambda f: ["mesh", f["mesh"]],
    "preview": lambda f: ["preview", f["gcode"], "-o", f["out"] / "preview.svg"],
    "send": lambda f: ["send", f["gcode"]],
    "evaluate": lambda f: ["evaluate", f["mesh"], "--target", f["mesh"]],
    "profiles list": lambda f: ["profiles", "list"],
}

#: commands that print or record with any material: calibration exists to measure a weak one, and
#: predict's answer for it is which connectors stay open
_NO_SHRINK_CHECK = {"calibrate gap-rate", "calibrate shrink", "calibrate tile-speed", "calibrate record", "predict"}


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """A small cap, its layout (x1-pla) and its G-code (mk4-pla), made with the CLI itself."""
    from typer.testing import CliRunner

    from freeshell_fab.cli import app

    folder = tmp_path_factory.mktemp("defaults-inputs")
    run = CliRunner().invoke
    steps = [
        ["example", "hemisphere", "-o", folder / "hemisphere.obj"],
        ["mesh", folder / "hemisphere.obj", "--size", "30", "--no-remesh", "-o", folder / "cap.obj"],
        ["flatten", folder / "cap.obj", "-o", folder / "cap.layout.json"],
        ["slice", folder / "cap.layout.json", "--profile", "mk4-pla", "-o", folder / "cap.gcode"],
    ]
    for args in steps:
        result = run(app, [str(a) for a in args], catch_exceptions=False)
        assert result.exit_code == 0, result.output
    return {"mesh": folder / "cap.obj", "layout": folder / "cap.layout.json", "gcode": folder / "cap.gcode"}


def _check(result, refused_fix: re.Pattern | None) -> None:
    lines = [line for line in result.stderr.splitlines() if line.startswith("error")]
    if refused_fix is None:
        assert result.exit_code == 0, result.stderr[-2000:]
        assert not lines, lines
        return
    assert result.exit_code == 2, result.stderr[-2000:]
    assert len(lines) == 1 and refused_fix.search(lines[0]), lines


@pytest.mark.parametrize("option", PROFILES, ids=[f"{o[2:]}={v}" for o, v in PROFILES])
@pytest.mark.parametrize("command", sorted(PROFILE_COMMANDS))
def test_every_profile_command_works_on_its_defaults(cli, inputs, tmp_path, monkeypatch, command, option):
    monkeypatch.chdir(tmp_path)  # outputs that default to the working folder land here
    args = PROFILE_COMMANDS[command]({**inputs, "out": tmp_path}) + list(option)
    refused = None if command in _NO_SHRINK_CHECK else REFUSED.get(option)
    _check(cli(*args), refused)


@pytest.mark.parametrize("command", sorted(PLAIN_COMMANDS))
def test_every_plain_command_works_on_its_defaults(cli, inputs, tmp_path, monkeypatch, command):
    monkeypatch.chdir(tmp_path)
    _check(cli(*PLAIN_COMMANDS[command]({**inputs, "out": tmp_path})), None)


@pytest.mark.parametrize("option", PROFILES, ids=[f"{o[2:]}={v}" for o, v in PROFILES])
def test_profiles_show_resolves_every_shipped_name(cli, option):
    name = option[1]
    _check(cli("profiles", "show", name), None)
