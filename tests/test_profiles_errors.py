"""Every bad profile file or value is one line naming the file, the field and the allowed range, exit 2."""

from __future__ import annotations

from pathlib import Path

import pytest

from freeshell_fab.errors import ProfileError
from freeshell_fab.profiles import PrinterProfile, resolve_profile
from freeshell_fab.profiles.loader import SHIPPED_DIR, load_printer

FOLDERS = {"printer": "printers", "material": "materials", "process": "processes", "preset": "presets"}


def _user_profile(root: Path, kind: str, name: str, text: str) -> Path:
    path = root / FOLDERS[kind] / f"{name}.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


def _shipped_text(kind: str, name: str) -> str:
    return (SHIPPED_DIR / FOLDERS[kind] / f"{name}.toml").read_text(encoding="utf-8")


def _variant(root: Path, kind: str, base: str, old: str, new: str) -> Path:
    """A user profile named 'bad' that is the shipped ``base`` with ``old`` replaced by ``new``, and a
    preset 'bad' that uses it."""
    text = _shipped_text(kind, base)
    assert old in text, f"{old!r} not in shipped {kind} {base}"
    text = text.replace(old, new)
    if kind in ("printer", "material"):
        text = text.replace(f'name = "{base}"', 'name = "bad"')
    path = _user_profile(root, kind, "bad", text)
    names = {"printer": "x1", "material": "pla", "process": "default", kind: "bad"}
    _user_profile(root, "preset", "bad", "".join(f'{k} = "{v}"\n' for k, v in names.items()))
    return path


def _fails(cli, *args: str) -> str:
    """Run the CLI, expect exit code 2 and one line on stderr; return that line."""
    result = cli(*args)
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: ") and "Traceback" not in result.output
    return lines[0]


def test_layer_height_zero_in_a_file(cli, tmp_path):
    path = _variant(tmp_path, "process", "default", "tile_layer_height_mm = 0.24", "tile_layer_height_mm = 0")
    line = _fails(cli, "profiles", "show", "bad", "--profiles-dir", tmp_path)
    assert line == f"error: {path}: process.tile_layer_height_mm = 0: must be >= 0.12 (allowed 0.12-0.32)"


def test_layer_height_zero_from_set(cli):
    line = _fails(cli, "profiles", "show", "x1-pla", "--set", "process.tile_layer_height_mm=0")
    assert line == "error: --set: process.tile_layer_height_mm = 0: must be >= 0.12 (allowed 0.12-0.32)"


def test_shrink_rate_of_one_and_a_half(cli, tmp_path):
    path = _variant(tmp_path, "material", "pla", "75 = 0.14", "75 = 1.5")
    line = _fails(cli, "profiles", "show", "bad", "--profiles-dir", tmp_path)
    assert line.startswith(f"error: {path}: material.shrink_rate")
    assert "1.5" in line and "0 <= rate < 1" in line


def test_layers_that_do_not_stack(cli, tmp_path):
    path = _variant(tmp_path, "process", "default", "tile_layer_height_mm = 0.24", "tile_layer_height_mm = 0.25")
    line = _fails(cli, "profiles", "show", "bad", "--profiles-dir", tmp_path)
    assert line.startswith(f"error: {path}: process: tile_layer_height_mm 0.25 must be a multiple of")
    assert "connector_layer_height_mm 0.06" in line and "allowed 0.12, 0.18, 0.24, 0.3" in line


def test_connector_band_that_is_not_a_whole_number_of_tile_layers(cli):
    line = _fails(cli, "profiles", "show", "x1-pla", "--set", "process.connector_thickness_mm=0.5")
    assert "connector_thickness_mm 0.5 must be a multiple of tile_layer_height_mm 0.24" in line
    assert "allowed 0.24, 0.48, 0.72" in line


def test_unknown_field_in_a_file(cli, tmp_path):
    path = _variant(tmp_path, "process", "default", "tile_layer_height_mm = 0.24", "tile_layer_hight_mm = 0.24")
    line = _fails(cli, "profiles", "show", "bad", "--profiles-dir", tmp_path)
    assert line.startswith(f"error: {path}: unknown field process.tile_layer_hight_mm: did you mean")
    assert "process.tile_layer_height_mm" in line


