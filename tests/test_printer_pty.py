"""End to end over a real pseudo-terminal: ``python -m freeshell_fab.hardware_mocks.marlin --pty`` serves the
mock in a subprocess and ``freeshell-fab send`` streams to the device path it prints, as a user
runs them; and the same server in a thread (:class:`~freeshell_fab.hardware_mocks.pty_server.PtyPrinter`).
The server's journal is on disk as commands run, whatever ends it; a fast clock does not flood
the host; reopening the device resets the board."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time

import pytest
from freeshell_fab.hardware_mocks.marlin import MarlinConfig, MarlinDevice
from freeshell_fab.hardware_mocks.pty_server import PtyPrinter

from freeshell_fab.errors import PrinterError
from freeshell_fab.printer import load_job, stream_gcode

pytestmark = pytest.mark.timeout(300)


def job_lines(n: int) -> list[str]:
    lines = ["M104 S200", "G28", "M109 S200", "G90", "M82", "G92 E0"]
    lines += [f"G1 X{100 + i % 9} Y{100 + i % 7} E{0.05 * (i + 1):.3f} F3000" for i in range(n)]
    return lines


def start_mock(*options: str) -> tuple[subprocess.Popen, str]:
    server = subprocess.Popen([sys.executable, "-m", "freeshell_fab.hardware_mocks.marlin", "--pty", *options],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    path = server.stdout.readline().strip()
    assert path.startswith("/dev/"), server.stderr.read()
    return server, path


def journal_lines(journal) -> list[str]:
    entries = [json.loads(line) for line in journal.read_text().splitlines()]
    return [t for n, t in entries if n is not None and n >= 1 and not t.startswith("M110")]


def test_send_over_a_pty_served_by_the_mock_module(cli, tmp_path):
    journal = tmp_path / "journal.jsonl"
    server, path = start_mock("--speed", "200", "--options", "advanced_ok=1&fault_at=40:corrupt,90:drop_line",
                              "--journal", str(journal))
    try:
        gcode = tmp_path / "job.gcode"
        gcode.write_text("\n".join(job_lines(300)) + "\n")
        result = cli("send", gcode, "--port", path, "--baud", "250000", "--log", tmp_path / "pty.log")
    finally:
        server.terminate()
        server.wait(timeout=10)
    assert result.exit_code == 0, result.stderr
    resends = int(re.search(r"windowed \(printer buffer\): (\d+) resends", result.stderr).group(1))
    assert resends >= 2  # the two faults; real-time interleaving on a pty may add a stale one
    assert journal_lines(journal) == load_job(gcode).commands
    assert "> N1 M104 S200*" in (tmp_path / "pty.log").read_text()


def test_a_fast_clock_neither_floods_the_host_nor_loses_a_reply(cli, tmp_path):
    # --speed 100000: two hours of heating and moving pass in a tenth of a second. The periodic
    # messages stay at a few per real second (they once came by the thousand and buried the
    # ok of M109), and a reply the pty cannot take at once waits instead of being dropped.
    journal = tmp_path / "journal.jsonl"
    server, path = start_mock("--speed", "100000", "--journal", str(journal))
    gcode = tmp_path / "job.gcode"
    gcode.write_text("\n".join(["M104 S200", "M109 S200", "G28", "G90", "M83"] +
                               [f"G1 X{100 + i % 50 * 0.5:.2f} Y{100 + i // 50 % 50 * 0.5:.2f} E0.01 F6000"
                                for i in range(2000)]) + "\n")
    try:
        started = time.monotonic()
        result = cli("send", gcode, "--port", path, "--baud", "250000", "--log", tmp_path / "pty.log")
        wall_s = time.monotonic() - started
    finally:
        server.terminate()
        server.wait(timeout=10)
    assert result.exit_code == 0, result.stderr
    assert journal_lines(journal) == load_job(gcode).commands
    chatter = [line for line in (tmp_path / "pty.log").read_text().splitlines() if " < " in line and "T:" in line
               and not line.split(" < ", 1)[1].startswith("ok")]
    assert len(chatter) <= 2 * (wall_s / 0.05 + 1)  # one temperature report per 50 ms at most (two kinds)


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_the_journal_is_on_disk_as_commands_run_and_survives_a_signal(tmp_path, signum):
    journal = tmp_path / "journal.jsonl"
    server, path = start_mock("--speed", "50", "--options", "advanced_ok=1", "--journal", str(journal))
    lines = job_lines(3000)
    seen = []

    def interrupt_midway(status):
        if status.lines_done > 500 and not seen:
            seen.append(journal_lines(journal))  # read while the server runs
            server.send_signal(signum)

    try:
        with pytest.raises(PrinterError):
            stream_gcode(lines, port=path, progress=interrupt_midway, timeout_s=0.5)
    finally:
        server.wait(timeout=10)
    done = journal_lines(journal)
    assert 400 < len(seen[0]) <= len(done) < len(load_job(lines).commands)
    assert done == load_job(lines).commands[: len(done)]
    assert "mock printer stopped" in server.stderr.read()


def test_pty_served_from_a_thread_in_raw_mode():
    device = MarlinDevice(MarlinConfig.from_query("style=2.0&fault_at=25:corrupt"))
    with PtyPrinter(device, speed=500) as printer:
        report = stream_gcode(job_lines(100), port=printer.path, baud=115200)
    assert report.completed and report.resend_sends_ok is False and report.resends == 1
    assert [t for n, t in device.journal if n is not None and n >= 1] == load_job(job_lines(100)).commands
    # Raw mode: nothing the host wrote was echoed back, no CR/LF translation reached the parser.
    assert report.warnings == [] and report.errors == 1


def test_reopening_the_device_resets_a_hung_board_and_the_job_resumes():
    device = MarlinDevice(MarlinConfig.from_query("fault_at=300:stuck&advanced_ok=1"))
    lines = job_lines(600)
    job = load_job(lines)
    with PtyPrinter(device, speed=200) as printer:
        with pytest.raises(PrinterError, match=r"stopped answering .* continue with --resume-from-line \d+$") as caught:
            stream_gcode(lines, port=printer.path, timeout_s=0.5)
        resume = caught.value.report.stopped_at_line
        done = [t for n, t in device.journal if n is not None and n >= 1]
        assert done == job.commands[: len(done)] and int(job.file_lines[len(done)]) == resume
        assert printer.closed_by_host.wait(10)  # the cable is out (the server saw it), then back in
        report = stream_gcode(lines, port=printer.path, resume_from_line=resume, timeout_s=0.5)
    assert report.completed and device.resets == 2  # the first open, then the reopening
    assert [t for n, t in device.journal if n is not None and n >= 1 and not t.startswith("M110")] == job.commands


def test_a_pulled_cable_on_a_pty_stops_the_job_with_the_resume_line():
    device = MarlinDevice(MarlinConfig.from_query("fault_at=200:disconnect"))
    with PtyPrinter(device, speed=200) as printer:
        with pytest.raises(PrinterError, match=r"connection to /dev/\S+ was lost .* --resume-from-line \d+$"):
            stream_gcode(job_lines(400), port=printer.path, timeout_s=0.5)
        assert printer.ended == "disconnected"
    done = [t for n, t in device.journal if n is not None and n >= 1]
    assert done == load_job(job_lines(400)).commands[: len(done)] and len(done) < 200
