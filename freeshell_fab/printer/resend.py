"""Judging a resend request (``Resend: r``): what it says about the printer, and what to do.

A request for line ``r`` says the printer's line counter is ``r - 1``: it has every line up to
``r - 1`` and refuses every other until ``r`` arrives. Marlin's counter only moves forward (short
of a reset, which prints ``start``, or the host's own M110), so a request naming a counter below
one already seen is an old one that crossed the host's later lines: *stale*, nothing to do.
Lines already on their way behind a refused one draw the same request again; the streamer waits
until the link is quiet before it resends, so those are absorbed, not acted on.

A request naming a line beyond any sent (a firmware whose counter drifted) or the same line
asked for again and again (a resend loop: every copy refused) calls for a resynchronisation:
the streamer waits until nothing is in flight and sets the counter with ``M110 N<last line the
printer confirmed>``. Both are bounded: a loop ends the job after ``max_repeats`` requests for
one line, a counter that keeps drifting after ``max_resyncs`` resynchronisations.

Example
-------
>>> judge = ResendJudge(max_repeats=25, resync_every=8)
>>> judge.judge(7, counter=5, sent_max=9)    # line 7 was corrupted
'rewind'
>>> judge.judge(6, counter=6, sent_max=9)    # older than what the printer said since
'stale'
>>> judge.judge(20, counter=6, sent_max=9)   # beyond N9: the counter drifted
'beyond'
"""

from __future__ import annotations


class ResendLoop(Exception):
    """The same line was refused too often, or the counter kept drifting: the job must stop."""


class ResendJudge:
    """Classify resend requests as ``"rewind"``, ``"stale"``, ``"resync"`` or ``"beyond"``.

    ``max_repeats``: requests for one line (without the counter moving past it) before the job
    stops; ``resync_every``: every how many of them the link is resynchronised instead of simply
    resending; ``max_resyncs``: resynchronisations without progress before the job stops."""

    def __init__(self, max_repeats: int = 25, resync_every: int = 8, max_resyncs: int = 3) -> None:
        self.max_repeats, self.resync_every, self.max_resyncs = max_repeats, resync_every, max_resyncs
        self.line: int | None = None
        self.repeats = 0
        self.resyncs = 0
        self._mark = -(1 << 62)  # the counter at the last resynchronisation

    def judge(self, r: int, counter: int, sent_max: int) -> str:
        """The printer asks for line ``r``; ``counter`` is the highest line it is known to have,
        ``sent_max`` the highest line sent. Raises ResendLoop when the job must stop."""
        if r - 1 > sent_max:
            self._resynced(counter, f"the printer asked for line N{r}, beyond the last line sent "
                                    f"(N{sent_max}), after {self.resyncs} resynchronisations")
            return "beyond"
        if r - 1 < counter:
            return "stale"
        self.repeats = self.repeats + 1 if r == self.line else 1
        self.line = r
        if self.repeats > self.max_repeats:
            raise ResendLoop(f"resend loop: the printer asked for line N{r} {self.repeats} times in a row")
        if self.repeats % self.resync_every == 0:
            self._resynced(counter, f"resend loop: the printer asked for line N{r} {self.repeats} times in a row")
            return "resync"
        return "rewind"

    def _resynced(self, counter: int, reason: str) -> None:
        self.resyncs = self.resyncs + 1 if counter <= self._mark else 1
        self._mark = counter
        if self.resyncs > self.max_resyncs:
            raise ResendLoop(reason)

    def progress(self, counter: int) -> None:
        """The printer's counter reached ``counter``: a line asked for before is through."""
        if self.line is not None and counter >= self.line:
            self.line, self.repeats = None, 0
