"""Moonraker (a mock of its endpoints, see hardware_mocks/moonraker.py), destination URLs, and fleets:
each plate to the next idle printer."""

from __future__ import annotations

import json

import pytest

from network_fixtures import assert_no_secret, error_lines, run_cli, small_plates  # noqa: F401 (fixture)

KEY = "moonKey-93b1e0"


@pytest.fixture()
def moonraker(request):
    from hardware_mocks.moonraker import MockMoonraker

    with MockMoonraker(api_key=KEY, print_seconds=1.0, **getattr(request, "param", {})) as server:
        yield server


def test_send_to_moonraker_uploads_starts_and_follows(moonraker, small_plates, tmp_path):
    log = tmp_path / "session.log"
    result = run_cli("send", small_plates.gcode, "--port", moonraker.url, "--api-key", KEY, "--log", log)
    assert result.exit_code == 0, result.output
    assert (moonraker.gcodes_dir / "plate.gcode").read_bytes() == small_plates.gcode.read_bytes()
    layers = small_plates.gcode.read_bytes().count(b";LAYER_CHANGE")
    assert f"complete 100.0% layer {layers}/{layers}" in log.read_text()
    assert_no_secret(KEY, result, [tmp_path])


def test_moonraker_wrong_key(moonraker, small_plates):
    result = run_cli("send", small_plates.gcode, "--port", moonraker.url, "--api-key", "nope")
    assert result.exit_code == 1
    assert error_lines(result) == [f"error: {moonraker.url}: the API key was refused (HTTP 401); check --api-key"]


@pytest.mark.parametrize("moonraker", [{"klippy_state": "shutdown"}], indirect=True)
def test_klipper_down_is_a_printer_error(moonraker, small_plates):
    result = run_cli("send", small_plates.gcode, "--port", moonraker.url, "--api-key", KEY)
    assert result.exit_code == 1
    [line] = error_lines(result)
    assert line.startswith(f"error: {moonraker.url}: printer error: Klipper is shutdown")
    assert moonraker.uploads == []


@pytest.mark.parametrize("moonraker", [{"fail_at": 50.0}], indirect=True)
def test_klipper_error_mid_print(moonraker, small_plates):
    result = run_cli("send", small_plates.gcode, "--port", moonraker.url, "--api-key", KEY)
    assert result.exit_code == 1
    assert error_lines(result) == [f"error: {moonraker.url}: printer error: MCU 'mcu' shutdown: Timer too close"]


@pytest.mark.parametrize("moonraker", [{"axis_maximum": (180.0, 180.0, 180.0)}], indirect=True)
def test_a_bed_smaller_than_the_profile_is_refused_before_any_work(moonraker, small_plates, tmp_path):
    result = run_cli("print", small_plates.mesh, "--profile", "mk4-pla", "--port", moonraker.url, "--api-key", KEY,
                     "--out", tmp_path / "job")
    assert result.exit_code == 1
    assert error_lines(result) == [f"error: {moonraker.url}: Klipper's axes end at 180 x 180 mm, short of the "
                                   "250 x 210 mm bed the G-code was made for; choose the matching --profile"]
    assert not (tmp_path / "job").exists()


def test_dry_run_checks_the_printer_and_sends_nothing(moonraker, small_plates, tmp_path):
    out = tmp_path / "job"
    result = run_cli("print", small_plates.mesh, "--size", "60", "--faces", "30", "--profile", "mk4-pla",
                     "--port", moonraker.url, "--api-key", KEY, "--dry-run", "--out", out)
    assert result.exit_code == 0, result.output
    job = json.loads((out / "job.json").read_text())
    assert job["status"] == "dry-run" and moonraker.uploads == []
    [check] = [c for c in job["checks"] if c["name"] == "destination"]
    assert check["message"] == f"{moonraker.url}: ready"


def test_fleet_gives_each_plate_to_the_next_idle_printer(small_plates, tmp_path):
    from hardware_mocks.moonraker import MockMoonraker
    from freeshell_fab.network import Fleet, Plate, SessionLog, parse_destination

    plates = []
    for k in range(1, 4):  # three plates, as a multi-plate job has
        path = tmp_path / f"plate{k}.gcode"
        path.write_bytes(small_plates.gcode.read_bytes() + f"; plate {k}\n".encode())
        plates.append(Plate(path))
    warnings = []
    with MockMoonraker(print_seconds=0.5) as a, MockMoonraker(print_seconds=0.5) as b, \
            MockMoonraker(busy=True) as busy:
        fleet = Fleet([parse_destination(s.url, env={}) for s in (busy, a, b)], warn=warnings.append)
        results = fleet.print_plates(plates, lambda status: None, SessionLog())
        assert [r.status for r in results] == ["completed"] * 3
        assert {r.destination for r in results} == {a.url, b.url}  # both idle printers worked, the busy one got none
        assert busy.uploads == [] and sorted(a.uploads + b.uploads) == ["plate1.gcode", "plate2.gcode", "plate3.gcode"]
        for result, plate in zip(results, plates):
            server = a if result.destination == a.url else b
            assert (server.gcodes_dir / plate.path.name).read_bytes() == plate.path.read_bytes()
    assert warnings == [f"left out: {busy.url}: printer busy: printing other.gcode (37 % done)"]


