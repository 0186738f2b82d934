"""Deciding what to do with a resend request (``Resend: n`` / ``rs n``).

Marlin answers a bad line with ``Error:...Last Line: L`` and ``Resend: L+1``, then drops what is
waiting in its RX buffer. Lines that were already on their way behind the bad one arrive after
the drop and each draws another "Line Number is not Last Line Number+1" error with the same
request: those are stale and must not rewind the stream again, or every rewind would send a
window of lines that draw more stale requests. So once the stream went back to line ``n``, a
*line-number* error asking for ``n`` again is taken as stale; a checksum error for ``n`` is real
(the resent copy was corrupted). The rare real line-number failure of the resent copy (it was
lost on the wire) shows up as an overdue reply, and the probe's answer is always honoured. The
printer's counter never goes back (short of a reset, which prints ``start``), so an older
request is stale too.

A request for a line that was never sent, or one older than the kept history, or the same line
asked for again and again without progress, aborts the job with a clear message.

Example
-------
>>> tracker = ResendTracker(history=1000)
>>> tracker.request(7, sent_upto=9, after_line_number_error=False)  # line 7 was corrupted
True
>>> tracker.request(7, sent_upto=9, after_line_number_error=True)   # stale: line 8 arrived late
False
"""

from __future__ import annotations

from freeshell_fab.errors import PrinterError


class ResendTracker:
    """Classify resend requests as a rewind (True) or stale (False); raise on hopeless ones.

    ``history`` is how many lines before the newest sent one are kept for resending;
    ``max_repeats`` how often the same line may be requested in a row."""

    def __init__(self, history: int = 10_000, max_repeats: int = 25) -> None:
        self.history = history
        self.max_repeats = max_repeats
        self.reset()

    def reset(self, first: int = 1) -> None:
        """Forget all requests (after a handshake set the printer's line counter to ``first - 1``)."""
        self.last = first - 1
        self.honour_next = False
        self.repeats = 0

    def probe_sent(self) -> None:
        """A probe went out: the next request is its answer and must never be taken for stale."""
        self.honour_next = True

    def request(self, n: int, sent_upto: int, after_line_number_error: bool) -> bool:
        """The printer asks for line ``n``; ``sent_upto`` is the highest line sent so far.

        Returns True when the stream must continue from ``n``, False for a stale request."""
        if n > sent_upto + 1:
            raise PrinterError(f"the printer asked for line N{n}, which was never sent (last sent: N{sent_upto})")
        honour, self.honour_next = self.honour_next, False
        # a probe's answer is the printer's own line counter: authoritative even if older
        if n < self.last and not honour:
            return False
        if n == self.last:
            if after_line_number_error and not honour:
                return False
            self.repeats += 1
            if self.repeats > self.max_repeats:
                raise PrinterError(f"resend loop: the printer asked for line N{n} {self.repeats} times in a row")
        else:
            self.repeats = 0
        if n < sent_upto - self.history:
            raise PrinterError(f"the printer asked for line N{n}, older than the {self.history} lines kept for resending")
        self.last = n
        return True
