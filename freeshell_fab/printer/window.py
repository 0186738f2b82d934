"""Flow control: how many numbered lines may be in flight.

:class:`PingPong` sends a line only when the previous one was acknowledged — what every host must
do unless the firmware reports its free buffer. :class:`AdvancedWindow` keeps several lines in
flight when Marlin's ADVANCED_OK replies ``ok N<last line> P<planner free> B<queue free>``: each
such ``ok`` is a snapshot of the printer, so the window is recomputed from it and a lost ``ok``
only delays the next snapshot instead of leaking a slot.

Both keep ``pending``: the numbered lines sent and not yet known to be acknowledged, oldest first.

Example
-------
>>> flow = PingPong()
>>> flow.can_send(sent_upto=0), flow.sent(1), flow.can_send(sent_upto=1)
(True, None, False)
>>> flow.ok(OK)
1
"""

from __future__ import annotations

from collections import deque

from freeshell_fab.printer.framing import MAX_LINE_BYTES
from freeshell_fab.printer.replies import OK, Reply

__all__ = ["PingPong", "AdvancedWindow", "OK"]


class PingPong:
    """One numbered line in flight at a time."""

    def __init__(self) -> None:
        self.pending: deque[int] = deque()

    @property
    def in_flight(self) -> int:
        """Numbered lines sent and not yet known to be acknowledged."""
        return len(self.pending)

    def can_send(self, sent_upto: int, size: int = 0) -> bool:
        """May the next line (``size`` bytes) go out now? ``sent_upto`` is the highest line sent."""
        return not self.pending

    def sent(self, n: int, size: int = 0) -> None:
        """Line ``n`` (``size`` bytes framed) went out."""
        self.pending.append(n)

    def ok(self, reply: Reply, after_resend: bool = False) -> int | None:
        """An ``ok`` arrived (``after_resend``: right after a ``Resend:`` line): the line it
        acknowledges (the oldest pending), or None if none was."""
        return self.pending.popleft() if self.pending else None

    def discard_from(self, n: int) -> None:
        """The printer asked for line ``n`` again: lines ``>= n`` will be sent anew, no ok will come."""
        while self.pending and self.pending[-1] >= n:
            self.pending.pop()

    def clear_before(self, n: int) -> list[int]:
        """The printer confirmed it received every line ``< n``: stop waiting for their oks."""
        done = []
        while self.pending and self.pending[0] < n:
            done.append(self.pending.popleft())
        return done

    def settle(self, counter: int) -> None:
        """The printer has run every line up to ``counter`` and holds nothing else."""
        self.pending.clear()


class AdvancedWindow(PingPong):
    """Several lines in flight, paced by ADVANCED_OK snapshots.

    Marlin prints ``B = BUFSIZE - queue length``. After a command, the queue length still counts
    that command, so ``B`` is at most ``BUFSIZE - 1``; after a resend request it can be
    ``BUFSIZE``. Hence ``bufsize`` is learnt as the larger of (normal B + 1) and (resend B), and
    the commands still waiting in the printer are ``bufsize - B - 1`` (``bufsize - B`` after a
    resend). Outstanding work is those plus the lines sent after the snapshot's ``N``: commands
    not yet executed. A line may go out while it is below ``limit``; by default while all fit in
    the printer's queue even if none finishes, plus at most ``spare_bytes`` of lines waiting in
    its serial input behind a full queue (Marlin's smallest RX buffer holds 128 bytes), so it can
    never overflow: on a link whose answers come late, those lines keep the wire busy."""

    def __init__(self, limit: int | None = None, spare_bytes: int = 64) -> None:
        super().__init__()
        self.limit, self.spare_bytes = limit, spare_bytes
        self.bufsize = 0
        self.device_line: int | None = None
        self.queued = 0
        self._sizes: dict[int, int] = {}

    def sent(self, n: int, size: int = 0) -> None:
        """Line ``n`` (``size`` bytes framed) went out."""
        super().sent(n, size)
        self._sizes[n] = size

    def can_send(self, sent_upto: int, size: int = 0) -> bool:
        """May the next line (``size`` bytes) go out? One at a time until the first snapshot
        arrived; always when nothing is pending (a snapshot older than the last resync must not
        stall)."""
        if not self.pending:
            return True
        if self.device_line is None or self.bufsize < 2:
            return False
        outstanding = max(sent_upto - self.device_line, 0) + self.queued
        if self.limit is not None or outstanding < self.bufsize:
            return outstanding < (self.limit or self.bufsize)
        beyond_queue = outstanding - self.bufsize  # lines already waiting behind a full queue
        waiting = sum(self._sizes.get(n) or MAX_LINE_BYTES for n in range(sent_upto - beyond_queue + 1, sent_upto + 1))
        return waiting + (size or MAX_LINE_BYTES) <= self.spare_bytes  # an unknown size counts as the longest

    def ok(self, reply: Reply, after_resend: bool = False) -> int | None:
        """Take the snapshot of an ADVANCED_OK reply; returns the newest line it acknowledges."""
        if reply.buffer_free is None:
            return super().ok(reply)
        executing = 0 if after_resend else 1
        self.bufsize = max(self.bufsize, reply.buffer_free + executing)
        self.device_line = reply.line
        self.queued = max(self.bufsize - reply.buffer_free - executing, 0)
        done = self.clear_before(reply.line - self.queued + 1)
        for n in done:
            self._sizes.pop(n, None)
        return done[-1] if done else None

    def settle(self, counter: int) -> None:
        """The printer has run every line up to ``counter`` and holds nothing else: its queue is
        empty, whatever the last snapshot said."""
        super().settle(counter)
        self.device_line, self.queued = counter, 0
        self._sizes.clear()

    def discard_from(self, n: int) -> None:
        """Lines ``>= n`` will be sent anew: they are not in the printer, whatever N said."""
        super().discard_from(n)
        if self.device_line is not None and self.device_line >= n:
            self.device_line = n - 1
        for line in [line for line in self._sizes if line >= n]:
            del self._sizes[line]