@pytest.mark.parametrize(
    "setting,expected",
    [
        ("process.tile_layer_hight_mm=0.3", "did you mean process.tile_layer_height_mm"),
        ("proces.tile_layer_height_mm=0.3", "unknown section 'proces': did you mean process?"),
        ("tile_layer_height_mm=0.3", "sections are printer, material, process"),
        ("process.tile_layer_height_mm", "expected section.field=value"),
        ("printer.bed_x_mm.7=1", "printer.bed_x_mm has no sub-keys"),
    ],
)
def test_unknown_or_malformed_set(cli, setting, expected):
    assert expected in _fails(cli, "profiles", "show", "x1-pla", "--set", setting)


def test_bad_toml_names_the_line(cli, tmp_path):
    path = _variant(tmp_path, "material", "pla", "density_g_cm3 = 1.24", "density_g_cm3 = = 1.24")
    line_number = next(i for i, line in enumerate(path.read_text().splitlines(), 1) if "= =" in line)
    line = _fails(cli, "profiles", "show", "bad", "--profiles-dir", tmp_path)
    assert line.startswith(f"error: {path}: TOML syntax error")
    assert f"line {line_number}" in line


def test_unknown_placeholder_in_a_template(cli, tmp_path):
    path = _variant(tmp_path, "printer", "mk4", "M140 S{first_layer_bed_temp_c:.0f}", "M140 S{bed_temperature}")
    line = _fails(cli, "profiles", "show", "bad", "--profiles-dir", tmp_path)
    assert line.startswith(f"error: {path}: printer.start_gcode: unknown placeholder {{bed_temperature}}")
    assert "allowed placeholders: nozzle_temp_c, bed_temp_c" in line


def test_unbalanced_brace_in_a_template():
    data = load_printer("mk4").model_dump()
    data["end_gcode"] = "M104 S{nozzle_temp_c\n"
    with pytest.raises(ValueError, match="bad template braces"):
        PrinterProfile.model_validate(data)


def test_purge_line_off_the_bed_is_refused(cli, tmp_path):
    path = _variant(tmp_path, "printer", "ender3", "G1 X0.1 Y200.0 Z0.3 F1500.0 E15", "G1 X0.1 Y230.0 Z0.3 F1500.0 E15")
    line = _fails(cli, "profiles", "show", "bad", "--profiles-dir", tmp_path)
    assert line.startswith(f"error: {path}: printer: start_gcode line ")
    assert "Y230.0 is outside the printer (allowed Y 0-220 mm)" in line


def test_start_code_must_leave_the_extruder_mode_the_profile_declares(cli, tmp_path):
    _variant(tmp_path, "printer", "mk4", "relative_e = true", "relative_e = false")
    line = _fails(cli, "profiles", "show", "bad", "--profiles-dir", tmp_path)
    assert "start_gcode leaves the extruder in M83 (relative E) but relative_e = false" in line


def test_value_of_the_wrong_type(cli):
    line = _fails(cli, "profiles", "show", "x1-pla", "--set", "printer.flavor=reprap")
    assert line == "error: --set: printer.flavor = 'reprap': Input should be 'marlin', 'klipper' or 'bambu'"
    line = _fails(cli, "profiles", "show", "x1-pla", "--set", "printer.bed_x_mm=wide")
    assert "printer.bed_x_mm = 'wide'" in line and "valid number" in line


def test_unknown_preset_lists_what_exists(cli):
    line = _fails(cli, "profiles", "show", "x1-pal")
    assert "unknown profile 'x1-pal'" in line and "x1-pla" in line and "mk4-pla" in line
    with pytest.raises(ProfileError, match=r"unknown preset 'x1-pal': did you mean x1-pla.*available: .*mk4-pla"):
        resolve_profile("x1-pal")


def test_unknown_printer_or_material_lists_what_exists(cli):
    line = _fails(cli, "profiles", "show", "x1-pla", "--material", "polyterr")
    assert "unknown material 'polyterr': did you mean polyterra" in line and "sanlv" in line
    line = _fails(cli, "profiles", "show", "x1-pla", "--printer", "mk5")
    assert "unknown printer 'mk5'" in line and "mk4" in line and "ender3" in line