def test_repeated_port_sends_to_the_first_idle_printer(small_plates):
    from hardware_mocks.moonraker import MockMoonraker

    with MockMoonraker(busy=True) as busy, MockMoonraker(print_seconds=0.3) as idle:
        result = run_cli("send", small_plates.gcode, "--port", busy.url, "--port", idle.url)
        assert result.exit_code == 0, result.output
        assert busy.uploads == [] and idle.uploads == ["plate.gcode"]
        assert "warning: left out: " in result.output


def test_no_idle_printer_is_one_line(small_plates):
    from hardware_mocks.moonraker import MockMoonraker

    with MockMoonraker(busy=True) as one, MockMoonraker(klippy_state="error") as two:
        result = run_cli("send", small_plates.gcode, "--port", one.url, "--port", two.url)
    assert result.exit_code == 1
    [line] = error_lines(result)
    assert line.startswith(f"error: no printer is ready: {one.url}: printer busy") and f"{two.url}: printer error" in line


def test_fleet_file_names_printers_and_their_credentials(small_plates, tmp_path, monkeypatch):
    from hardware_mocks.moonraker import MockMoonraker

    with MockMoonraker(api_key=KEY, print_seconds=0.3) as server:
        fleet = tmp_path / "fleet.toml"
        fleet.write_text(f'[[printer]]\nname = "voron"\nport = "{server.url}"\napi_key_env = "VORON_KEY"\n')
        monkeypatch.setenv("VORON_KEY", KEY)
        result = run_cli("send", small_plates.gcode, "--fleet", fleet)
        assert result.exit_code == 0, result.output
        assert server.uploads == ["plate.gcode"]
        assert_no_secret(KEY, result)


@pytest.mark.parametrize("text, message", [
    ('[[printer]]\nport = "moonraker://h"\nspeed = 3\n', "printer.0.speed: Extra inputs are not permitted"),
    ('printer = []\n', "printer: List should have at least 1 item after validation, not 0"),
    ('[[printer]]\nport = "/dev/ttyACM0"\n', "printer /dev/ttyACM0: port '/dev/ttyACM0' is not a network printer"),
    ('[[printer]]\nport = "octoprint://h"\napi_key_env = "UNSET_VAR_X"\n', "api_key_env names UNSET_VAR_X, which is not set"),
    ('[[printer]\n', "not valid TOML"),
])
def test_bad_fleet_file_is_one_line_exit_2(small_plates, tmp_path, text, message):
    fleet = tmp_path / "fleet.toml"
    fleet.write_text(text)
    result = run_cli("send", small_plates.gcode, "--fleet", fleet)
    assert result.exit_code == 2
    [line] = error_lines(result)
    assert line.startswith(f"error: {fleet}: ") and message in line


@pytest.mark.parametrize("url, message", [
    ("octoprint://me:secret@host", "put no credential in the URL"),
    ("bambu://host", "a Bambu printer needs its serial number"),
    ("bambu://host?serial=1&use_ams=yes", "use_ams='yes' must be 0 or 1"),
    ("moonraker://host:99999", "the port is not a number from 1 to 65535"),
    ("moonraker://host?serial=1", "unknown option 'serial' for moonraker"),
    ("octoprint://host", "no API key (OctoPrint: Settings > API); give --api-key or set FREESHELL_OCTOPRINT_API_KEY"),
])
def test_bad_destination_is_one_line_exit_2(small_plates, url, message, monkeypatch):
    monkeypatch.delenv("FREESHELL_OCTOPRINT_API_KEY", raising=False)
    monkeypatch.delenv("FREESHELL_BAMBU_ACCESS_CODE", raising=False)
    result = run_cli("send", small_plates.gcode, "--port", url)
    assert result.exit_code == 2
    [line] = error_lines(result)
    assert message in line and "secret" not in line


def test_destination_label_parses_back_and_hides_the_credential():
    from freeshell_fab.network import parse_destination

    destination = parse_destination("bambu://10.0.0.7?serial=01S00A1&mqtt_port=18883&ftp_port=1990&timelapse=1",
                                    access_code="31415926")
    assert destination.port == 18883 and destination.options["ftp_port"] == "1990" and destination.flag("timelapse")
    assert parse_destination(destination.label, access_code="31415926") == destination
    assert "31415926" not in repr(destination) and "31415926" not in destination.label
    assert parse_destination("octoprint+https://octopi.local", api_key="k").port == 443


def test_a_3mf_cannot_go_to_octoprint(small_plates):
    result = run_cli("send", small_plates.gcode_3mf, "--port", "octoprint://127.0.0.1:9", "--api-key", "k")
    assert result.exit_code == 2
    assert error_lines(result) == ["error: octoprint://127.0.0.1:9 prints .gcode files but plate.gcode.3mf: "
                                   "use a Marlin/Klipper printer profile (e.g. --profile mk4-pla)"]
