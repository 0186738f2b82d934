"""``profiles list`` and ``profiles show``: what exists, resolved values, units and origins."""

from __future__ import annotations

import json

from freeshell_fab.profiles.loader import SHIPPED_DIR


def test_list_shows_printers_materials_with_rates_and_presets(cli):
    result = cli("profiles", "list")
    assert result.exit_code == 0, result.output
    out = result.output
    for name in ("x1", "mk4", "mk3s", "ender3", "generic-marlin", "x1-pla", "mk4-pla", "x1-polyterra", "default"):
        assert name in out
    polyterra = next(line for line in out.splitlines() if "│ polyterra " in line)
    assert "0.04" in polyterra and "0.06" in polyterra
    sanlv = next(line for line in out.splitlines() if "│ sanlv " in line)
    assert [cell.strip() for cell in sanlv.split("│")[3:6]] == ["0.11", "0.14", "0.21"]


def test_list_json(cli, tmp_path):
    (tmp_path / "materials").mkdir()
    (tmp_path / "materials" / "pla.toml").write_text((SHIPPED_DIR / "materials" / "pla.toml").read_text())
    result = cli("profiles", "list", "--json", "--profiles-dir", tmp_path)
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert data["materials"]["polyterra"]["shrink_rate"] == {"70": 0.04, "75": 0.04, "80": 0.06}
    assert data["materials"]["pla"]["file"] == str(tmp_path / "materials" / "pla.toml")
    assert data["printers"]["x1"]["bed_mm"] == [256.0, 256.0, 256.0] and data["printers"]["x1"]["can_stream"] is False
    assert data["presets"]["x1-polyterra"]["material"] == "polyterra"


def test_show_lists_every_value_with_unit_and_origin(cli):
    result = cli("profiles", "show", "mk4-pla", "--set", "process.tile_layer_height_mm=0.3",
                 "--set", "process.connector_thickness_mm=0.6", "--temperature", "80")
    assert result.exit_code == 0, result.output
    rows = {}
    for line in result.output.splitlines():
        cells = [cell.strip() for cell in line.split("│")]
        if len(cells) == 6 and "." in cells[1]:
            rows[cells[1]] = cells[2:5]
    assert rows["printer.bed_x_mm"][:2] == ["250", "mm"]
    assert rows["printer.bed_x_mm"][2].endswith("profiles/printers/mk4.toml")
    assert rows["process.tile_layer_height_mm"] == ["0.3", "mm", "--set"]
    assert rows["process.bath_temperature_c"] == ["80", "°C", "--temperature"]
    assert rows["process.tile_speed_mm_s"][1] == "mm/s"
    assert rows["material.first_layer_bed_temp_c"][2] == "default"
    assert "shrink rate the layout may use at 80 °C: 0.18" in result.output


def test_show_json(cli):
    result = cli("profiles", "show", "x1-sanlv", "--temperature", "77.5", "--json")
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert abs(data["shrink_rate_at_bath"] - 0.175) < 1e-12
    assert data["process"]["bath_temperature_c"] == {"value": 77.5, "unit": "°C", "source": "--temperature"}
    assert data["printer"]["max_accel_mm_s2"]["unit"] == "mm/s²"
    assert data["material"]["shrink_rate"]["source"].endswith("profiles/materials/sanlv.toml")


def test_show_a_single_profile(cli):
    result = cli("profiles", "show", "polyterra", "--json")
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert list(data) == ["name", "material"]
    assert data["material"]["density_g_cm3"]["value"] == 1.31
    assert data["material"]["first_layer_nozzle_temp_c"]["source"] == "default"


def test_profiles_help(cli):
    result = cli("profiles", "--help")
    assert result.exit_code == 0 and "list" in result.output and "show" in result.output
