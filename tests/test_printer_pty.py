"""End to end over a real pseudo-terminal: ``python -m hardware_mocks.marlin --pty`` serves the
mock in a subprocess and ``freeshell-fab send`` streams to the device path it prints; and the
same server in a thread, for the journal of a Marlin 2.0-style device."""

from __future__ import annotations

import json
import re
import os
import subprocess
import sys
import threading

from freeshell_fab.printer import load_job, stream_gcode
from hardware_mocks.marlin import MarlinConfig, MarlinDevice, open_pty, serve_pty


def job_lines(n: int) -> list[str]:
    lines = ["M104 S200", "G28", "M109 S200", "G90", "M82", "G92 E0"]
    lines += [f"G1 X{100 + i % 9} Y{100 + i % 7} E{0.05 * (i + 1):.3f} F3000" for i in range(n)]
    return lines


def test_send_over_a_pty_served_by_the_mock_module(cli, tmp_path):
    journal = tmp_path / "journal.jsonl"
    server = subprocess.Popen(
        [sys.executable, "-m", "hardware_mocks.marlin", "--pty", "--speed", "200",
         "--options", "advanced_ok=1&fault_at=40:corrupt,90:drop_line", "--journal", str(journal)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        path = server.stdout.readline().strip()
        assert path.startswith("/dev/")
        gcode = tmp_path / "job.gcode"
        gcode.write_text("\n".join(job_lines(300)) + "\n")
        result = cli("send", gcode, "--port", path, "--baud", "250000", "--log", tmp_path / "pty.log")
    finally:
        server.terminate()  # the server writes its journal on SIGTERM
        server.wait(timeout=10)
    assert result.exit_code == 0, result.stderr
    resends = int(re.search(r"windowed \(printer buffer\): (\d+) resends", result.stderr).group(1))
    assert resends >= 2  # the two faults; real-time interleaving on a pty may add a stale one
    entries = [json.loads(line) for line in journal.read_text().splitlines()]
    assert [t for n, t in entries if n is not None and n >= 1] == load_job(gcode).commands
    assert "> N1 M104 S200*" in (tmp_path / "pty.log").read_text()


def test_pty_served_from_a_thread_in_raw_mode():
    device = MarlinDevice(MarlinConfig.from_query("style=2.0&fault_at=25:corrupt"))
    master, slave, path = open_pty()
    stop = threading.Event()
    server = threading.Thread(target=serve_pty, args=(device, master), kwargs={"speed": 500, "stop": stop}, daemon=True)
    server.start()
    try:
        lines = job_lines(100)
        report = stream_gcode(lines, port=path, baud=115200)
    finally:
        stop.set()
        server.join(timeout=5)
        os.close(master)
        os.close(slave)
    assert report.completed and report.resend_sends_ok is False and report.resends == 1
    assert [t for n, t in device.journal if n is not None and n >= 1] == load_job(lines).commands
    # Raw mode: nothing the host wrote was echoed back, no CR/LF translation reached the parser.
    assert report.warnings == [] and report.errors == 1
