"""``print`` / ``send`` to a Bambu printer in LAN mode: the mock of real servers in hardware_mocks/bambu.py
(implicit FTPS from pyftpdlib, an amqtt MQTT broker over TLS, the printer as an MQTT client)."""

from __future__ import annotations

import json
import zipfile

import pytest

from network_fixtures import assert_no_secret, error_lines, run_cli

CODE = "40712388"
SERIAL = "00M09A350100123"


@pytest.fixture()
def bambu(request):
    from freeshell_fab.hardware_mocks.bambu import MockBambu

    options = getattr(request, "param", {})
    with MockBambu(serial=SERIAL, access_code=CODE, print_seconds=1.5, **options) as printer:
        yield printer


def project_files(printer) -> list[dict]:
    return [r["print"] for r in printer.requests if r.get("print", {}).get("command") == "project_file"]


def test_print_uploads_the_archive_starts_it_and_follows_it_to_the_end(bambu, small_plates, tmp_path):
    out = tmp_path / "job"
    result = run_cli("print", small_plates.mesh, "--size", "60", "--faces", "30", "--profile", "x1-pla",
                     "--port", bambu.url, "--access-code", CODE, "--out", out)
    assert result.exit_code == 0, result.output
    archive = out / "plate.gcode.3mf"
    assert (bambu.sd_dir / "plate.gcode.3mf").read_bytes() == archive.read_bytes()  # arrived over FTPS, whole
    [command] = project_files(bambu)
    assert command["param"] == "Metadata/plate_1.gcode" and command["url"] == "ftp:///plate.gcode.3mf"
    assert command["use_ams"] is False and command["bed_leveling"] is True and command["subtask_name"] == "plate"
    job = json.loads((out / "job.json").read_text())
    assert job["status"] == "printed" and job["printer"]["summary"]["plates"][0]["status"] == "completed"
    log = (out / "printer.log").read_text()
    with zipfile.ZipFile(archive) as zipped:
        layers = zipped.read("Metadata/plate_1.gcode").count(b";LAYER_CHANGE")
    assert "RUNNING" in log and f"FINISH 100.0% layer {layers}/{layers}" in log  # followed to the end
    assert_no_secret(CODE, result, [out])


def test_wrong_access_code_is_refused_in_one_line(bambu, small_plates):
    result = run_cli("send", small_plates.gcode_3mf, "--port", bambu.url, "--access-code", "00000000")
    assert result.exit_code == 1
    [line] = error_lines(result)
    assert line.startswith(f"error: {bambu.url}: the access code was refused")
    assert bambu.uploads == [] and project_files(bambu) == []


@pytest.mark.parametrize("bambu", [{"sd_full": True}], indirect=True)
def test_full_sd_card_stops_the_upload(bambu, small_plates):
    result = run_cli("send", small_plates.gcode_3mf, "--port", bambu.url, "--access-code", CODE)
    assert result.exit_code == 1
    assert error_lines(result) == [f"error: {bambu.url}: printer error: the SD card is full (552); delete old files on the printer"]
    assert project_files(bambu) == []


@pytest.mark.parametrize("bambu", [{"fail_at": 40.0}], indirect=True)
def test_print_error_is_reported_with_its_code(bambu, small_plates, monkeypatch):
    monkeypatch.setenv("FREESHELL_BAMBU_ACCESS_CODE", CODE)
    result = run_cli("send", small_plates.gcode_3mf, "--port", bambu.url)
    assert result.exit_code == 1
    assert error_lines(result) == [f"error: {bambu.url}: printer error: the print failed (print_error 0x03004001)"]


@pytest.mark.parametrize("bambu", [{"busy": True}], indirect=True)
def test_busy_printer_gets_nothing(bambu, small_plates):
    result = run_cli("send", small_plates.gcode_3mf, "--port", bambu.url, "--access-code", CODE)
    assert result.exit_code == 1
    assert error_lines(result) == [f"error: {bambu.url}: printer busy: RUNNING someone-elses-job (37 % done)"]
    assert bambu.uploads == []


@pytest.mark.parametrize("bambu", [{"signed_only": True}], indirect=True)
def test_refused_unsigned_command_points_to_developer_mode(bambu, small_plates):
    result = run_cli("send", small_plates.gcode_3mf, "--port", bambu.url, "--access-code", CODE)
    assert result.exit_code == 1
    [line] = error_lines(result)
    assert "refused the print command" in line and "Developer Mode" in line


def test_printer_that_is_off_is_refused(small_plates):
    from freeshell_fab.hardware_mocks.bambu import free_port

    port = free_port()
    url = f"bambu://127.0.0.1?serial={SERIAL}&mqtt_port={port}"
    result = run_cli("send", small_plates.gcode_3mf, "--port", url, "--access-code", CODE)
    assert result.exit_code == 1
    assert error_lines(result) == [f"error: {url}: MQTT connection refused on port {port} (LAN mode on?)"]


def test_a_marlin_profile_cannot_go_to_a_bambu_printer(small_plates, tmp_path):
    url = f"bambu://127.0.0.1?serial={SERIAL}"
    result = run_cli("print", small_plates.mesh, "--profile", "mk4-pla", "--port", url, "--access-code", CODE,
                     "--out", tmp_path / "job")
    assert result.exit_code == 2
    assert error_lines(result) == [f"error: {url} prints .gcode.3mf files but the mk4 profile writes plate.gcode; "
                                   "use a Bambu profile (e.g. --profile x1-pla)"]
    assert not (tmp_path / "job").exists()  # refused before any work


def test_repeated_port_sends_to_the_first_idle_printer(small_plates):
    from freeshell_fab.hardware_mocks.bambu import MockBambu

    with MockBambu(serial="01S00A1", access_code=CODE, busy=True) as busy, \
            MockBambu(serial="01S00A2", access_code=CODE, print_seconds=0.5) as idle:
        result = run_cli("send", small_plates.gcode_3mf, "--port", busy.url, "--port", idle.url, "--access-code", CODE)
        assert result.exit_code == 0, result.output
        assert busy.uploads == [] and idle.uploads == ["plate.gcode.3mf"]
        assert f"warning: left out: {busy.url}: printer busy" in result.output
        assert f"printed plate.gcode.3mf on {idle.url}" in result.output
