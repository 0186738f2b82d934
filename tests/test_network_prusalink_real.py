"""The PrusaLink client core against Prusa's own PrusaLink (PyPI ``prusalink``) and the mock Marlin
in Prusa mode, inside a network namespace of their own.

PrusaLink announces itself over mDNS on every interface, so the server and the client that talks
to it run in a network namespace with only loopback (``unshare --net``): the module runs
``tests/prusalink_driver.py`` there once (one server start, ~10-20 s, then every scenario) and
each test asserts on what it recorded. While it runs, the test checks from outside that nothing
of the server listens in the machine's own namespace. The server's environment is made once
under ``~/.cache/freeshell-fab`` (before the namespace: it has no network).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from freeshell_fab.hardware_mocks.prusalink import netns_argv, netns_refused, prusalink_executable

KEY = "FreeshellPrusaKey7c1e"
PASSWORD = "Freeshell-Pass-93b"
DRIVER = Path(__file__).with_name("prusalink_driver.py")
RUN_TIMEOUT_S = 600

pytestmark = pytest.mark.timeout(RUN_TIMEOUT_S + 300)  # the venv is made on first use (about a minute)


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> dict:
    refused = netns_refused()
    if refused:
        pytest.skip(f"PrusaLink tests need a network namespace of their own: {refused}")
    prusalink_executable()
    out = tmp_path_factory.mktemp("prusalink") / "run.json"
    env = {**os.environ, "PRUSALINK_KEY": KEY, "PRUSALINK_PASSWORD": PASSWORD}
    driver = subprocess.Popen(netns_argv([sys.executable, str(DRIVER), str(out)]), env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    server_file, outside = out.with_suffix(".server"), None
    deadline = time.monotonic() + RUN_TIMEOUT_S
    while driver.poll() is None and time.monotonic() < deadline:
        if outside is None and server_file.exists():
            outside = subprocess.run(["ss", "-Htulnp"], capture_output=True, text=True).stdout
        time.sleep(0.2)
    if driver.poll() is None:
        driver.kill()
    log = driver.communicate()[0]
    assert driver.returncode == 0 and out.exists(), f"the driver failed ({driver.returncode}):\n{log[-3000:]}"
    results = json.loads(out.read_text())
    results["outside"], results["server"] = outside, json.loads(server_file.read_text())
    return results


def scenario(run: dict, name: str) -> dict:
    result = run[name]
    assert "crash" not in result, result["crash"]
    return result


def test_nothing_of_the_server_is_reachable_outside_its_namespace(run):
    port, pid = run["server"]["port"], run["server"]["pid"]
    assert f"127.0.0.1:{port}" in run["inside"] and f"pid={pid}," in run["inside"]  # it listens in there
    assert run["outside"] is not None
    assert f":{port} " not in run["outside"] and f"pid={pid}," not in run["outside"]  # and not out here


def test_storage_version_and_info_are_read_from_the_server(run):
    found = scenario(run, "found")
    assert found["storage"] == "local"  # the Python server's writable storage (its SD card is read-only)
    assert found["check"] == "PrusaLink 0.8.1 (firmware 3.14.1-8237), IDLE, storage local"
    assert found["version"]["original"] == "PrusaLink I3MK3S"  # from the mock's M862.2 Q: 302
    assert found["info"]["nozzle_diameter"] == 0.4 and found["info"]["serial"] == "CZPX4720X004XC12345"


def test_upload_start_and_follow_to_finished_every_line_in_order(run):
    follow = scenario(run, "follow")
    assert follow["lines"] >= 2000
    assert follow["stored"] == "/local/follow.gcode" and follow["same_bytes"]
    assert follow["sent"] == follow["expected"]  # every command of the file reached the printer once, in order
    assert follow["states"][-1] == "FINISHED" and "PRINTING" in follow["states"]


def test_upload_and_print_in_one_request(run):
    at_once = scenario(run, "upload_and_print")
    assert at_once["same_bytes"] and at_once["sent"] == at_once["expected"]
    assert at_once["states"][-1] == "FINISHED"
    # right after a job the server keeps FINISHED a few seconds and refuses a new one, in one line
    refused = at_once["refused_right_after_a_job"]
    assert refused.startswith("prusalink://127.0.0.1:") and refused.endswith("(HTTP 409)") and "busy" in refused


def test_busy_printer_refuses_and_pause_resume_cancel_reach_the_printer(run):
    control = scenario(run, "control")
    for refused in ("busy_upload", "busy_start"):
        assert "printer busy" in control[refused] and control[refused].endswith("(HTTP 409)")
    assert control["wrong_job"].endswith("(HTTP 404)") and f"job {control['job_id'] + 100}" in control["wrong_job"]
    assert control["not_paused"].endswith("(HTTP 409)")
    assert (control["paused"], control["resumed"], control["stopped"]) == ("PAUSED", "PRINTING", "STOPPED")
    unnumbered = [text for n, text in control["journal"] if n is None]
    pause, resume = unnumbered.index("M601"), unnumbered.index("M602")
    assert pause < resume < unnumbered.index("M603", resume)  # pause, resume, then the stop, on the printer
    numbered = [text for n, text in control["journal"] if n is not None]
    assert numbered == control["expected"][:len(numbered)] and len(numbered) < len(control["expected"])


def test_wrong_credentials_and_digest_auth(run):
    auth = scenario(run, "auth")
    assert auth["wrong_key"].endswith("the API key was refused (HTTP 403); check --api-key")
    assert auth["wrong_password"].endswith("the password was refused (HTTP 401); check the password of user maker")
    assert auth["digest_state"] == "IDLE" or auth["digest_state"] == "STOPPED"  # MD5-sess, qop=auth: accepted
    assert auth["digest_storage"] == "local"
    for message in (auth["wrong_key"], auth["wrong_password"]):
        assert "not-the" not in message and KEY not in message and PASSWORD not in message


def test_server_down_is_one_line(run):
    assert scenario(run, "down")["refused"].startswith("prusalink://127.0.0.1: connection refused (is the server")


def test_cli_send_of_a_2000_line_job_exits_0_at_finished_every_line_in_order(run):
    sent = scenario(run, "cli_send")
    assert sent["exit"] == 0, sent["output"]
    assert sent["lines"] >= 2000 and sent["state"] == "FINISHED" and sent["same_bytes"]
    assert sent["sent"] == sent["expected"]  # every command of the file reached the printer once, in order
    assert sent["credential_in"] == []


def test_cli_print_to_prusalink_starts_its_plate_and_ctrl_c_cancels_it_on_the_printer(run):
    printed = scenario(run, "cli_print")
    assert printed["exit"] == 1, printed["output"]
    # the answer to the prompt is echoed on the terminal, not in the output: the error follows the prompt
    assert printed["output"].count("Cancel the print on the printer too? [y/N]: ") == 1
    [_, error] = printed["output"].split("error: ")
    assert "the print of plate.gcode was cancelled on request" in error and "\n" not in error.rstrip("\n")
    assert "the G-code is ready, send it with: freeshell-fab send " in error
    assert printed["same_bytes"] and printed["stopped"] in ("STOPPED", "IDLE")
    numbered = [text for n, text in printed["journal"] if n is not None]
    assert 50 <= len(numbered) < len(printed["expected"]) and numbered == printed["expected"][:len(numbered)]
    assert "M603" in [text for n, text in printed["journal"] if n is None]  # the cancel reached the printer
    job = printed["job"]
    assert job["status"] == "failed" and job["plates"][0]["status"] == "failed"
    assert job["printer"]["summary"]["plates"][0]["status"] == "cancelled"
    assert printed["credential_in"] == []  # neither the key nor the password in any file or output


def test_the_mock_answered_everything_prusalink_asked(run):
    assert run["unknown_commands"] == []
