"""``send``, ``print`` and fleets to ``prusalink://`` printers, against the firmware-style server
(``hardware_mocks/prusa_http.py``): the credential by option or environment (never shown or
written), the pre-flight check, upload then start or upload-and-print, following the job to
FINISHED / STOPPED / ERROR, Ctrl-C cancels, one-line errors."""

from __future__ import annotations

import _thread
import json
import signal
import threading

import pytest
from freeshell_fab.hardware_mocks.prusa_http import FirmwareServer

from network_fixtures import assert_no_secret, error_lines, run_cli

KEY = "PrusaCliKey-4d5e6f"
PASSWORD = "PrusaCliPass-0a1b2c"
GCODE = b"G28\n" + b"G1 X10 Y10 F3000\n" * 50 + b"M84\n"


@pytest.fixture()
def mk4():
    with FirmwareServer(api_key=KEY, password=PASSWORD, print_s=0.4) as server:
        yield server


def requests(server: FirmwareServer, method: str) -> list[str]:
    return [path for m, path, _ in server.requests if m == method]


def test_send_uploads_starts_and_follows_to_finished(mk4, tmp_path):
    gcode, log = tmp_path / "part.gcode", tmp_path / "session.log"
    gcode.write_bytes(GCODE)
    result = run_cli("send", gcode, "--port", mk4.url, "--api-key", KEY, "--log", log)
    assert result.exit_code == 0, result.output
    assert mk4.files["part.gcode"] == GCODE and mk4.state() == "FINISHED"
    # the default is two requests: the upload, then the start (which waits out a just-finished printer)
    assert requests(mk4, "PUT") == ["/api/v1/files/usb/part.gcode"] and requests(mk4, "POST") == ["/api/v1/files/usb/part.gcode"]
    assert f"printed part.gcode on {mk4.url} ({len(GCODE)} bytes uploaded as /usb/part.gcode)" in result.output
    text = log.read_text()
    assert "check: PrusaLink 2.1.2 (firmware 6.1.3+8300), IDLE, storage usb" in text and "FINISHED 100.0%" in text
    assert_no_secret(KEY, result, [tmp_path])


def test_send_by_password_from_the_environment_uploads_and_prints_in_one_request(mk4, tmp_path, monkeypatch):
    monkeypatch.setenv("FREESHELL_PRUSALINK_PASSWORD", PASSWORD)
    gcode = tmp_path / "once.gcode"
    gcode.write_bytes(GCODE)
    result = run_cli("send", gcode, "--port", f"{mk4.url}?print_after=1", "--json")
    assert result.exit_code == 0, result.output
    assert requests(mk4, "POST") == [] and mk4.files["once.gcode"] == GCODE
    put = next(h for m, _, h in mk4.requests if m == "PUT")
    assert put["print-after-upload"] == "?1" and put["authorization"].startswith("Digest ")
    [plate] = json.loads(result.stdout)
    assert plate["status"] == "completed" and plate["destination"] == f"{mk4.url}?print_after=1"
    assert_no_secret(PASSWORD, result, [tmp_path])


@pytest.mark.parametrize("options, env, wanted, code", [
    (["--api-key", "wrong-key"], {}, "the API key was refused (HTTP 401); check --api-key", 1),
    (["--password", "wrong-pass"], {}, "the password was refused (HTTP 401); check the password of user maker", 1),
    ([], {}, "no API key or password", 2),
])
def test_credential_errors_are_one_line(mk4, tmp_path, monkeypatch, options, env, wanted, code):
    monkeypatch.delenv("FREESHELL_PRUSALINK_API_KEY", raising=False)
    monkeypatch.delenv("FREESHELL_PRUSALINK_PASSWORD", raising=False)
    gcode = tmp_path / "part.gcode"
    gcode.write_bytes(GCODE)
    result = run_cli("send", gcode, "--port", mk4.url, *options)
    assert result.exit_code == code
    [line] = error_lines(result)
    assert wanted in line and "Traceback" not in result.output and "wrong-" not in line
    assert requests(mk4, "PUT") == []  # nothing uploaded with a refused credential


def test_a_credential_in_the_url_is_refused_before_any_request(mk4, tmp_path):
    gcode = tmp_path / "part.gcode"
    gcode.write_bytes(GCODE)
    result = run_cli("send", gcode, "--port", f"prusalink://maker:{PASSWORD}@127.0.0.1:{mk4.port}")
    assert result.exit_code == 2 and PASSWORD not in result.output
    assert "use --api-key or FREESHELL_PRUSALINK_API_KEY" in error_lines(result)[0] and mk4.requests == []


def test_a_busy_printer_is_refused_by_the_check(mk4, tmp_path):
    mk4.print_s = 60.0
    mk4.files["other.gcode"] = GCODE
    mk4._listed_at["other.gcode"] = 0.0
    mk4._start("other.gcode")
    gcode = tmp_path / "part.gcode"
    gcode.write_bytes(GCODE)
    result = run_cli("send", gcode, "--port", mk4.url, "--api-key", KEY)
    assert result.exit_code == 1
    assert error_lines(result) == [f"error: {mk4.url}: printer busy: its state is PRINTING"]
    assert "part.gcode" not in mk4.files


