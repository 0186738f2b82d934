"""Streaming throughput over a real pseudo-terminal, and a 100,000-line faulted run.

The mock Marlin runs in its own process on a pty (``python -m freeshell_fab.hardware_mocks.marlin --pty``) in
real time (``--speed 1``), simulating the serial wire: every byte takes 10 bits of the baud rate
in each direction, and replies come ``latency`` after the command (a USB adapter's delay). The
job is many short segments (0.05 mm at 100 mm/s), so the link, not the motion, is the bottleneck:
the case where flow control matters. For 115200 and 250000 baud, ping-pong and windowed: lines/s
and their share of the link's byte rate ((baud / 10) bytes/s over the mean framed line), and
windowed against ping-pong measured in the same run. Goal: windowed >= 90 % of the link.

Then the soak of the tests, ten times longer: 100,000 lines with 2 % faults of every kind a job
survives, plus a reset and a hang of the firmware, resumed until done; the journal must hold
every line exactly once, in order.

Run: ``.venv/bin/python bench/stream.py [lines per throughput run] [latency_s] [faulted lines]``
"""

from __future__ import annotations

import json
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from freeshell_fab.hardware_mocks.faults import RECOVERABLE
from machine import cpu_model

from freeshell_fab.errors import PrinterError
from freeshell_fab.printer import frame, load_job, stream_gcode


def serpentine_job(n: int) -> list[str]:
    """A serpentine of 0.05 mm extruding segments: rows of 200 steps along X, 0.05 mm apart in Y."""
    # M302 S0: cold extrusion allowed, the mock heaters stay off; G92: start where the path does
    # (a travel from the origin would keep the planner full for the first 1.4 s)
    lines = ["G90", "M83", "M302 S0", "G92 X100 Y100"]
    for i in range(n):
        row, step = divmod(i, 200)
        x = step if row % 2 == 0 else 199 - step
        lines.append(f"G1 X{100 + 0.05 * x:.2f} Y{100 + 0.05 * (row % 400):.2f} E0.0020 F6000")
    return lines


def print_job(n: int, seed: int) -> list[str]:
    """Heat, home, then ``n`` short moves (a random walk of steps below 0.5 mm)."""
    rng = random.Random(seed)
    lines = ["M140 S60", "M104 S200", "G28", "M190 S60", "M109 S200", "G90", "M83"]
    x = y = 100.0
    for _ in range(n):
        x = min(max(x + rng.uniform(-0.35, 0.35), 50.0), 150.0)
        y = min(max(y + rng.uniform(-0.35, 0.35), 50.0), 150.0)
        lines.append(f"G1 X{x:.3f} Y{y:.3f} E0.0200 F6000")
    return lines


class Mock:
    """The mock printer in its own process, on a pty."""

    def __init__(self, speed: float, options: str, journal: Path | None = None) -> None:
        args = [sys.executable, "-m", "freeshell_fab.hardware_mocks.marlin", "--pty",
                "--speed", str(speed), "--options", options]
        if journal is not None:
            args += ["--journal", str(journal)]
        self.process = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.path = self.process.stdout.readline().strip()

    def stop(self) -> str:
        self.process.terminate()
        return self.process.communicate(timeout=30)[1].strip()


def throughput(lines: int, latency_s: float) -> None:
    job = load_job(serpentine_job(lines))
    mean_bytes = sum(len(frame(i + 1, c)) for i, c in enumerate(job.commands)) / len(job)
    print(f"{len(job)} lines per run, mean framed line {mean_bytes:.1f} bytes, reply latency {latency_s * 1000:g} ms")
    for baud in (115200, 250000):
        limit = baud / 10 / mean_bytes
        rates = {}
        for name, window in (("ping-pong", 1), ("windowed", None)):
            mock = Mock(1.0, f"advanced_ok=1&baud={baud}&latency={latency_s}")
            wall, cpu = time.perf_counter(), time.process_time()
            try:
                report = stream_gcode(job, mock.path, baud=baud, window=window)
            finally:
                mock.stop()
            wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
            rates[name] = rate = report.lines_acked / report.seconds
            print(f"  {baud:>6} baud {name:>9}: {rate:6.0f} lines/s = {rate / limit:6.1%} of the link "
                  f"({limit:.0f} lines/s); {report.seconds:.1f} s, host CPU {cpu:.1f} s, {report.flow_control}")
        print(f"  {baud:>6} baud windowed / ping-pong: {rates['windowed'] / rates['ping-pong']:.2f}x")


def faulted(lines: int, seed: int = 7) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        gcode = Path(tmp) / "job.gcode"
        gcode.write_text("\n".join(print_job(lines, seed)) + "\n")
        job = load_job(gcode)
        rng = random.Random(seed)
        planted = dict(zip(sorted(rng.sample(range(5000, len(job) - 5000), 2)), ["reset", "stuck"]))
        options = (f"faults=0.02&kinds={','.join(RECOVERABLE)}&seed={seed}&silent=2&hold=2&advanced_ok=1"
                   f"&fault_at={','.join(f'{n}:{kind}' for n, kind in planted.items())}")
        journal = Path(tmp) / "journal.jsonl"
        mock = Mock(100, options, journal)
        totals = dict(resends=0, probes=0, timeouts=0, resyncs=0)
        stops, resume, report = [], None, None
        wall, cpu = time.perf_counter(), time.process_time()
        try:
            while report is None and len(stops) <= len(planted):
                try:
                    report = stream_gcode(gcode, mock.path, window=None, resume_from_line=resume, timeout_s=0.5)
                    session = report
                except PrinterError as error:
                    session = error.report
                    resume = error.report.stopped_at_line
                    stops.append(str(error).split(" at line ")[0])
                for key in totals:
                    totals[key] += getattr(session, key)
        finally:
            closing = mock.stop()
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        entries = [json.loads(line) for line in journal.read_text().splitlines()]
        numbered = [t for n, t in entries if n is not None and n >= 1 and not t.startswith("M110")]
        print(f"{len(job)} lines, 2 % faults of {len(RECOVERABLE)} kinds, windowed, planted {planted}:")
        print(f"  completed: {report is not None and report.completed}; every line exactly once, in order: "
              f"{numbered == job.commands}")
        print(f"  stops: {stops}")
        print(f"  {', '.join(f'{k} {v}' for k, v in totals.items())}; {len(job) / wall:.0f} lines/s over "
              f"{wall:.0f} s wall, host CPU {cpu:.0f} s")
        print(f"  {closing}")


def main() -> None:
    """Throughput at both baud rates, then the long faulted run."""
    lines = int(sys.argv[1]) if len(sys.argv) > 1 else 5000
    latency = float(sys.argv[2]) if len(sys.argv) > 2 else 0.001
    faulted_lines = int(sys.argv[3]) if len(sys.argv) > 3 else 100_000
    print(f"CPU: {cpu_model()}; timings are real time and suffer from other load on the machine")
    throughput(lines, latency)
    if faulted_lines:
        faulted(faulted_lines)


if __name__ == "__main__":
    main()