def test_temperature_outside_the_measured_range(cli):
    line = _fails(cli, "profiles", "show", "x1-sanlv", "--temperature", "85")
    assert "--temperature: process.bath_temperature_c = 85" in line
    assert "measured at 70, 75, 80 C only (allowed 70-80)" in line


def test_process_too_fast_for_the_printer(cli):
    line = _fails(cli, "profiles", "show", "ender3-pla", "--set", "process.tile_speed_mm_s=300")
    assert line == (
        "error: --set: process.tile_speed_mm_s = 300: above printer 'ender3' max_print_speed_mm_s 150 "
        "(allowed up to 150 on this printer)"
    )


def test_line_width_the_nozzle_cannot_lay(cli):
    line = _fails(cli, "profiles", "show", "x1-pla", "--set", "process.line_width_mm=1.0")
    assert "process.line_width_mm = 1" in line and "allowed 0.3-0.8" in line


def test_material_temperatures_outside_their_own_range(cli, tmp_path):
    path = _variant(tmp_path, "material", "pla", "nozzle_temp_c = 220.0", "nozzle_temp_c = 240.0")
    line = _fails(cli, "profiles", "show", "bad", "--profiles-dir", tmp_path)
    assert line.startswith(f"error: {path}: material:")
    assert "nozzle_temp_c 240 is outside nozzle_temp_range_c [190, 230]" in line


def test_name_inside_a_file_must_match_its_file_name(cli, tmp_path):
    path = _user_profile(tmp_path, "material", "pla", _shipped_text("material", "pla").replace('name = "pla"', 'name = "plb"'))
    line = _fails(cli, "profiles", "show", "x1-pla", "--profiles-dir", tmp_path)
    assert line == f"error: {path}: material.name = 'plb': must match the file name 'pla'"


def test_missing_required_field(cli, tmp_path):
    path = _variant(tmp_path, "printer", "x1", 'flavor = "bambu"\n', "")
    line = _fails(cli, "profiles", "show", "bad", "--profiles-dir", tmp_path)
    assert line == f"error: {path}: printer.flavor is required but missing"


@pytest.mark.parametrize(
    "text,expected",
    [
        ('printer = "x1"\n', "preset.material is required"),
        ('printer = "x1"\nmaterial = 3\n', "preset.material = 3: must be a profile name"),
        ('printer = "x1"\nmaterial = "pla"\ncolour = "red"\n', "unknown preset key 'colour'"),
        ('printer = "x1"\nmaterial = "unobtainium"\n', "unknown material 'unobtainium'"),
    ],
)
def test_bad_presets(cli, tmp_path, text, expected):
    path = _user_profile(tmp_path, "preset", "broken", text)
    line = _fails(cli, "profiles", "show", "broken", "--profiles-dir", tmp_path)
    assert expected in line
    if "unknown material" not in expected:
        assert line.startswith(f"error: {path}: ")


def test_missing_profiles_dir(cli, tmp_path):
    line = _fails(cli, "profiles", "list", "--profiles-dir", tmp_path / "nowhere")
    assert f"{tmp_path / 'nowhere'}: profiles directory not found" in line


def test_options_that_only_apply_to_presets(cli):
    line = _fails(cli, "profiles", "show", "mk4", "--temperature", "75")
    assert "'mk4' is a printer profile" in line


def test_circular_beds_are_centred_on_the_origin():
    data = load_printer("generic-marlin").model_dump()
    data.update(bed_shape="circular", bed_x_mm=180.0, bed_y_mm=180.0, start_gcode="G28\nG1 X-85 Y0 Z0.3 F3000\nM82\n", end_gcode="M104 S0\n")
    assert PrinterProfile.model_validate(data).bed_shape == "circular"  # -85 is on a 180 mm round bed
    data["start_gcode"] = "G28\nG1 X-95 Y0 Z0.3 F3000\nM82\n"
    with pytest.raises(ValueError, match=r"X-95 is outside the printer \(allowed X -90-90 mm\)"):
        PrinterProfile.model_validate(data)


def test_relative_moves_are_not_checked_against_the_bed():
    data = load_printer("ender3").model_dump()
    data["end_gcode"] = "G91\nG1 Z-5 F600\nG90\nG1 X0 Y220\n"  # 5 mm down, relative: fine
    assert PrinterProfile.model_validate(data).end_gcode == data["end_gcode"]
