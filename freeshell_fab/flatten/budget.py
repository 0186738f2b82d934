"""A time budget for one flattening: a deadline, and a record of what was cut short.

The flattening checks the budget between its steps (trials, outer iterations, polish rounds,
bridge pulls); once it has run out, each stage stops where it is and finishes the layout it has
(rigid snap and metrics), so a run always ends with a layout that says what it did not finish.

Example
-------
>>> budget = Budget(120.0)
>>> budget.stage = "trial 1/8"
>>> for it in range(8):
...     if budget.spent(f"contraction after iteration {it} of 8"):
...         break
>>> budget.unfinished      # [] while time was left, else ["trial 1/8: contraction after iteration 3 of 8"]
[]
"""

from __future__ import annotations

import time


def default_time_limit_s(faces: int) -> float:
    """The default budget (s) for a mesh of ``faces`` faces: 120 s, and 0.01 s per face beyond
    12k faces. Measured (AMD EPYC, 2 cores): the paper models take 0.1 s, 16k faces 10 s; one
    trial on the 2.5k-face half tunnel at 400 mm 20 s, its eight trials 250 s."""
    return max(120.0, 0.01 * faces)


class Budget:
    """``limit_s`` seconds of wall time from now (None: no limit). :meth:`spent` answers whether
    the time is up and, when it is, records what the caller is about to leave unfinished, under
    the current :attr:`stage`."""

    def __init__(self, limit_s: float | None):
        self.limit_s = limit_s
        self.deadline = None if limit_s is None else time.perf_counter() + limit_s
        self.stage = ""  # what runs now (e.g. the trial), named once in front of what it leaves
        self._unfinished: dict[str, list[str]] = {}

    @property
    def unfinished(self) -> list[str]:
        """What the time limit cut short, one entry a stage: "trial 1/8: polish after round 2 of
        8, 14 of 30 bridge pulls"."""
        return [f"{stage}: {', '.join(items)}" if stage else ", ".join(items) for stage, items in self._unfinished.items()]

    @property
    def expired(self) -> bool:
        """Whether the time is up (never, without a limit)."""
        return self.deadline is not None and time.perf_counter() >= self.deadline

    def spent(self, what: str) -> bool:
        """True if the time is up; then ``what`` (what stops unfinished, e.g. "polish after round
        2 of 8") is recorded in :attr:`unfinished`."""
        if not self.expired:
            return False
        self._unfinished.setdefault(self.stage, []).append(what)
        return True
