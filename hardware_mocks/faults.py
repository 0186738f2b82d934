"""Fault injection for the mock Marlin: by rate (seeded RNG) or by line number.

A :class:`FaultPlan` is asked once for every numbered line the device receives and answers the
fault to apply to it (or ``None``). Rate faults target numbered lines only: an unnumbered command
carries no checksum, so no host could detect its corruption, and testing that would test nothing.

Fault kinds
-----------
``corrupt``       one byte of the received line is replaced (the checksum check catches it)
``drop_line``     the line is lost on the wire; the device never sees it
``drop_ok``       the line is executed but its ``ok`` is lost
``resend_no_ok``  the line is refused (as if corrupt) and the ``ok`` after ``Resend:`` is missing
``garbage``       a line of noise reaches the host before the reply
``silent``        the device stops processing and answering for ``silent_s`` seconds
``disconnect``    the connection drops (reads and writes raise ``SerialException``)
``reset``         the board resets: queue, planner and line number are lost, ``start`` is printed
``stuck``         the firmware answers but takes no line: from this line on every received line
                  (numbered or not, probes included) is discarded, while commands already queued
                  finish and ``wait`` (every ``wait`` s, 1 s if ``wait=0``) and auto-reported
                  temperatures keep coming; only a board reset (a reconnect) cures it
``babble``        like ``stuck``, but instead of ``wait`` it prints an error without a ``Resend:``
                  every ``wait`` s: answers that keep every timeout from firing

Example
-------
>>> plan = FaultPlan(rate=0.02, kinds=RECOVERABLE, seed=3, at={5000: "reset"})
>>> plan.fault_for(5000)
'reset'
"""

from __future__ import annotations

import random

KINDS = ("corrupt", "drop_line", "drop_ok", "resend_no_ok", "garbage", "silent", "disconnect", "reset", "stuck", "babble")
# The kinds a job survives without the user: the default mix for rate faults.
RECOVERABLE = ("corrupt", "drop_line", "drop_ok", "resend_no_ok", "garbage", "silent")


class FaultPlan:
    """Decide the fault for each received numbered line.

    ``rate`` is the probability (0..1) that a received numbered line gets one fault, chosen
    uniformly from ``kinds``; ``at`` maps a line number to a fault kind that fires the first time
    that line is received (so a corrupted line is not corrupted again on its resend), or to
    several joined by ``+`` that fire on its successive receptions (``"corrupt+drop_line"``: the
    resend of the corrupted line is lost too).
    """

    def __init__(self, rate: float = 0.0, kinds: tuple[str, ...] = RECOVERABLE, seed: int = 0,
                 at: dict[int, str] | None = None) -> None:
        # "+" joins kinds ("corrupt+drop_line"); a URL query decodes it to a space.
        self.at = {line: kind.replace(" ", "+").split("+") for line, kind in (at or {}).items()}
        unknown = [k for k in (*kinds, *(k for ks in self.at.values() for k in ks)) if k not in KINDS]
        if unknown:
            raise ValueError(f"unknown fault kind {unknown[0]!r} (known: {', '.join(KINDS)})")
        if not 0.0 <= rate <= 1.0:
            raise ValueError(f"fault rate {rate} is not within 0..1")
        if rate > 0 and not kinds:
            raise ValueError("a fault rate needs at least one fault kind")
        self.rate = rate
        self.kinds = tuple(kinds)
        self.rng = random.Random(seed)
        self.counts = {k: 0 for k in KINDS}

    def fault_for(self, line_number: int) -> str | None:
        """The fault to apply to this reception of numbered line ``line_number``, or ``None``."""
        planned = self.at.get(line_number)
        kind = planned.pop(0) if planned else None
        if planned == []:
            del self.at[line_number]
        if kind is None and self.rate and self.rng.random() < self.rate:
            kind = self.kinds[self.rng.randrange(len(self.kinds))]
        if kind is not None:
            self.counts[kind] += 1
        return kind

    def corrupt(self, line: bytes) -> bytes:
        """``line`` with one byte (not the newline) replaced by a different printable byte."""
        body = bytearray(line.rstrip(b"\n"))
        if not body:
            return line
        i = self.rng.randrange(len(body))
        new = self.rng.randrange(33, 126)
        body[i] = new if new != body[i] else new + 1
        return bytes(body) + b"\n"

    def garbage(self) -> bytes:
        """A line of line noise: bytes no Marlin reply starts with."""
        noise = bytes(self.rng.randrange(0x80, 0x100) for _ in range(self.rng.randrange(3, 12)))
        return noise + b"\n"
