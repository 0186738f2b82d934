"""The PrusaLink client core against a small firmware-style server (``hardware_mocks/prusa_http.py``):
digest without ``qop`` and a nonce that goes stale, storage ``usb``, the firmware's error codes;
each failure one line with the destination and the HTTP status, never a credential."""

from __future__ import annotations

import pytest
from freeshell_fab.hardware_mocks.prusa_http import FirmwareServer
from freeshell_fab.hardware_mocks.venvs import free_port

from freeshell_fab.errors import PrinterError
from freeshell_fab.network.prusalink import PrusaLink, PrusaStatus, refusal

KEY = "FwKey-1b2c3d"
PASSWORD = "FwPass-9e8f7a"
GCODE = b"G28\nG1 X10 Y10 F3000\nM84\n"


def client(server: FirmwareServer, **credential) -> PrusaLink:
    return PrusaLink(server.url, "127.0.0.1", server.port, **(credential or {"api_key": KEY}), timeout_s=2.0)


def message(call) -> str:
    with pytest.raises(PrinterError) as caught:
        call()
    text = str(caught.value)
    assert "\n" not in text and KEY not in text and PASSWORD not in text
    return text


@pytest.fixture()
def server():
    with FirmwareServer(api_key=KEY, password=PASSWORD, print_s=0.3) as running:
        yield running


def test_check_reads_version_state_and_the_usb_storage(server):
    assert client(server).check() == "PrusaLink 2.1.2 (firmware 6.1.3+8300), IDLE, storage usb"
    assert client(server).info()["nozzle_diameter"] == 0.4


def test_digest_without_qop_asks_once_then_answers_up_front_and_survives_a_stale_nonce(server):
    printer = client(server, password=PASSWORD)
    for _ in range(12):  # the nonce goes stale every 5 uses: the client takes the new one and retries
        assert printer.status().state == "IDLE"
    statuses = [headers.get("authorization", "")[:6] for _, _, headers in server.requests]
    assert statuses[0] == "" and all(s == "Digest" for s in statuses[1:])
    challenges = sum(1 for _, _, h in server.requests if not h.get("authorization"))
    assert challenges == 1  # one challenge; later requests carry the answer from the start
    assert all("qop" not in h.get("authorization", "") for _, _, h in server.requests)


def test_upload_is_one_raw_put_with_the_firmware_headers_and_starts_with_print_after(server):
    printer = client(server)
    assert printer.upload("plate.gcode", GCODE, print_after=True) == "/usb/plate.gcode"
    method, path, headers = server.requests[-1]
    assert (method, path) == ("PUT", "/api/v1/files/usb/plate.gcode")
    assert headers["content-type"] == "text/x.gcode" and headers["content-length"] == str(len(GCODE))
    assert headers["overwrite"] == "?1" and headers["print-after-upload"] == "?1"
    assert server.files["plate.gcode"] == GCODE
    status = printer.status()
    assert status.state == "PRINTING" and status.job_id == 1 and 0 <= status.progress <= 100


def test_start_retries_a_404_while_the_new_file_is_not_listed_yet(server):
    server.list_lag_s = 0.3
    printer = client(server)
    printer.upload("late.gcode", GCODE)
    printer.start("late.gcode")
    assert server.state() == "PRINTING"
    posts = [p for m, p, _ in server.requests if m == "POST"]
    assert len(posts) >= 2  # refused while not listed, then started


def test_pause_resume_cancel_and_their_refusals(server):
    server.print_s = 60.0
    printer = client(server)
    printer.upload("long.gcode", GCODE, print_after=True)
    job = printer.status().job_id
    assert message(lambda: printer.resume(job)).endswith("(HTTP 409)")
    assert "job 99" in message(lambda: printer.pause(99)) and message(lambda: printer.pause(99)).endswith("(HTTP 404)")
    printer.pause(job)
    assert printer.status().state == "PAUSED"
    printer.resume(job)
    assert printer.status().state == "PRINTING"
    busy = message(lambda: printer.upload("next.gcode", GCODE, print_after=True))
    assert busy == f"{server.url}: printer busy: upload of next.gcode refused: Printer is busy (HTTP 409)"
    assert message(lambda: printer.start("long.gcode")).endswith("Can't print right now (HTTP 409)")
    printer.cancel(job)
    assert printer.status().state == "STOPPED"


@pytest.mark.parametrize("name, data, server_options, status, words", [
    ("plate.gcode", GCODE, {}, 409, "File already exists"),
    ("plate.txt", GCODE, {}, 415, "takes only G-code files"),
    ('pla"te.gcode', GCODE, {}, 422, "does not accept that file name: Invalid file name"),
    ("big.gcode", GCODE * 100, {"free_bytes": 50}, 507, "storage is full"),
])
def test_upload_errors_are_one_line_each(server, name, data, server_options, status, words):
    for key, value in server_options.items():
        setattr(server, key, value)
    printer = client(server)
    if status == 409:
        printer.upload(name, data)
        text = message(lambda: printer.upload(name, data, overwrite=False))
    else:
        text = message(lambda: printer.upload(name, data))
    assert text.startswith(f"{server.url}: ") and text.endswith(f"(HTTP {status})") and words in text


def test_start_of_a_missing_file_is_404_after_the_short_retry(server):
    text = message(lambda: client(server).start("nothing.gcode", retry_s=0.3))
    assert text == f"{server.url}: start of nothing.gcode: not found on the printer: File not found (HTTP 404)"


def test_wrong_key_and_wrong_password(server):
    assert message(lambda: client(server, api_key="wrong").status()) == (
        f"{server.url}: the API key was refused (HTTP 401); check --api-key")
    assert message(lambda: client(server, password="wrong").status()) == (
        f"{server.url}: the password was refused (HTTP 401); check the password of user maker")


def test_503_connection_refused_and_timeout():
    with FirmwareServer(api_key=KEY, unavailable=True) as down:
        assert "its printer is not connected yet" in message(lambda: client(down).status())
    port = free_port()
    refused = message(lambda: PrusaLink("prusalink://127.0.0.1", "127.0.0.1", port, api_key=KEY).status())
    assert refused == f"prusalink://127.0.0.1: connection refused (is the server running on port {port}?)"
    with FirmwareServer(api_key=KEY, delay_s=1.0) as slow:
        assert message(lambda: PrusaLink(slow.url, "127.0.0.1", slow.port, api_key=KEY, timeout_s=0.2).status()) == (
            f"{slow.url}: no answer within 0.2 s (timeout)")


def test_refusal_lines_for_every_status():
    lines = {status: str(refusal("prusalink://mk4", status, {"title": "T", "message": "said"}, "upload of a.gcode"))
             for status in (400, 404, 409, 415, 422, 503, 507, 500)}
    assert lines[400] == "prusalink://mk4: upload of a.gcode refused as malformed or incomplete: said (HTTP 400)"
    assert lines[409] == "prusalink://mk4: printer busy: upload of a.gcode refused: said (HTTP 409)"
    assert lines[500] == "prusalink://mk4: upload of a.gcode answered HTTP 500: said (HTTP 500)"
    assert all(line.startswith("prusalink://mk4: ") and "\n" not in line for line in lines.values())


def test_status_without_a_job_and_a_client_needs_a_credential():
    status = PrusaStatus.from_json({"printer": {"state": "IDLE", "temp_bed": 24.5}})
    assert (status.state, status.temp_bed, status.job_id) == ("IDLE", 24.5, None)
    with pytest.raises(ValueError):
        PrusaLink("prusalink://mk4", "mk4", 80)
