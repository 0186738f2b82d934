"""Drive Prusa's PrusaLink (with the mock Marlin in Prusa mode) through the PrusaLink client core.

Run by ``tests/test_network_prusalink_real.py`` inside a network namespace of its own (PrusaLink
announces itself over mDNS), as a plain script without pytest::

    unshare --net -- sh -c 'ip link set lo up && exec "$@"' netns python tests/prusalink_driver.py OUT.json

It starts one server, runs every scenario against it in turn and writes what it saw to OUT.json
(one object per scenario: the values, the errors' messages, the mock's journal, the stored bytes;
the last two run ``freeshell-fab send`` and ``freeshell-fab print`` as a user does);
the test asserts on that. A scenario that raises is recorded with its traceback and the next runs.
The API key and the password come from ``PRUSALINK_KEY`` and ``PRUSALINK_PASSWORD``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import traceback
from pathlib import Path

from freeshell_fab.hardware_mocks.prusalink import start_prusalink
from freeshell_fab.hardware_mocks.venvs import free_port

from freeshell_fab.errors import PrinterError
from freeshell_fab.network.prusalink import PrusaLink

SPEED = 100.0  # simulated seconds per real second
DEADLINE_S = 240.0  # for one job to end: a hang fails the scenario, not the run


def job(moves: int, feed_mm_min: float = 6000.0, step_mm: float = 1.0) -> bytes:
    """A G-code job: heat, home, then ``moves`` extruding moves back and forth (and comments,
    which PrusaLink strips before sending)."""
    lines = ["; freeshell test job", "M140 S60", "M104 S215", "M190 S60", "M109 S215", "G28 ; home",
             "G90", "M83", f"G1 Z0.3 F{feed_mm_min:g}"]
    for i in range(moves):
        x = 10 + step_mm * (i % 2)
        lines.append(f"G1 X{x:.2f} Y{10 + (i % 50) * 0.1:.2f} E0.0100 F{feed_mm_min:g}")
    lines += ["M104 S0", "M140 S0", "G1 Z10 F600"]
    return ("\n".join(lines) + "\n").encode()


def commands(data: bytes) -> list[str]:
    """The commands of a file as PrusaLink sends them: comments and blank lines dropped."""
    return [c for c in (line.split(";", 1)[0].strip() for line in data.decode().splitlines()) if c]


def wait_state(printer: PrusaLink, wanted: set[str], deadline_s: float = DEADLINE_S, seen: list | None = None):
    """Poll the status until its state is one of ``wanted``; returns the last status."""
    end = time.monotonic() + deadline_s
    while True:
        status = printer.status()
        if seen is not None and (not seen or seen[-1] != status.state):
            seen.append(status.state)
        if status.state in wanted:
            return status
        if time.monotonic() > end:
            raise TimeoutError(f"state {status.state} after {deadline_s:g} s, waiting for {sorted(wanted)}")
        time.sleep(0.2)


def numbered_since(device, mark: int) -> list[str]:
    """The numbered (file) commands the printer executed since journal entry ``mark``."""
    return [text for n, text in device.journal[mark:] if n is not None]


def journal_since(device, mark: int) -> list[list]:
    return [[n, text] for n, text in device.journal[mark:]]


def failure(call) -> str | None:
    """The message of the PrinterError ``call()`` raises (None when it does not)."""
    try:
        call()
    except PrinterError as error:
        return str(error)
    return None


def holding(secrets: list[str], folder: Path, output: str) -> list[str]:
    """The files under ``folder`` (and ``output`` itself) that hold any of ``secrets``."""
    found = [str(path) for path in folder.rglob("*") if path.is_file()
             and any(secret.encode() in path.read_bytes() for secret in secrets)]
    return found + (["the command's output"] if any(secret in output for secret in secrets) else [])


def run(out: Path) -> None:
    key, password = os.environ["PRUSALINK_KEY"], os.environ["PRUSALINK_PASSWORD"]
    results: dict = {}
    began = time.monotonic()
    server = start_prusalink(key, password, speed=SPEED)
    results["startup_s"] = round(time.monotonic() - began, 1)
    # what listens in here (the test compares with what listens outside), then tell the test
    results["inside"] = subprocess.run(["ss", "-Htulnp"], capture_output=True, text=True).stdout
    out.with_suffix(".server").write_text(json.dumps({"port": server.port, "pid": server.process.pid}))
    device = server.device
    printer = PrusaLink(server.url, "127.0.0.1", server.port, api_key=key)

    def scenario(name):
        def wrap(body):
            t0 = time.monotonic()
            try:
                results[name] = body()
            except Exception:  # recorded for the test to show; the next scenario runs
                results[name] = {"crash": traceback.format_exc()}
            results[name]["seconds"] = round(time.monotonic() - t0, 1)
        return wrap

    @scenario("found")
    def _():
        return {"check": printer.check(), "storage": printer.storage(), "version": printer.version(),
                "info": printer.info()}

    @scenario("follow")
    def _():
        data = job(1990)
        mark = len(device.journal)
        stored = printer.upload("follow.gcode", data)
        printer.start("follow.gcode")
        seen: list[str] = []
        status = wait_state(printer, {"FINISHED"}, seen=seen)
        return {"stored": stored, "states": seen, "progress": status.progress, "lines": len(data.splitlines()),
                "sent": numbered_since(device, mark), "expected": commands(data),
                "same_bytes": (server.gcodes_dir / "follow.gcode").read_bytes() == data}

    @scenario("upload_and_print")
    def _():
        data = job(200)
        refused_right_after = failure(lambda: printer.upload("at-once.gcode", data, print_after=True))
        wait_state(printer, {"IDLE", "READY"})
        mark = len(device.journal)
        printer.upload("at-once.gcode", data, print_after=True)
        seen: list[str] = []
        wait_state(printer, {"FINISHED"}, seen=seen)
        return {"states": seen, "sent": numbered_since(device, mark), "expected": commands(data),
                "refused_right_after_a_job": refused_right_after,
                "same_bytes": (server.gcodes_dir / "at-once.gcode").read_bytes() == data}

    @scenario("control")
    def _():
        # slow moves (0.2 s each at SPEED): the job runs long enough to be paused, refused, cancelled
        data = job(400, feed_mm_min=60.0, step_mm=20.0)
        wait_state(printer, {"IDLE", "READY"})
        mark = len(device.journal)
        printer.upload("long.gcode", data)
        printer.start("long.gcode", wait_s=0)
        job_id = wait_state(printer, {"PRINTING"}).job_id
        busy_upload = failure(lambda: printer.upload("other.gcode", job(10), print_after=True))
        busy_start = failure(lambda: printer.start("follow.gcode"))
        wrong_job = failure(lambda: printer.pause(job_id + 100))
        not_paused = failure(lambda: printer.resume(job_id))
        printer.pause(job_id)
        paused = wait_state(printer, {"PAUSED"}, 60).state
        printer.resume(job_id)
        resumed = wait_state(printer, {"PRINTING"}, 60).state
        printer.cancel(job_id)
        stopped = wait_state(printer, {"STOPPED", "IDLE"}, 60).state
        end = time.monotonic() + 30  # the state changes first; PrusaLink's M603 follows it to the printer
        while not any(text == "M603" for _, text in device.journal[mark:]) and time.monotonic() < end:
            time.sleep(0.1)
        return {"job_id": job_id, "busy_upload": busy_upload, "busy_start": busy_start, "wrong_job": wrong_job,
                "not_paused": not_paused, "paused": paused, "resumed": resumed, "stopped": stopped,
                "journal": journal_since(device, mark), "expected": commands(data)}

    @scenario("auth")
    def _():
        def label(**credential):
            return PrusaLink(server.url, "127.0.0.1", server.port, **credential)
        return {"wrong_key": failure(lambda: label(api_key="not-the-key").status()),
                "wrong_password": failure(lambda: label(password="not-the-password").status()),
                "digest_state": label(password=password).status().state,
                "digest_storage": label(password=password).storage()}

    @scenario("down")
    def _():
        return {"refused": failure(lambda: PrusaLink("prusalink://127.0.0.1", "127.0.0.1", free_port(),
                                                     api_key=key).status())}

    cli_env = {k: v for k, v in os.environ.items() if not k.startswith("FREESHELL_PRUSALINK_")}
    cli = [sys.executable, "-m", "freeshell_fab"]

    @scenario("cli_send")
    def _():
        folder = out.parent / "cli-send"
        folder.mkdir(exist_ok=True)
        data = job(1990)
        gcode = folder / "cli-send.gcode"
        gcode.write_bytes(data)
        mark = len(device.journal)
        done = subprocess.run([*cli, "send", str(gcode), "--port", server.url, "--api-key", key,
                               "--log", str(folder / "session.log")],
                              capture_output=True, text=True, timeout=DEADLINE_S, env=cli_env)
        return {"exit": done.returncode, "output": (done.stdout + done.stderr)[-3000:], "lines": len(data.splitlines()),
                "sent": numbered_since(device, mark), "expected": commands(data), "state": printer.status().state,
                "same_bytes": (server.gcodes_dir / "cli-send.gcode").read_bytes() == data,
                "credential_in": holding([key, password], folder, done.stdout + done.stderr)}

    @scenario("cli_print")
    def _():
        import pty
        import signal

        folder = out.parent / "cli-print"
        folder.mkdir(exist_ok=True)
        mesh, job_dir = folder / "car.obj", folder / "job"
        subprocess.run([*cli, "example", "car", "-o", str(mesh)], check=True, capture_output=True, env=cli_env)
        wait_state(printer, {"IDLE", "READY", "FINISHED", "STOPPED"}, 60)
        mark = len(device.journal)
        # stdin a terminal: Ctrl-C asks whether to cancel the job on the printer, as a user sees it
        terminal, stdin = pty.openpty()
        output = folder / "output.txt"
        with output.open("w") as sink:
            run_print = subprocess.Popen(
                [*cli, "print", str(mesh), "--size", "60", "--faces", "30", "--profile", "mk3s-pla", "--yes",
                 "--port", server.url, "--out", str(job_dir)], stdin=stdin, stdout=sink, stderr=subprocess.STDOUT,
                env={**cli_env, "FREESHELL_PRUSALINK_API_KEY": key})
            os.close(stdin)
            job_id = wait_state(printer, {"PRINTING"}).job_id
            end = time.monotonic() + 60  # the printer has run some of the plate's lines
            while len(numbered_since(device, mark)) < 50 and time.monotonic() < end:
                time.sleep(0.2)
            run_print.send_signal(signal.SIGINT)  # Ctrl-C
            end = time.monotonic() + 30
            while "Cancel the print on the printer too?" not in output.read_text() and time.monotonic() < end:
                time.sleep(0.1)
            os.write(terminal, b"y\n")
            code = run_print.wait(DEADLINE_S)
        os.close(terminal)
        stopped = wait_state(printer, {"STOPPED", "IDLE"}, 60).state
        end = time.monotonic() + 30  # the state changes first; PrusaLink's M603 follows it to the printer
        while not any(text == "M603" for _, text in device.journal[mark:]) and time.monotonic() < end:
            time.sleep(0.1)
        plate = (job_dir / "plate.gcode").read_bytes()
        return {"exit": code, "output": output.read_text()[-3000:], "job_id": job_id, "stopped": stopped,
                "journal": journal_since(device, mark), "expected": commands(plate),
                "same_bytes": (server.gcodes_dir / "plate.gcode").read_bytes() == plate,
                "job": json.loads((job_dir / "job.json").read_text()),
                "credential_in": holding([key, password], folder, output.read_text())}

    results["unknown_commands"] = device.unknown
    server.stop()
    results["server_log"] = (server.folder / "serve.out").read_text(errors="replace")[-4000:]
    server.remove_data()
    out.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    run(Path(sys.argv[1]))
