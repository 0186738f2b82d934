"""Shipped profiles load, presets resolve, values compose in the documented order and round-trip."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from freeshell_fab.errors import ProfileError
from freeshell_fab.profiles import (
    MaterialProfile,
    PrinterProfile,
    ProcessProfile,
    list_profiles,
    load_material,
    load_printer,
    resolve_profile,
)
from freeshell_fab.profiles.loader import SHIPPED_DIR, load_process, profile_to_toml, read_preset, save_material

#: The paper's Table 2: shrink rate at 70 / 75 / 80 C.
TABLE_2 = {
    "bamboo": (0.10, 0.14, 0.18),
    "polylite": (0.13, 0.18, 0.27),
    "tinmorry": (0.10, 0.13, 0.14),
    "polyterra": (0.04, 0.04, 0.06),
    "esun": (0.11, 0.12, 0.13),
    "sanlv": (0.11, 0.14, 0.21),
}
PRINTER_BEDS = {
    "x1": (256, 256, 256),
    "mk4": (250, 210, 220),
    "mk3s": (250, 210, 210),
    "ender3": (220, 220, 250),
    "cr10-s5": (500, 500, 500),
    "voron24": (250, 250, 230),
}
SHIPPED = list_profiles()


def test_shipped_dir_is_the_repository_profiles_folder():
    assert SHIPPED_DIR == Path(__file__).resolve().parents[1] / "profiles"
    for folder in ("printers", "materials", "processes", "presets"):
        assert (SHIPPED_DIR / folder).is_dir()


def test_the_required_profiles_are_shipped():
    assert set(SHIPPED["printer"]) >= {"x1", "mk4", "mk3s", "ender3", "cr10-s5", "generic-marlin"}
    assert set(SHIPPED["material"]) >= {"pla", *TABLE_2}
    assert "default" in SHIPPED["process"]
    assert set(SHIPPED["preset"]) >= {"x1-pla", "mk4-pla", "mk3s-pla", "ender3-pla", "cr10-s5-pla", "generic-marlin-pla"} | {
        f"x1-{vendor}" for vendor in TABLE_2
    }


def _rendered(printer, nozzle_c, bed_c, bounds) -> tuple[str, str]:
    """The printer's start and end G-code as the writer fills them, for these temperatures (C) and
    print area (xmin, ymin, xmax, ymax; mm)."""
    from freeshell_fab.slicer.gcode import fill_template, template_values

    temps = {"nozzle_temp_c": nozzle_c, "first_layer_nozzle_temp_c": nozzle_c, "bed_temp_c": bed_c,
             "first_layer_bed_temp_c": bed_c}
    values = template_values(printer, temps, bounds)
    return tuple(fill_template(getattr(printer, field), values, printer.name, field) for field in ("start_gcode", "end_gcode"))


@pytest.mark.parametrize("name", sorted(SHIPPED["printer"]))
def test_every_shipped_printer_loads(name):
    printer = load_printer(name)
    assert isinstance(printer, PrinterProfile) and printer.name == name
    # the templates must render with the documented values, and purge/park moves stay on the bed
    start, end = _rendered(printer, 215, 60, (30.0, 40.0, 180.0, 170.0))
    assert "{" not in start and "{" not in end
    if printer.flavor == "klipper":  # homing, heating and parking are the printer's own macros
        assert start.split()[:3] == ["PRINT_START", "BED=60", "EXTRUDER=215"] and end.split()[0] == "PRINT_END"
        return
    assert "G28" in start
    assert "M104 S0" in end and "M140 S0" in end
    # heats the bed and waits for bed and nozzle before printing
    for command in ("M140 S60", "M190 S60", "S215"):
        assert command in start
    assert "M109" in start


@pytest.mark.parametrize("name,bed", sorted(PRINTER_BEDS.items()))
def test_printer_build_volumes(name, bed):
    printer = load_printer(name)
    assert (printer.bed_x_mm, printer.bed_y_mm, printer.max_z_mm) == bed


def test_x1_is_the_bambu_file_printer():
    x1 = load_printer("x1")
    assert x1.flavor == "bambu" and not x1.can_stream and x1.bambu_model_id == "BL-P001"
    # bed levelling limited to the print area, with the sizes derived from the area
    start = _rendered(x1, 220, 55, (20, 30, 200, 180))[0]
    assert "G29 A X20.0 Y30.0 I180.0 J150.0" in start


def test_mk4_levels_the_print_area():
    mk4 = load_printer("mk4")
    start = _rendered(mk4, 215, 60, (10, 20, 110, 70))[0]
    assert "M555 X10.0 Y20.0 W100.0 H50.0" in start and "G29 P1" in start
    assert mk4.flavor == "marlin" and mk4.can_stream and mk4.relative_e


@pytest.mark.parametrize("name", sorted(SHIPPED["material"]))
def test_every_shipped_material_loads(name):
    material = load_material(name)
    assert isinstance(material, MaterialProfile) and material.name == name
    assert list(material.shrink_rate) == [70.0, 75.0, 80.0]


@pytest.mark.parametrize("vendor,rates", sorted(TABLE_2.items()))
def test_vendor_rates_are_the_papers_table_2(vendor, rates):
    material = load_material(vendor)
    assert [material.shrink_rate_at(t) for t in (70, 75, 80)] == pytest.approx(list(rates), abs=1e-12)


def test_generic_pla_is_bamboo_like_and_x1_pla_uses_014_at_75c():
    assert load_material("pla").shrink_rate == load_material("bamboo").shrink_rate
    assert resolve_profile("x1-pla").shrink_rate() == pytest.approx(0.14, abs=1e-12)


def test_default_process_is_the_papers():
    process = load_process("default")
    assert isinstance(process, ProcessProfile)
    assert process.connector_layer_height_mm == 0.06 and process.connector_speed_mm_s == 100
    assert 0.24 <= process.tile_layer_height_mm <= 0.3 and process.tile_speed_mm_s >= 100
    assert process.slot_clearance_mm == 0.36 and process.bath_temperature_c == 75


@pytest.mark.parametrize("name", sorted(SHIPPED["preset"]))
def test_every_preset_resolves(name):
    spec = read_preset(name)
    profile = resolve_profile(name)
    assert profile.name == name
    assert (profile.printer.name, profile.material.name) == (spec["printer"], spec["material"])
    # every field of every section has a recorded origin
    for section, model in (("printer", profile.printer), ("material", profile.material), ("process", profile.process)):
        for field in type(model).model_fields:
            assert f"{section}.{field}" in profile.sources
    assert 0 < profile.shrink_rate() < 1


def test_sources_name_the_files():
    profile = resolve_profile("mk4-pla")
    assert profile.sources["printer.bed_x_mm"].endswith("profiles/printers/mk4.toml")
    assert profile.sources["material.shrink_rate"].endswith("profiles/materials/pla.toml")
    assert profile.sources["process.tile_layer_height_mm"].endswith("profiles/processes/default.toml")
    assert profile.sources["material.first_layer_bed_temp_c"] == "default"


@pytest.mark.parametrize("temperature,expected", [(70, 0.11), (72.5, 0.125), (75, 0.14), (77.5, 0.175), (80, 0.21)])
def test_sanlv_interpolates_linearly_between_measurements(temperature, expected):
    assert load_material("sanlv").shrink_rate_at(temperature) == pytest.approx(expected, abs=1e-12)
    assert resolve_profile("x1-sanlv", temperature_c=temperature).shrink_rate() == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize("temperature", [69.9, 80.5, 95])
def test_rates_are_not_extrapolated_outside_70_80c(temperature):
    with pytest.raises(ProfileError, match=r"measured at 70, 75, 80 C"):
        load_material("sanlv").shrink_rate_at(temperature)
    with pytest.raises(ProfileError, match=r"--temperature: process.bath_temperature_c = .*allowed 70-80"):
        resolve_profile("x1-sanlv", temperature_c=temperature)
    # the model may still be resolved for other work (printing calibration sheets), on request
    profile = resolve_profile("x1-sanlv", temperature_c=temperature, check_temperature=False)
    with pytest.raises(ProfileError, match="no shrink rate measured at"):
        profile.shrink_rate()


def test_printer_and_material_options_replace_the_presets():
    profile = resolve_profile("x1-pla", printer="mk4", material="polyterra")
    assert profile.printer.name == "mk4" and profile.material.name == "polyterra"
    assert profile.sources["printer.bed_y_mm"].endswith("mk4.toml")
    assert profile.shrink_rate() == pytest.approx(0.04)


def test_set_overrides_parse_toml_scalars_and_record_their_source():
    profile = resolve_profile(
        "x1-pla",
        overrides=[
            "process.tile_layer_height_mm=0.3",
            "process.connector_thickness_mm=0.6",
            "printer.relative_e=true",
            'material.vendor="Acme"',
            "material.description=plain words stay a string",
            "material.nozzle_temp_range_c=[200, 240]",
            "material.shrink_rate.75=0.16",
        ],
        temperature_c=75,
    )
    assert profile.process.tile_layer_height_mm == 0.3
    assert profile.material.vendor == "Acme" and profile.material.description == "plain words stay a string"
    assert profile.material.nozzle_temp_range_c == (200.0, 240.0)
    assert profile.material.shrink_rate == {70.0: 0.10, 75.0: 0.16, 80.0: 0.18}
    assert profile.shrink_rate() == pytest.approx(0.16)
    assert profile.sources["process.tile_layer_height_mm"] == "--set"
    assert profile.sources["material.shrink_rate"] == "--set"
    assert profile.sources["process.bath_temperature_c"] == "--temperature"


def test_later_overrides_win():
    profile = resolve_profile("x1-pla", overrides=["process.bath_temperature_c=70"], temperature_c=80)
    assert profile.process.bath_temperature_c == 80
    profile = resolve_profile("x1-pla", overrides=["process.tile_speed_mm_s=120", "process.tile_speed_mm_s=130"])
    assert profile.process.tile_speed_mm_s == 130


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


def _copy_shipped(kind_folder: str, name: str, dest: Path, replace: tuple[str, str] | None = None) -> Path:
    text = (SHIPPED_DIR / kind_folder / f"{name}.toml").read_text(encoding="utf-8")
    if replace:
        assert replace[0] in text
        text = text.replace(*replace)
    return _write(dest / kind_folder / f"{name}.toml", text)


def test_user_dir_replaces_shipped_profiles_by_name(tmp_path):
    user = _copy_shipped("materials", "pla", tmp_path, ("75 = 0.14", "75 = 0.15"))
    _write(tmp_path / "presets" / "mine.toml", 'printer = "mk4"\nmaterial = "pla"\n')
    profile = resolve_profile("x1-pla", profiles_dir=tmp_path)
    assert profile.shrink_rate() == pytest.approx(0.15)
    assert profile.sources["material.shrink_rate"] == str(user)
    # shipped profiles not replaced stay available, and user presets appear beside shipped ones
    assert profile.printer.name == "x1"
    assert resolve_profile("mine", profiles_dir=tmp_path).printer.name == "mk4"
    found = list_profiles(tmp_path)
    assert found["material"]["pla"] == user and found["material"]["sanlv"].is_relative_to(SHIPPED_DIR)


def test_user_dir_from_environment(tmp_path, monkeypatch):
    _copy_shipped("materials", "pla", tmp_path, ("75 = 0.14", "75 = 0.16"))
    monkeypatch.setenv("FREESHELL_PROFILES", str(tmp_path))
    assert resolve_profile("x1-pla").shrink_rate() == pytest.approx(0.16)
    # an explicit directory wins over the environment
    other = tmp_path / "other"
    _copy_shipped("materials", "pla", other, ("75 = 0.14", "75 = 0.17"))
    assert resolve_profile("x1-pla", profiles_dir=other).shrink_rate() == pytest.approx(0.17)


def test_preset_tables_override_fields_and_are_dropped_with_their_profile(tmp_path):
    preset = _write(
        tmp_path / "presets" / "tuned.toml",
        'description = "tuned"\nprinter = "x1"\n'
        '[material]\nprofile = "pla"\nnozzle_temp_c = 215.0\n'
        "[process]\nbath_temperature_c = 78.0\n",
    )
    profile = resolve_profile("tuned", profiles_dir=tmp_path)
    assert profile.material.nozzle_temp_c == 215 and profile.process.bath_temperature_c == 78
    assert profile.sources["material.nozzle_temp_c"] == str(preset)
    assert profile.shrink_rate() == pytest.approx(0.14 + 3 / 5 * 0.04)
    # --material replaces the preset's material, so its tweak to another filament is not applied
    replaced = resolve_profile("tuned", material="sanlv", profiles_dir=tmp_path)
    assert replaced.material.nozzle_temp_c == load_material("sanlv").nozzle_temp_c
    assert replaced.process.bath_temperature_c == 78


@pytest.mark.parametrize(
    "kind,name", [(kind, name) for kind in ("printer", "material", "process") for name in sorted(SHIPPED[kind])]
)
def test_round_trip_through_toml(kind, name, tmp_path):
    loader = {"printer": load_printer, "material": load_material, "process": load_process}[kind]
    original = loader(name)
    text = profile_to_toml(original)
    tomllib.loads(text)  # valid TOML
    path = _write(tmp_path / f"{name}.toml", text)
    assert loader(path) == original
    assert loader(path).model_dump() == original.model_dump()


def test_round_trip_keeps_fractional_temperatures_and_optional_fields(tmp_path):
    material = load_material("sanlv").model_copy(
        update={"shrink_rate": {72.5: 0.125, 77.5: 0.175}, "first_layer_nozzle_temp_c": 215.0}
    )
    material = MaterialProfile.model_validate(material.model_dump())
    path = save_material(material, tmp_path / "materials" / "sanlv.toml")
    assert load_material(path) == material
    # and, saved into a user profile dir, it replaces the shipped material for every preset
    profile = resolve_profile("x1-sanlv", profiles_dir=tmp_path, temperature_c=75)
    assert profile.shrink_rate() == pytest.approx(0.15)


def test_save_material_is_atomic_and_checks_the_name(tmp_path):
    material = load_material("pla")
    with pytest.raises(ProfileError, match="must match material.name 'pla'"):
        save_material(material, tmp_path / "other.toml")
    with pytest.raises(ProfileError, match=r"must end in \.toml"):
        save_material(material, tmp_path / "pla.json")
    save_material(material, tmp_path / "pla.toml")
    assert [p.name for p in tmp_path.iterdir()] == ["pla.toml"]  # no temporary left behind


def test_set_one_shrink_rate_point_by_temperature():
    profile = resolve_profile("x1-pla", overrides=["material.shrink_rate.77.5=0.17", "material.shrink_rate.75.0=0.15"])
    assert profile.material.shrink_rate == {70.0: 0.10, 75.0: 0.15, 77.5: 0.17, 80.0: 0.18}
    assert resolve_profile("x1-pla", overrides=["material.shrink_rate.77.5=0.17"], temperature_c=76.25).shrink_rate() \
        == pytest.approx((0.14 + 0.17) / 2)
    with pytest.raises(ProfileError, match="the key after shrink_rate is a bath temperature"):
        resolve_profile("x1-pla", overrides=["material.shrink_rate.hot=0.3"])
