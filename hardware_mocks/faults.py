"""Fault injection for the mock Marlin: which fault hits a received line (:class:`FaultPlan`, by
rate with a seeded RNG or by line number) and what it does to it (:class:`FaultInjector`, which
sits on the firmware's receive path).

Rate faults target numbered lines only: an unnumbered command carries no checksum, so no host
could detect its corruption, and testing that would test nothing.

Fault kinds
-----------
``corrupt``       one byte of the received line is replaced (the checksum check catches it)
``drop_bytes``    1 to 3 bytes after the line number are lost (never just two equal ones, which the
                  XOR checksum cannot see); losing the newline merges the line with the next one
                  (a loss inside the number itself would leave a checksummed line without a
                  number, which Marlin 2.0.x runs as it is: no host can detect that)
``drop_line``     the line is lost on the wire; the device never sees it
``drop_ok``       the line is executed but its ``ok`` is lost
``resend_no_ok``  the line is refused (as if corrupt) and the ``ok`` after ``Resend:`` is missing
``garbage``       a line of noise reaches the host before the reply
``silent``        the device stops processing and answering for ``silent_s`` seconds
``busy``          the firmware keeps the command ``hold`` seconds (option) before running it, printing
                  ``busy: processing`` at the M113 interval (a slow command the host must wait for)
``drift``         the firmware's line counter jumps ``drift`` lines ahead just before the line is
                  checked: it and every later line are refused, each request naming a line beyond
                  the ones sent, until the host sets the counter again with M110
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
import re
from dataclasses import dataclass

KINDS = ("corrupt", "drop_bytes", "drop_line", "drop_ok", "resend_no_ok", "garbage", "silent", "busy",
         "drift", "disconnect", "reset", "stuck", "babble")
# The kinds a job survives without the user: the default mix for rate faults.
RECOVERABLE = ("corrupt", "drop_bytes", "drop_line", "drop_ok", "resend_no_ok", "garbage", "silent", "busy")
_NUMBER = re.compile(rb"N-?\d+")
PLANTED_MARGIN = 8  # lines before a planted fault that rate faults spare


class FaultPlan:
    """Decide the fault for each received numbered line.

    ``rate`` is the probability (0..1) that a received numbered line gets one fault, chosen
    uniformly from ``kinds``; ``at`` maps a line number to a fault kind that fires the first time
    that line is received (so a corrupted line is not corrupted again on its resend), or to
    several joined by ``+`` that fire on its successive receptions (``"corrupt+drop_line"``: the
    resend of the corrupted line is lost too).

    A planted fault stands alone: rate faults spare the :data:`PLANTED_MARGIN` lines before it.
    (A lost ``ok`` of the last line run before a reset or a hang would leave that line's fate
    unknown to any host: there is nothing left to ask.)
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
        if kind is None and self.rate and self.rng.random() < self.rate \
                and not any(0 < planted - line_number <= PLANTED_MARGIN for planted in self.at):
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

    def drop_bytes(self, line: bytes) -> bytes:
        """``line`` with 1 to 3 consecutive bytes after its line number removed (the newline may
        be among them), chosen among the losses Marlin's checks catch. The XOR checksum misses
        a few: two equal bytes (``G1 X100.5`` arriving as ``G1 X1.5``), or a lost newline
        together with the checksum digits that happen to cancel out (``*0``, ``*42``, the ``4``
        of ``*24``...), merging two lines into one that passes. No host can notice those, so the
        mock does not make them (one body byte is lost instead, which always shows)."""
        number = _NUMBER.match(line)
        start = number.end() if number else 0
        count = self.rng.randrange(1, 4)
        i = self.rng.randrange(start, max(len(line) - count + 1, start + 1))
        lost = line[:i] + line[i + count:]
        if _passes_undetected(lost, line):
            star = line.rfind(b"*")
            i = self.rng.randrange(start, max(star, start + 1))
            lost = line[:i] + line[i + 1:]
        return lost

    def garbage(self) -> bytes:
        """A line of line noise: bytes no Marlin reply starts with."""
        noise = bytes(self.rng.randrange(0x80, 0x100) for _ in range(self.rng.randrange(3, 12)))
        return noise + b"\n"


