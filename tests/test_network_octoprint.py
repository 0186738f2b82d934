"""``send`` and ``print`` to a real OctoPrint server (PyPI ``octoprint``, its virtual printer) on 127.0.0.1.

One server for the module (start-up takes 10-30 s; its environment is made once under
``~/.cache/freeshell-fab``, see ``hardware_mocks/octoprint.py``). The virtual printer simulates
moves at their feed rate; ``M220 S100000`` sent to it before each print makes a plate take
seconds instead of its real 15 minutes (the uploaded bytes are the plate's, unchanged).
"""

from __future__ import annotations

import _thread
import signal
import threading
import time
import urllib.request

import pytest

from network_fixtures import assert_no_secret, error_lines, run_cli

KEY = "FreeshellOctoKey5f2c9a"


@pytest.fixture(scope="module")
def octoprint():
    from freeshell_fab.hardware_mocks.octoprint import start_octoprint

    server = start_octoprint(KEY, bed_mm=(250.0, 210.0, 220.0))
    yield server
    server.stop()


@pytest.fixture()
def idle(octoprint):
    """The server, idle, with fast simulated moves."""
    octoprint.wait_operational()
    octoprint.api("POST", "/api/printer/command", {"commands": ["M220 S100000"]})
    return octoprint


def download(server, name: str) -> bytes:
    request = urllib.request.Request(f"http://127.0.0.1:{server.port}/downloads/files/local/{name}",
                                     headers={"X-Api-Key": server.api_key})
    with urllib.request.urlopen(request, timeout=30) as reply:
        return reply.read()


def test_send_uploads_the_same_bytes_and_follows_the_job_to_its_end(idle, small_plates, tmp_path):
    log = tmp_path / "session.log"
    result = run_cli("send", small_plates.gcode, "--port", idle.url, "--api-key", KEY, "--log", log)
    assert result.exit_code == 0, result.output
    assert download(idle, "plate.gcode") == small_plates.gcode.read_bytes()
    record = idle.api("GET", "/api/files/local/plate.gcode")["prints"]
    assert record["success"] >= 1 and record["last"]["success"] is True  # it ran on the virtual printer, to its end
    assert idle.api("GET", "/api/job")["progress"]["completion"] == 100.0
    text = log.read_text()
    assert "Printing" in text and "completed" in text
    assert_no_secret(KEY, result, [tmp_path])


def test_print_runs_the_job_on_octoprint_and_keeps_the_key_out_of_the_job_folder(idle, small_plates, tmp_path, monkeypatch):
    import json

    monkeypatch.setenv("FREESHELL_OCTOPRINT_API_KEY", KEY)
    out = tmp_path / "job"
    result = run_cli("print", small_plates.mesh, "--size", "60", "--faces", "30", "--profile", "mk4-pla",
                     "--port", idle.url, "--out", out)
    assert result.exit_code == 0, result.output
    job = json.loads((out / "job.json").read_text())
    assert job["status"] == "printed" and job["printer"]["status"] == "completed"
    plate = job["printer"]["summary"]["plates"][0]
    assert plate["bytes"] == (out / "plate.gcode").stat().st_size and plate["destination"] == idle.url
    assert download(idle, "plate.gcode") == (out / "plate.gcode").read_bytes()
    assert any(c["name"] == "destination" and c["passed"] for c in job["checks"])
    assert_no_secret(KEY, result, [out])


def test_wrong_key_is_one_line_and_exit_1(idle, small_plates, tmp_path):
    result = run_cli("send", small_plates.gcode, "--port", idle.url, "--api-key", "not-the-key")
    assert result.exit_code == 1
    assert error_lines(result) == [f"error: {idle.url}: the API key was refused (HTTP 403); check --api-key"]
    assert "" not in result.output.splitlines(), repr(result.output)  # no empty line before it (a bar never drawn)
    assert "Traceback" not in result.output


def test_server_down_is_refused(small_plates):
    from freeshell_fab.hardware_mocks.octoprint import free_port

    port = free_port()
    result = run_cli("send", small_plates.gcode, "--port", f"octoprint://127.0.0.1:{port}", "--api-key", KEY)
    assert result.exit_code == 1
    assert error_lines(result) == [f"error: octoprint://127.0.0.1:{port}: connection refused "
                                   f"(is the server running on port {port}?)"]


def test_busy_printer_is_refused_before_the_upload(idle, small_plates, tmp_path):
    from freeshell_fab.network.http import HttpClient

    blocker = tmp_path / "blocker.gcode"
    blocker.write_text("G4 S1\n" * 60)  # short dwells: a cancel waits for the current one only
    client = HttpClient("test", "127.0.0.1", idle.port, False, {"X-Api-Key": KEY})
    status, body = client.request("POST", "/api/files/local", form={"select": "true", "print": "true"},
                                  file=("blocker.gcode", blocker.read_bytes()))
    assert status == 201 and body["effectivePrint"] is True
    try:
        deadline = time.monotonic() + 20
        while idle.api("GET", "/api/job")["state"] != "Printing" and time.monotonic() < deadline:
            time.sleep(0.2)
        before = {f["name"] for f in idle.api("GET", "/api/files/local")["files"]}
        target = tmp_path / "busy-test.gcode"
        target.write_bytes(small_plates.gcode.read_bytes())
        result = run_cli("send", target, "--port", idle.url, "--api-key", KEY)
        assert result.exit_code == 1
        [line] = error_lines(result)
        assert line.startswith(f"error: {idle.url}: printer busy: Printing blocker.gcode")
        assert {f["name"] for f in idle.api("GET", "/api/files/local")["files"]} == before  # nothing uploaded
    finally:
        idle.api("POST", "/api/job", {"command": "cancel"})
        idle.wait_operational()


def test_ctrl_c_asks_and_cancels_the_remote_job(idle, small_plates, tmp_path):
    from freeshell_fab.errors import PrinterError
    from freeshell_fab.network import Fleet, PrintFile, SessionLog, parse_destination

    plate = tmp_path / "cancel-me.gcode"
    plate.write_bytes(b"G28\n" + b"G4 S1\n" * 60 + b"M84\n")
    asked = []
    fleet = Fleet([parse_destination(idle.url, api_key=KEY)], ask_cancel=lambda: asked.append(1) or True)
    interrupted = threading.Event()

    def progress(status):
        if status.state.startswith("Printing") and not interrupted.is_set():
            interrupted.set()
            _thread.interrupt_main()  # what Ctrl-C does

    # Ctrl-C at a terminal raises KeyboardInterrupt; under a runner that started the suite with
    # SIGINT ignored (a background job), interrupt_main would do nothing
    terminal = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(PrinterError, match="cancelled on request"):
            fleet.print_plates([PrintFile(plate)], progress, SessionLog())
    finally:
        signal.signal(signal.SIGINT, terminal)
    assert asked == [1]
    idle.wait_operational(30)
    record = idle.api("GET", "/api/files/local/cancel-me.gcode")["prints"]
    assert record["failure"] == 1 and record["last"]["success"] is False  # OctoPrint recorded the cancel
