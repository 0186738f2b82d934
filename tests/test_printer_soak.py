"""Soak: 30,000-line jobs over a real pseudo-terminal with 2 % faults of every kind the mock has.

The mock Marlin runs in its own process, as a user runs it (``python -m freeshell_fab.hardware_mocks.marlin
--pty``, its journal written as it executes); the streamer in this one, so both ends interleave
for real. Every run gets the rate faults a job survives (corruption, lost bytes and lines, lost
``ok``, refused lines without ``ok``, noise, silences, busy commands) at 2 % of the received
lines, plus a reset and a hang of the firmware planted at random lines: the job must stop at each
of those with the resume line of the first command not run, and be resumed until it is done.
Then the journal must hold every command of the file exactly once, in order, and nothing else
but the host's own commands. Four seeds: ping-pong and windowed, each with Marlin 1.1 (an
``ok`` after ``Resend:``) and 2.0 (none). About half a minute each on a busy 2-core machine.

Each test is bounded by the timeouts of the streamer and by its pytest timeout.
"""

from __future__ import annotations

import json
import os
import random
import select
import subprocess
import sys
import time

import pytest
from freeshell_fab.hardware_mocks.faults import RECOVERABLE

from freeshell_fab.errors import PrinterError
from freeshell_fab.printer import load_job, stream_gcode
from freeshell_fab.printer.state import modal_state, resume_prelude

SOAK_LINES = 30_000
SPEED = 100           # simulated seconds per real second: heating, silences and busy commands pass fast
TIMEOUT_S = 1.0       # the streamer's timeout on top of what commands take: a hang is found in seconds
HOST_COMMANDS = {"M105", "M115", "M155 S2", "M400"}


def soak_job(n: int, seed: int) -> list[str]:
    """A print-like job: heat, home, then ``n`` short extruding moves (a random walk of steps
    below 0.5 mm: the link, not the motion, sets the pace) in layers of 1000."""
    rng = random.Random(seed)
    lines = ["; soak job", "M140 S60", "M104 S200", "G28", "M190 S60", "M109 S200", "G90", "M83"]
    x = y = 100.0
    for i in range(n):
        if i % 1000 == 0:
            z = 0.2 * (i // 1000 + 1)
            lines += [";LAYER_CHANGE", f";Z:{z:.1f}", f"G1 Z{z:.1f} F600"]
        x = min(max(x + rng.uniform(-0.35, 0.35), 50.0), 150.0)
        y = min(max(y + rng.uniform(-0.35, 0.35), 50.0), 150.0)
        lines.append(f"G1 X{x:.3f} Y{y:.3f} E0.0200 F6000")
    return lines


class MockProcess:
    """``python -m freeshell_fab.hardware_mocks.marlin --pty`` in a subprocess; ``path`` is its device."""

    def __init__(self, options: str, journal) -> None:
        self.journal = journal
        self.process = subprocess.Popen(
            [sys.executable, "-m", "freeshell_fab.hardware_mocks.marlin", "--pty", "--speed", str(SPEED),
             "--options", options, "--journal", str(journal)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, bufsize=0)
        self.path = self.process.stdout.readline().decode().strip()
        self.console = ""  # what the mock printed on stderr so far
        self._closes_seen = 0

    def wait_closed(self, timeout_s: float = 30.0) -> None:
        """Wait until the mock saw the host close the device (so opening it again resets the
        board, which cures a hang), reading its console."""
        deadline = time.monotonic() + timeout_s
        while self.console.count("the host closed the device") <= self._closes_seen:
            left = deadline - time.monotonic()
            ready, _, _ = select.select([self.process.stderr], [], [], max(left, 0))
            if not ready:
                raise AssertionError(f"the mock did not see the device closed: {self.console}")
            self.console += os.read(self.process.stderr.fileno(), 4096).decode()
        self._closes_seen += 1

    def executed(self) -> list[tuple[int | None, str]]:
        """The journal so far (the mock writes it line by line as commands run)."""
        return [tuple(json.loads(line)) for line in self.journal.read_text().splitlines()]

    def stop(self) -> str:
        """SIGTERM; returns what the mock printed (its last line: the faults fired)."""
        self.process.terminate()
        _, err = self.process.communicate(timeout=30)
        return self.console + err.decode()


def job_lines(entries) -> list[str]:
    """The file's commands the printer ran: numbered N >= 1 (M110 only sets the counter)."""
    return [text for n, text in entries if n is not None and n >= 1 and not text.startswith("M110")]


@pytest.mark.timeout(420)
@pytest.mark.parametrize("seed, windowed, style", [(1, False, "1.1"), (2, False, "2.0"), (3, True, "1.1"), (4, True, "2.0")],
                         ids=["pingpong-1.1", "pingpong-2.0", "windowed-1.1", "windowed-2.0"])
def test_soak_over_a_pty_every_line_exactly_once(seed, windowed, style, tmp_path):
    gcode = tmp_path / "job.gcode"
    gcode.write_text("\n".join(soak_job(SOAK_LINES, seed)) + "\n")
    job = load_job(gcode)
    rng = random.Random(seed)
    planted = dict(zip(sorted(rng.sample(range(2000, len(job) - 2000), 2)), rng.sample(["reset", "stuck"], 2)))
    options = (f"faults=0.02&kinds={','.join(RECOVERABLE)}&seed={seed}&silent=2&hold=2"
               f"&fault_at={','.join(f'{n}:{kind}' for n, kind in planted.items())}"
               f"&style={style}&advanced_ok={int(windowed)}")
    mock = MockProcess(options, tmp_path / "journal.jsonl")
    stops, resumed, resume, report = [], [], None, None
    try:
        while report is None:
            try:
                report = stream_gcode(gcode, port=mock.path, baud=250000, window=None if windowed else 1,
                                      resume_from_line=resume, timeout_s=TIMEOUT_S)
            except PrinterError as error:
                message = str(error)
                assert "\n" not in message and message.endswith(f"continue with {error.report.resume_hint}")
                stops.append("reset" if "reset itself" in message else "stuck" if "stopped answering" in message
                             else message)
                done = job_lines(mock.executed())
                assert done == job.commands[: len(done)]  # a clean prefix, in order
                resume = error.report.stopped_at_line
                resumed.append(resume)
                assert resume == int(job.file_lines[len(done)]), message  # right after the last line run
                assert len(stops) <= len(planted)
                mock.wait_closed()
    finally:
        closing = mock.stop()
    assert stops == list(planted.values()), closing
    entries = mock.executed()
    assert job_lines(entries) == job.commands  # every line exactly once, in order
    # Unnumbered: only the host's own commands and the preludes that restored heaters and modes,
    allowed = HOST_COMMANDS | {command for first in resumed for command in
                               resume_prelude(modal_state(job.commands[: job.index_of_file_line(first)]))}
    fragments = [text for n, text in entries if n is None and text not in allowed]
    if windowed and style == "2.0":
        # ... but for the rest of a line cut where its command began: when Marlin drains its
        # input after refusing a line, the lines behind it on the wire arrive cut, and 2.0.x
        # runs a checksummed line without a number as it is (1.1 refuses it). No host can tell
        # (see the README); the numbered lines stay exact.
        assert set(fragments) <= set(job.commands) and len(fragments) < 0.001 * len(job)
    else:
        assert fragments == []
    assert report.completed and report.resends > 0
    assert report.flow_control.startswith("windowed" if windowed else "ping-pong")
    fired = json.loads(closing.split("faults ", 1)[1])  # the mock's closing line: faults {"corrupt": 85, ...}
    assert all(fired.get(kind, 0) >= 20 for kind in RECOVERABLE), closing