def _passes_undetected(lost: bytes, line: bytes) -> bool:
    """Would ``lost`` (``line`` with bytes removed) get past Marlin's checksum check, alone or
    merged with the next line (whose checksum then covers the rest of this one)?"""
    from .marlin import checksum  # the firmware's own check (marlin imports this module)

    if not lost.endswith(b"\n"):
        return checksum(lost) == 0
    star = lost.rfind(b"*")
    if star < 0:
        return False
    digits = lost[star + 1:].strip()
    return digits.isdigit() and int(digits) == checksum(lost[:star])


@dataclass
class Delivery:
    """A received line as the firmware's line checks get it, with what the fault asked for."""

    raw: bytes
    drop_ok: bool = False        # run it, but lose its ok
    no_resend_ok: bool = False   # refuse it, with no ok after the Resend
    hold_s: float = 0.0          # stay busy this long before running it


class FaultInjector:
    """The receive path of the mock firmware: each received line passes :meth:`receive`.

    It keeps the state faults leave behind: ``silent_until`` (simulated s), ``stuck`` and
    ``babbling`` (cleared by :meth:`power_on`). ``device`` is the :class:`~.marlin.
    MarlinDevice` it acts on (``now``, ``last_n``, ``emit``, ``put_back``, ``reset``,
    ``disconnect``, ``hang``)."""

    def __init__(self, plan: FaultPlan, silent_s: float, hold_s: float, drift_lines: int) -> None:
        self.plan = plan
        self.silent_s, self.hold_s, self.drift_lines = silent_s, hold_s, drift_lines
        self.power_on()

    @property
    def counts(self) -> dict[str, int]:
        """Fired faults by kind."""
        return self.plan.counts

    def power_on(self) -> None:
        """A board reset cures every lasting fault."""
        self.silent_until = 0.0
        self.stuck = self.babbling = False
        self._spare_next = False  # the next line is one a fault put back: it is not hit again

    def receive(self, raw: bytes, device) -> Delivery | None:
        """What the firmware gets of the received line ``raw`` (None: nothing, for now)."""
        if self.stuck:
            return None
        if raw[:1] != b"N" or self._spare_next:
            self._spare_next = False
            return Delivery(raw)
        number = _NUMBER.match(raw)
        fault = self.plan.fault_for(int(raw[1:number.end()]) if number else -1)
        if fault is None:
            return Delivery(raw)
        if fault == "drop_line":
            return None
        if fault == "silent":
            device.put_back(raw)
            self._spare_next = True
            self.silent_until = device.now + self.silent_s
            return None
        if fault == "drop_bytes":
            raw = self.plan.drop_bytes(raw)
            if not raw.endswith(b"\n"):  # the newline was lost: the line runs into the next one
                device.put_back(raw)
                self._spare_next = True
                return None
            return Delivery(raw)
        if fault == "disconnect":
            device.disconnect()
            return None
        if fault == "reset":
            device.reset()
            return None
        if fault in ("stuck", "babble"):
            self.stuck, self.babbling = True, fault == "babble"
            device.hang()
            return None
        if fault == "drift":
            device.last_n += self.drift_lines
            return Delivery(raw)
        if fault == "corrupt":
            return Delivery(self.plan.corrupt(raw))
        if fault == "garbage":
            device.emit(self.plan.garbage().rstrip(b"\n").decode("latin-1"))
            return Delivery(raw)
        if fault == "busy":
            return Delivery(raw, hold_s=self.hold_s)
        return Delivery(raw, drop_ok=fault == "drop_ok", no_resend_ok=fault == "resend_no_ok")