@pytest.mark.parametrize("end, wanted", [
    ("STOPPED", "the print of part.gcode cancelled"),
    ("ERROR", "printer error: the printer is in ERROR while printing /usb/part.gcode; see its screen"),
])
def test_a_job_stopped_or_failed_on_the_printer_ends_the_send(mk4, tmp_path, end, wanted):
    from freeshell_fab.errors import PrintStopped
    from freeshell_fab.network import Fleet, PrintFile, SessionLog, parse_destination

    mk4.print_s = 60.0
    gcode = tmp_path / "part.gcode"
    gcode.write_bytes(GCODE)

    def progress(status):
        if status.state == "PRINTING":
            mk4.job["end"] = end  # what the printer's knob or an error does

    with pytest.raises(PrintStopped) as caught:
        Fleet([parse_destination(mk4.url, api_key=KEY)]).print_plates([PrintFile(gcode)], progress, SessionLog())
    assert str(caught.value) == f"{mk4.url}: {wanted}"
    assert caught.value.results[0].status == ("cancelled" if end == "STOPPED" else "failed")


def test_ctrl_c_asks_and_cancels_the_job_on_the_printer(mk4, tmp_path):
    from freeshell_fab.errors import PrinterError
    from freeshell_fab.network import Fleet, PrintFile, SessionLog, parse_destination

    mk4.print_s = 60.0
    gcode = tmp_path / "long.gcode"
    gcode.write_bytes(GCODE)
    asked, interrupted = [], threading.Event()
    fleet = Fleet([parse_destination(mk4.url, api_key=KEY)], ask_cancel=lambda: asked.append(1) or True)

    def progress(status):
        if status.state == "PRINTING" and not interrupted.is_set():
            interrupted.set()
            _thread.interrupt_main()  # what Ctrl-C does

    terminal = signal.signal(signal.SIGINT, signal.default_int_handler)  # as at a terminal
    try:
        with pytest.raises(PrinterError, match="cancelled on request"):
            fleet.print_plates([PrintFile(gcode)], progress, SessionLog())
    finally:
        signal.signal(signal.SIGINT, terminal)
    assert asked == [1] and mk4.state() == "STOPPED"
    assert requests(mk4, "DELETE") == ["/api/v1/job/1"]  # the cancel of our job reached the printer


def test_a_fleet_file_entry_with_its_password_variable(tmp_path, monkeypatch):
    monkeypatch.setenv("LEFT_MK4_PASSWORD", PASSWORD)
    with FirmwareServer(password=PASSWORD, print_s=0.3) as left, FirmwareServer(api_key=KEY, print_s=0.3) as right:
        fleet = tmp_path / "fleet.toml"
        fleet.write_text(f'[[printer]]\nname = "left"\nport = "{left.url}"\npassword_env = "LEFT_MK4_PASSWORD"\n\n'
                         f'[[printer]]\nport = "{right.url}"\napi_key_env = "RIGHT_KEY"\n')
        monkeypatch.setenv("RIGHT_KEY", KEY)
        gcode = tmp_path / "part.gcode"
        gcode.write_bytes(GCODE)
        result = run_cli("send", gcode, "--fleet", fleet)
        assert result.exit_code == 0, result.output
        assert [left.files.get("part.gcode"), right.files.get("part.gcode")].count(GCODE) == 1  # one plate, one printer
        assert_no_secret(PASSWORD, result, [tmp_path])


def test_print_runs_the_job_onto_a_prusalink_printer(small_plates, tmp_path, monkeypatch):  # noqa: F811
    monkeypatch.setenv("FREESHELL_PRUSALINK_API_KEY", KEY)
    out = tmp_path / "job"
    with FirmwareServer(api_key=KEY, print_s=0.3) as mk3s:
        result = run_cli("print", small_plates.mesh, "--size", "60", "--faces", "30", "--profile", "mk3s-pla",
                         "--port", mk3s.url, "--out", out)
        assert result.exit_code == 0, result.output
        assert mk3s.files["plate.gcode"] == (out / "plate.gcode").read_bytes()
    job = json.loads((out / "job.json").read_text())
    assert job["status"] == "printed" and job["printer"]["port"] == mk3s.url and job["printer"]["baud"] is None
    assert job["printer"]["summary"]["plates"][0]["status"] == "completed"
    assert "FINISHED 100.0%" in (out / "printer.log").read_text()
    assert_no_secret(KEY, result, [out])


def test_a_prusalink_url_parses_back_to_its_label_and_holds_the_password_hidden():
    from freeshell_fab.network import parse_destination

    d = parse_destination("prusalink+https://mk4.local:8443?print_after=1&user=admin", password=PASSWORD, env={})
    assert (d.kind, d.tls, d.port, d.secret, d.options) == ("prusalink", True, 8443, None,
                                                            {"print_after": "1", "user": "admin"})
    assert d.label == "prusalink+https://mk4.local:8443?print_after=1&user=admin"
    assert parse_destination(d.label, password=PASSWORD, env={}) == d and PASSWORD not in repr(d)
    assert parse_destination("prusalink://mk4.local", api_key=KEY, password=PASSWORD, env={}).password is None  # the key wins
