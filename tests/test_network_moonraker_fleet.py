"""Moonraker (the real server from PyPI with a simulated Klipper behind it, hardware_mocks/moonraker.py),
destination URLs, and fleets: each plate to the next idle printer.

Three Moonraker servers for the module (each starts in a few seconds; the environment is made
once under ~/.cache/freeshell-fab). Tests that change a server's Klipper put it back.
"""

from __future__ import annotations

import json
import time

import pytest

from network_fixtures import assert_no_secret, error_lines, run_cli


@pytest.fixture(scope="module")
def servers():
    from freeshell_fab.hardware_mocks.moonraker import start_moonraker

    started = []
    try:
        for _ in range(3):
            started.append(start_moonraker(print_seconds=1.0))
        yield started
    finally:
        for server in started:
            server.stop()


@pytest.fixture()
def moonraker(servers):
    """An idle Moonraker (its Klipper as configured at start)."""
    server = servers[0]
    wait_idle(server)
    return server


def wait_idle(server, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while server.get("/printer/objects/query?print_stats")["status"]["print_stats"]["state"] in ("printing", "paused"):
        assert time.monotonic() < deadline, "the printer stayed busy"
        time.sleep(0.2)


def test_send_to_moonraker_uploads_starts_and_follows(moonraker, small_plates, tmp_path):
    log = tmp_path / "session.log"
    result = run_cli("send", small_plates.gcode, "--port", moonraker.url, "--api-key", moonraker.api_key, "--log", log)
    assert result.exit_code == 0, result.output
    assert (moonraker.gcodes_dir / "plate.gcode").read_bytes() == small_plates.gcode.read_bytes()
    assert 'SDCARD_PRINT_FILE FILENAME="plate.gcode"' in moonraker.klippy.scripts  # Moonraker started it on Klipper
    layers = small_plates.gcode.read_bytes().count(b";LAYER_CHANGE")
    assert f"complete 100.0% layer {layers}/{layers}" in log.read_text()
    assert_no_secret(moonraker.api_key, result, [tmp_path])


def test_moonraker_wrong_key(moonraker, small_plates):
    result = run_cli("send", small_plates.gcode, "--port", moonraker.url, "--api-key", "nope")
    assert result.exit_code == 1
    assert error_lines(result) == [f"error: {moonraker.url}: the API key was refused (HTTP 401); check --api-key"]


def test_klipper_down_is_a_printer_error(small_plates):
    from freeshell_fab.hardware_mocks.moonraker import start_moonraker

    server = start_moonraker(klippy_state="shutdown")
    try:
        result = run_cli("send", small_plates.gcode, "--port", server.url, "--api-key", server.api_key)
        assert result.exit_code == 1
        assert error_lines(result) == [f"error: {server.url}: printer error: Klipper is shutdown "
                                       "(Moonraker answers, Klipper does not: check the printer and klippy.log)"]
        assert not (server.gcodes_dir / "plate.gcode").exists()
    finally:
        server.stop()


def test_klipper_error_mid_print(moonraker, small_plates):
    moonraker.klippy.fail_at = 50.0
    try:
        result = run_cli("send", small_plates.gcode, "--port", moonraker.url, "--api-key", moonraker.api_key)
    finally:
        moonraker.klippy.fail_at = None
    assert result.exit_code == 1
    assert error_lines(result) == [f"error: {moonraker.url}: printer error: Move out of range: 300.000 10.000 0.300 [0.000]"]


def test_a_bed_smaller_than_the_profile_is_refused_before_any_work(moonraker, small_plates, tmp_path):
    toolhead = moonraker.klippy.objects["toolhead"]
    before = toolhead["axis_maximum"]
    toolhead["axis_maximum"] = [180.0, 180.0, 180.0, 0.0]
    try:
        result = run_cli("print", small_plates.mesh, "--profile", "mk4-pla", "--port", moonraker.url,
                         "--api-key", moonraker.api_key, "--out", tmp_path / "job")
    finally:
        toolhead["axis_maximum"] = before
    assert result.exit_code == 1
    assert error_lines(result) == [f"error: {moonraker.url}: Klipper's axes end at 180 x 180 mm, short of the "
                                   "250 x 210 mm bed the G-code was made for; choose the matching --profile"]
    assert not (tmp_path / "job").exists()


def test_dry_run_checks_the_printer_and_sends_nothing(moonraker, small_plates, tmp_path):
    out = tmp_path / "job"
    scripts = len(moonraker.klippy.scripts)
    result = run_cli("print", small_plates.mesh, "--size", "60", "--faces", "30", "--profile", "mk4-pla",
                     "--port", moonraker.url, "--api-key", moonraker.api_key, "--dry-run", "--out", out)
    assert result.exit_code == 0, result.output
    job = json.loads((out / "job.json").read_text())
    assert job["status"] == "dry-run" and len(moonraker.klippy.scripts) == scripts
    [check] = [c for c in job["checks"] if c["name"] == "destination"]
    assert check["message"] == f"{moonraker.url}: ready"


def test_fleet_gives_each_plate_to_the_next_idle_printer(servers, small_plates, tmp_path):
    from freeshell_fab.network import Fleet, PrintFile, SessionLog, parse_destination

    a, b, busy = servers
    for server in servers:
        wait_idle(server)
    busy.klippy.start_print("other.gcode", b"G28\n", seconds=60.0)
    plates = []
    for k in range(1, 4):  # three plates, as a multi-plate job has
        path = tmp_path / f"plate{k}.gcode"
        path.write_bytes(small_plates.gcode.read_bytes() + f"; plate {k}\n".encode())
        plates.append(PrintFile(path))
    warnings = []
    try:
        fleet = Fleet([parse_destination(s.url, api_key=s.api_key) for s in (busy, a, b)], warn=warnings.append)
        results = fleet.print_plates(plates, lambda status: None, SessionLog())
    finally:
        busy.klippy.cancel_print()
    assert [r.status for r in results] == ["completed"] * 3
    assert {r.destination for r in results} == {a.url, b.url}  # both idle printers worked, the busy one got none
    for result, plate in zip(results, plates):
        server = a if result.destination == a.url else b
        assert (server.gcodes_dir / plate.path.name).read_bytes() == plate.path.read_bytes()
        assert f'SDCARD_PRINT_FILE FILENAME="{plate.path.name}"' in server.klippy.scripts
    assert not any(p.path.name in s for p in plates for s in busy.klippy.scripts)
    [warning] = warnings
    assert warning.startswith(f"left out: {busy.url}: printer busy: printing other.gcode")


def test_no_ready_printer_is_one_line(servers, small_plates):
    a, b, _ = servers
    for server in servers:
        wait_idle(server)
    a.klippy.start_print("other.gcode", b"G28\n", seconds=60.0)
    try:  # --api-key goes to every --port: a's key is not b's
        result = run_cli("send", small_plates.gcode, "--port", a.url, "--port", b.url, "--api-key", a.api_key)
    finally:
        a.klippy.cancel_print()
    assert result.exit_code == 1
    [line] = error_lines(result)
    assert line.startswith(f"error: no printer is ready: {a.url}: printer busy: printing other.gcode")
    assert line.endswith(f"; {b.url}: the API key was refused (HTTP 401); check --api-key")


def test_fleet_file_names_printers_and_their_credentials(servers, small_plates, tmp_path, monkeypatch):
    a, b, _ = servers
    for server in servers:
        wait_idle(server)
    a.klippy.start_print("other.gcode", b"G28\n", seconds=60.0)
    fleet = tmp_path / "fleet.toml"
    fleet.write_text(f'[[printer]]\nname = "left"\nport = "{a.url}"\napi_key_env = "LEFT_KEY"\n\n'
                     f'[[printer]]\nname = "right"\nport = "{b.url}"\napi_key_env = "RIGHT_KEY"\n')
    monkeypatch.setenv("LEFT_KEY", a.api_key)
    monkeypatch.setenv("RIGHT_KEY", b.api_key)
    try:
        result = run_cli("send", small_plates.gcode, "--fleet", fleet)
    finally:
        a.klippy.cancel_print()
    assert result.exit_code == 0, result.output
    assert "warning: left out: " in result.output and f"printed plate.gcode on {b.url}" in result.output
    assert (b.gcodes_dir / "plate.gcode").read_bytes() == small_plates.gcode.read_bytes()
    assert_no_secret(a.api_key, result)
    assert_no_secret(b.api_key, result)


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


@pytest.fixture(scope="module")
def split_car(tmp_path_factory):
    """The car panel at 280 mm in 40 tiles: too long for the MK4's bed, a job of two plates."""
    from network_fixtures import run_cli as run

    folder = tmp_path_factory.mktemp("split-car")
    mesh = folder / "car.obj"
    assert run("example", "car", "-o", mesh).exit_code == 0
    return mesh


def test_a_split_job_prints_every_plate_in_order_on_one_printer(moonraker, split_car, tmp_path):
    before = len(moonraker.klippy.scripts)
    result = run_cli("print", split_car, "--size", "280", "--faces", "40", "--profile", "mk4-pla",
                     "--yes", "--port", moonraker.url, "--api-key", moonraker.api_key, "--out", tmp_path / "job")
    assert result.exit_code == 0, result.output
    report = json.loads((tmp_path / "job" / "job.json").read_text())
    files = [p["file"] for p in report["plates"]]
    assert len(files) >= 2 and all(p["status"] == "printed" for p in report["plates"])
    started = [s for s in moonraker.klippy.scripts[before:] if s.startswith("SDCARD_PRINT_FILE")]
    assert started == [f'SDCARD_PRINT_FILE FILENAME="{name}"' for name in files]  # each once, in order
    for name in files:
        assert (moonraker.gcodes_dir / name).read_bytes() == (tmp_path / "job" / name).read_bytes()


def test_a_split_job_waits_for_a_cleared_bed(moonraker, split_car, tmp_path):
    """Without --yes and without a terminal to ask on, the printer that printed plate 1 takes no
    other: the job stops and says how to print the rest."""
    wait_idle(moonraker)
    result = run_cli("print", split_car, "--size", "280", "--faces", "40", "--profile", "mk4-pla",
                     "--port", moonraker.url, "--api-key", moonraker.api_key, "--out", tmp_path / "job")
    assert result.exit_code == 1, result.output
    report = json.loads((tmp_path / "job" / "job.json").read_text())
    statuses = [p["status"] for p in report["plates"]]
    assert statuses[0] == "printed" and "printed" not in statuses[1:]
    resume = report["printer"]["resume_command"]
    assert all(f"send {tmp_path / 'job' / p['file']}" in resume for p in report["plates"][1:])
    assert report["plates"][0]["file"] not in resume
    assert_no_secret(moonraker.api_key, result, [tmp_path])


def test_the_klipper_preset_prints_through_moonraker(moonraker, small_plates, tmp_path):
    """The Voron 2.4 (voron24-pla) on a Klipper whose axes span its 250 x 250 mm bed: checked,
    uploaded, started and followed to the end; the file calls the printer's own PRINT_START."""
    toolhead = moonraker.klippy.objects["toolhead"]
    before = toolhead["axis_maximum"]
    toolhead["axis_maximum"] = [250.0, 250.0, 230.0, 0.0]
    try:
        result = run_cli("print", small_plates.mesh, "--size", "60", "--faces", "30", "--profile", "voron24-pla",
                         "--port", moonraker.url, "--api-key", moonraker.api_key, "--out", tmp_path / "job")
    finally:
        toolhead["axis_maximum"] = before
    assert result.exit_code == 0, result.output
    [plate] = json.loads((tmp_path / "job" / "job.json").read_text())["plates"]
    assert plate["status"] == "printed"
    sent = (moonraker.gcodes_dir / plate["file"]).read_text()
    assert sent == (tmp_path / "job" / plate["file"]).read_text()
    assert sent.split(";START_GCODE\n")[1].startswith("PRINT_START BED=")
    assert moonraker.klippy.scripts[-1] == f'SDCARD_PRINT_FILE FILENAME="{plate["file"]}"'
