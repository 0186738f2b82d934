"""How long the printer may legitimately take to answer: the streamer's deadlines.

Two clocks guard every wait. The *reply timer* (:class:`ReplyTimer`, like TCP's retransmission
timer) learns how long answers usually take and says when one is overdue: then the streamer asks
the printer where it is, which costs one line and harms nothing if the answer was merely late.
The *allowance* (:class:`Allowance`) is how long the commands in flight may keep the printer from
answering at all — heating (M109/M190), homing and probing (G28/G29), dwells (G4) and the moves
that fill the planner ahead of a command — plus the user's ``timeout_s``; only when that passes
without an answer does a wait count as a timeout, and a few in a row end the job.

Example
-------
>>> motion, waits = command_seconds(["G90", "G1 X100 F6000", "M109 S210", "G4 S5"])
>>> motion.tolist(), waits.tolist()
([0.0, 1.0, 0.0, 5.0], [0.0, 0.0, 900.0, 0.0])
>>> allowance = Allowance(motion + waits, timeout_s=10.0)
>>> allowance.for_lines(2, 3)   # lines 2..3 in flight (1-based): the move ahead of them counts
911.0
"""

from __future__ import annotations

import math
import re
from typing import Sequence

import numpy as np

# Seconds a command may take beyond moving (a printer without busy: messages says nothing meanwhile).
LONG_COMMANDS_S = {"G28": 240.0, "G29": 900.0, "M109": 900.0, "M190": 900.0, "M400": 300.0, "M303": 1800.0,
                   "M600": 1800.0}
PLANNER_DEPTH = 20   # moves that can wait in Marlin's planner and queue ahead of a command (16 + 4)
RTO_FLOOR_S = 0.025  # an answer is never overdue sooner (link latency and scheduling jitter)

_CODE = re.compile(r"^\s*([GMgm])0*(\d+)(?![\d.])")
_WORD = re.compile(r"([A-Za-z])\s*([-+]?(?:\d+\.?\d*|\.\d+))")


def command_seconds(commands: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """Seconds each command can keep the printer busy, as ``(motion_s, wait_s)``: moves take
    their length over their feedrate (no acceleration: an estimate, not a bound) and G4 its dwell
    (``motion_s``, known from the file); the commands of :data:`LONG_COMMANDS_S` (heating,
    homing, probing: nobody knows how long) their allowance (``wait_s``). Others take 0.

    Tracks absolute/relative positioning (G90/G91, M82/M83, G92) and the modal feedrate."""
    out = np.zeros(len(commands))
    waits = np.zeros(len(commands))
    position = {"X": 0.0, "Y": 0.0, "Z": 0.0, "E": 0.0}
    relative = relative_e = False
    feed_mm_s = 25.0
    for i, command in enumerate(commands):
        m = _CODE.match(command)
        if not m:
            continue
        code = m.group(1).upper() + m.group(2)
        if code in ("G0", "G1"):
            words = {k.upper(): float(v) for k, v in _WORD.findall(command[m.end():])}
            if words.get("F", 0.0) > 0:
                feed_mm_s = words["F"] / 60.0
            squared = 0.0
            for axis in "XYZ":
                if axis in words:
                    target = position[axis] + words[axis] if relative else words[axis]
                    squared += (target - position[axis]) ** 2
                    position[axis] = target
            length = math.sqrt(squared)
            if "E" in words:
                target = position["E"] + words["E"] if relative_e else words["E"]
                length = length or abs(target - position["E"])
                position["E"] = target
            out[i] = length / feed_mm_s
        elif code == "G4":
            words = {k.upper(): float(v) for k, v in _WORD.findall(command[m.end():])}
            out[i] = words.get("S", 0.0) + words.get("P", 0.0) / 1000.0
        elif code in ("G90", "G91"):
            relative = relative_e = code == "G91"
        elif code in ("M82", "M83"):
            relative_e = code == "M83"
        elif code == "G92":
            for k, v in _WORD.findall(command[m.end():]):
                if k.upper() in position:
                    position[k.upper()] = float(v)
        else:
            waits[i] = LONG_COMMANDS_S.get(code, 0.0)
    return out, waits


class Allowance:
    """Seconds the printer may take to answer, for any run of lines in flight.

    ``seconds`` is the sum of :func:`command_seconds` of the job (line ``n`` is ``seconds[n - 1]``)."""

    def __init__(self, seconds: np.ndarray, timeout_s: float) -> None:
        self.timeout_s = timeout_s
        self._cumulative = np.concatenate([[0.0], np.cumsum(seconds)]).tolist()  # a list: asked for per reply

    def for_lines(self, first: int, last: int) -> float:
        """``timeout_s`` plus the time of lines ``first..last`` and of the moves that may still
        be ahead of them in the planner (1-based, clamped to the job; an empty run gives the
        moves before ``first``)."""
        n = len(self._cumulative) - 1
        hi = min(max(last, first - 1, 0), n)
        lo = min(max(first - 1 - PLANNER_DEPTH, 0), hi)
        return self.timeout_s + float(self._cumulative[hi] - self._cumulative[lo])

    def for_command(self, command: str) -> float:
        """``timeout_s`` plus the allowance of one control command (M400, M109, a move...)."""
        motion, waits = command_seconds([command])
        return self.timeout_s + float(motion[0] + waits[0])


class ReplyTimer:
    """When is an answer overdue? Smoothed answer time plus four deviations (RFC 6298), never
    below :data:`RTO_FLOOR_S` nor above ``ceiling_s``."""

    def __init__(self, floor_s: float = RTO_FLOOR_S) -> None:
        self.floor_s = floor_s
        self.smoothed_s: float | None = None
        self.deviation_s = 0.0

    def sample(self, seconds: float) -> None:
        """An answer took ``seconds`` from the request (or the previous answer) to arrive."""
        if self.smoothed_s is None:
            self.smoothed_s, self.deviation_s = seconds, seconds / 2
        else:
            self.deviation_s = 0.75 * self.deviation_s + 0.25 * abs(self.smoothed_s - seconds)
            self.smoothed_s = 0.875 * self.smoothed_s + 0.125 * seconds

    def overdue_s(self, ceiling_s: float, expected_s: float = 0.0) -> float:
        """Seconds after which an answer is overdue: at least ``expected_s`` (the time the
        printer is known to need) and the floor, at most ``ceiling_s``."""
        learnt = 0.0 if self.smoothed_s is None else self.smoothed_s + 4 * self.deviation_s
        return min(max(learnt, 1.5 * expected_s, self.floor_s), ceiling_s)
