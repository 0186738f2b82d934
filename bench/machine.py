"""What machine a benchmark ran on, for the first line of its output (every bench prints it).

>>> cpu_model()
'AMD EPYC (2 logical CPUs)'
"""

from __future__ import annotations

import os
import platform


def cpu_model() -> str:
    """The CPU model from /proc/cpuinfo and the number of logical CPUs (else what the platform says)."""
    try:
        with open("/proc/cpuinfo") as info:
            names = [line.split(":", 1)[1].strip() for line in info if line.startswith("model name")]
        if names:
            return f"{names[0]} ({len(names)} logical CPUs)"
    except OSError:
        pass
    return f"{platform.processor() or platform.machine()} ({os.cpu_count()} logical CPUs)"


def load_average() -> str:
    """The 1 / 5 / 15 minute load averages, e.g. ``'0.5 / 0.7 / 0.9'``."""
    try:
        return " / ".join(f"{v:.1f}" for v in os.getloadavg())
    except OSError:
        return "unknown"
