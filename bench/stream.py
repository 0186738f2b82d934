"""Streaming throughput against the mock Marlin at a simulated 250000 baud.

Lines per second (on the printer's simulated clock) for ping-pong and windowed sending, as a
fraction of the link's byte limit: (baud / 10) bytes per second divided by the average framed
line length. The job is many short segments (0.05 mm at 100 mm/s), so the serial link, not the
motion, is the bottleneck — the case where flow control matters. Goal: windowed >= 90 %.

Run: ``.venv/bin/python bench/stream.py [lines] [latency_s]``
"""

from __future__ import annotations

import sys
import time

from freeshell_fab.printer import frame, load_job, stream_gcode

BAUD = 250000


def make_job(n: int) -> list[str]:
    """A serpentine of 0.05 mm extruding segments: rows of 200 steps along X, 0.05 mm apart in Y."""
    lines = ["G90", "M83", "M302 S0"]  # M302 S0: cold extrusion allowed, the mock heaters stay off
    for i in range(n):
        row, step = divmod(i, 200)
        x = step if row % 2 == 0 else 199 - step
        lines.append(f"G1 X{100 + 0.05 * x:.2f} Y{100 + 0.05 * (row % 400):.2f} E0.0020 F6000")
    return lines


def main() -> None:
    """Measure both flow-control modes on the same job and print lines/s against the limit."""
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 20000
    latency = float(sys.argv[2]) if len(sys.argv) > 2 else 0.001
    job = load_job(make_job(n))
    mean_bytes = sum(len(frame(i + 1, c)) for i, c in enumerate(job.commands)) / len(job)
    limit = BAUD / 10 / mean_bytes
    port = f"mock://?advanced_ok=1&baud={BAUD}&latency={latency}"
    print(f"{len(job)} lines, mean framed line {mean_bytes:.1f} bytes, {BAUD} baud, reply latency {latency * 1000:g} ms")
    print(f"link limit: {limit:.0f} lines/s")
    rates = {}
    for name, window in (("ping-pong", 1), ("windowed", None)):
        wall = time.perf_counter()
        report = stream_gcode(job, port, window=window)
        wall = time.perf_counter() - wall
        rate = report.lines_acked / report.seconds
        rates[name] = rate
        print(f"{name:>10}: {rate:7.0f} lines/s = {rate / limit:6.1%} of the limit "
              f"({report.seconds:.2f} s simulated, {wall:.2f} s wall, {report.flow_control})")
    print(f"windowed / ping-pong: {rates['windowed'] / rates['ping-pong']:.2f}x")


if __name__ == "__main__":
    main()
