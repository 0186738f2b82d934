"""The printer protocol as a small state machine: HANDSHAKE -> STREAMING <-> RECOVERING ->
FINISHING -> DONE, or STOPPED from anywhere (a :class:`Stop` with the reason).

Correctness rests on the printer's line counter, never on counting ``ok``: Marlin runs a
numbered line only if it is ``counter + 1`` with a right checksum, and every resend repeats the
exact bytes first sent, so no line can run twice and a gap is always refused. A ``Resend: r``
says the counter is ``r - 1``; so does an ADVANCED_OK ``ok N<r - 1>``. Flow control (how many
lines may be in flight) uses the ``ok`` replies; when they go astray only speed suffers.

*Handshake*: wait for the boot banner (``start``), set the counter with ``M110 N<first - 1>``
and wait for its ``ok`` (which shows ADVANCED_OK), read the M115 capabilities, turn on
temperature auto-reports. Like other hosts it sends no out-of-sequence line: a firmware whose
counter follows such a line would be thrown off by it.

*Streaming*: one line in flight (ping-pong) or, with ADVANCED_OK, as many as the printer's
queue holds (:mod:`~freeshell_fab.printer.window`). An answer overdue by the reply timer, a
printer that says ``wait`` while lines are in flight, or a resend request moves to *recovering*.

*Recovering*, in steps that each wait with a deadline (:mod:`~freeshell_fab.printer.watchdog`):
(1) windowed: wait until the link is quiet, so the lines already on their way behind a refused
one (each refused in turn, each draining the printer's input) are gone before anything is sent
again; (2) after an overdue answer: a *probe*, a numbered line older than the counter (Marlin
refuses it whatever it holds and answers with its counter; it can neither run nor move the
counter); (3) with plain ``ok`` replies: a *barrier*, an ``M105`` whose ``ok T:`` comes after
every earlier command's ``ok``, so no ``ok`` is ever taken for the wrong line (Marlin 1.1 sends
one after ``Resend:``, 2.0.x builds do not); (4) for a resend loop or a counter beyond the lines
sent: ``M110 N<counter>`` (:mod:`~freeshell_fab.printer.resend`). Streaming goes on from the
first line the printer does not have. A wait that runs out is a timeout; a few in a row, or no
line through for a long time while the printer keeps talking, stop the job.

Example
-------
>>> from freeshell_fab.printer import StreamReport
>>> from freeshell_fab.printer.framing import load_job
>>> from freeshell_fab.printer.link import Link
>>> session = Session(load_job(["G28", "G1 X5"]), Link("mock://"), first=1, window=None,
...                   timeout_s=10.0, report=StreamReport(port="mock://", lines_total=2))
>>> session.run(); session.acked
2
"""

from __future__ import annotations

from enum import Enum
from typing import Callable

import numpy as np

from freeshell_fab.printer.control import StreamControl
from freeshell_fab.printer.framing import GcodeJob, frame
from freeshell_fab.printer.link import Link, LinkLost, LinkStalled
from freeshell_fab.printer.replies import Reply, parse_reply
from freeshell_fab.printer.report import StreamReport, StreamStatus
from freeshell_fab.printer.resend import ResendJudge, ResendLoop
from freeshell_fab.printer.state import modal_state, resume_prelude
from freeshell_fab.printer.watchdog import PLANNER_DEPTH, Allowance, ReplyTimer, command_seconds
from freeshell_fab.printer.window import AdvancedWindow, PingPong

END_SEQUENCE = ("M104 S0", "M140 S0", "M107", "G91", "G1 Z5 F600", "G90", "M84")
PARK_LIFT_MM = 5.0
MAX_TIMEOUTS = 5        # waits in a row that may run out; the next one stops the job
BOOT_WAIT_S = 3.0       # how long a board may take to print its banner after the port opened
BOOT_QUIET_S = 0.3      # the banner is over after this much silence
QUIET_FLOOR_S = 0.02    # least silence that makes a windowed link quiet after a refused line
BUSY_GRACE_S = 2.0      # Marlin's default keep-alive interval (M113): a long command says busy this often
POLL_TEMPS_S = 5.0      # M105 polling interval when the firmware cannot auto-report
# Replies that show the printer is working on what it was sent. Auto-reported temperatures,
# "wait" and noise do not: they must not keep a lost command's deadline from expiring.
ANSWERS = frozenset({"ok", "resend", "error", "busy", "position", "firmware", "cap"})


class Phase(str, Enum):
    """Where the session is."""

    HANDSHAKE = "handshake"
    STREAMING = "streaming"
    RECOVERING = "recovering"
    FINISHING = "finishing"
    DONE = "done"
    STOPPED = "stopped"


class Stop(Exception):
    """The job ends; ``reason`` completes the PrinterError message."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def _is_temperature_ok(reply: Reply) -> bool:
    return reply.kind == "ok" and bool(reply.temperatures) and reply.buffer_free is None


def _is_resend(reply: Reply) -> bool:
    return reply.kind == "resend"


class Session:
    """One connection streaming ``job`` lines ``first..len(job)`` over ``link``.

    State for the caller: ``phase``, ``acked`` (the highest line known executed: a stopped job
    resumes after it), ``counter`` (the highest line the printer is known to have),
    ``sent_max``, ``temps``, ``report`` (updated as it goes).

    Windowed, the counter is the highest the printer ever named (an older answer can cross
    later lines). In ping-pong nothing is in flight behind the one line, so the printer's latest
    word is the truth, even below what counting plain oks said (a stray ok cannot move it), and
    the last line is confirmed by the printer's own counter, not by an ok."""

    def __init__(self, job: GcodeJob, link: Link, first: int, window: int | None, timeout_s: float,
                 report: StreamReport, control: StreamControl | None = None,
                 progress: Callable[[StreamStatus], None] | None = None, log=None) -> None:
        self.job, self.link, self.clock = job, link, link.clock
        self.first, self.last = first, len(job)
        self.window, self.timeout_s = window, timeout_s
        self.report, self.control, self.progress, self.log = report, control, progress, log
        motion, waits = command_seconds(job.commands)
        # plain lists: the deadlines are asked for on every reply, over runs of a few lines,
        # where numpy's per-call cost is most of the time
        self.motion_s = motion.tolist()
        self._waits_before = np.concatenate([[0], np.cumsum(waits > 0)]).tolist()  # long commands among lines 1..n
        self._framed: tuple[int, bytes] = (0, b"")
        self.allowance = Allowance(motion + waits, timeout_s)
        self.timer = ReplyTimer()
        self.judge = ResendJudge()
        self.flow: PingPong = PingPong()
        self.phase = Phase.HANDSHAKE
        self.state = "connecting"  # what the user sees: printing, pausing, paused, cancelling, done
        self.next = first
        self.sent_max = self.counter = self.acked = self.named = first - 1
        self.beyond: int | None = None  # a counter the printer named beyond the lines sent
        self.timeouts_in_row = 0
        self.probe_answers_due = 0
        self.poll_s: float | None = None
        self.next_poll = 0.0
        self.poll_outstanding = False
        self.position: dict | None = None
        self.temps: dict = {}
        now = self.clock()
        self.last_answer = self.last_write = self.last_progress = self.t_start = now
        self.after_resend = self._after_resend = False
        self._report_every = max(1, (self.last - first + 1) // 500)
        self._next_report = first

    # -- the whole job -----------------------------------------------------------------------
    def run(self) -> None:
        """Handshake, stream every line, confirm the end. Raises Stop."""
        self.handshake()
        self.phase, self.state = Phase.STREAMING, "printing"
        self.t_start = self.clock()
        self._report_progress()
        self._stream_until(self.last, controls=True)
        while self.named < self.last:  # ping-pong: the printer itself must say it has the last line
            self._recover("overdue")
            self._stream_until(self.last, controls=True)
        self._finish()
        self.phase, self.state = Phase.DONE, "done"
        self._report_progress()

    # -- reading -----------------------------------------------------------------------------
    def _read(self, timeout_s: float) -> Reply | None:
        """The next reply (or None after ``timeout_s``), with what every reply says taken in:
        temperatures, position, the counter, errors, warnings, a reset."""
        text = self.link.read_line(timeout_s)
        if text is None:
            return None
        reply = parse_reply(text)
        kind = reply.kind
        self.after_resend, self._after_resend = self._after_resend, kind == "resend"
        if kind in ANSWERS:
            self.last_answer = self.clock()
        if reply.temperatures:
            self.temps.update(reply.temperatures)
        if kind == "position":
            self.position = reply.position
        elif kind == "start":
            raise Stop("the printer reset itself (it printed 'start') and lost its queue and position")
        elif kind == "resend":
            self._observe_counter(reply.resend - 1)
        elif kind == "ok" and reply.line is not None:
            self._observe_counter(reply.line)
        elif kind == "error":
            self._on_error(text, reply)
        return reply

    def _on_error(self, text: str, reply: Reply) -> None:
        if reply.error_class == "fatal":
            raise Stop(f"the printer reported {text!r}")
        if reply.error_class == "warning":
            if text.lower().startswith("echo:unknown command"):
                self.report.unknown_commands += 1
            if len(self.report.warnings) < 20:
                self.report.warnings.append(text)
            self.report.errors += 1
        elif self.probe_answers_due > 0:
            self.probe_answers_due -= 1  # the refusal a probe asked for
        else:
            self.report.errors += 1

    def _observe_counter(self, counter: int) -> None:
        """The printer named its counter (a Resend: request, an ADVANCED_OK ok)."""
        if counter > self.sent_max:
            self.beyond = counter  # no printer can have a line never sent: its counter drifted
            return
        windowed = isinstance(self.flow, AdvancedWindow)
        self.named = max(self.named, counter) if windowed else counter
        if counter > self.counter:
            self.counter = counter
            self.judge.progress(counter)
            self._progressed()
        elif counter < self.counter and not windowed:
            self.counter = counter  # ping-pong: counting oks said more than the printer has
            self.acked = min(self.acked, counter)

    def _progressed(self) -> None:
        self.last_progress = self.clock()
        self.timeouts_in_row = 0

    def _acked_to(self, n: int) -> None:
        if n > self.acked:
            self.acked = n
            self._progressed()

    def _absorb_ok(self, reply: Reply) -> None:
        """Take in an ``ok`` whose line the caller does not wait for (windowed: a snapshot)."""
        if isinstance(self.flow, AdvancedWindow) and reply.buffer_free is not None and reply.line <= self.sent_max:
            done = self.flow.ok(reply, self.after_resend)
            if done is not None:
                self._acked_to(done)

    def _wait_for(self, done: Callable[[Reply], bool], allowance_s: float) -> bool:
        """Read until ``done(reply)`` (True), or until ``allowance_s`` pass without an answer
        (False). Answers (ok, errors, busy...) restart the allowance; chatter does not."""
        while True:
            self._check_stall(self._hard_s())
            left = allowance_s - (self.clock() - max(self.last_answer, self.last_write))
            if left <= 0:
                return False
            reply = self._read(left)
            if reply is None:
                continue
            if done(reply):
                return True
            if reply.kind == "ok":
                self._absorb_ok(reply)

    def _check_stall(self, hard_s: float) -> None:
        """Stop when no line got through for ``2 MAX_TIMEOUTS`` allowances (``hard_s``, :meth:`_hard_s`)."""
        stalled = self.clock() - self.last_progress
        if stalled > 2 * MAX_TIMEOUTS * hard_s:
            # replies keep coming (so no wait runs out) but no line gets through: stop, never hang
            raise Stop(f"no line was acknowledged for {stalled:.0f} s although the printer keeps answering")

    def _timeout(self, what: str) -> None:
        self.report.timeouts += 1
        self.timeouts_in_row += 1
        self._note(f"timeout: {what}")
        if self.timeouts_in_row > MAX_TIMEOUTS:
            raise Stop(f"the printer stopped answering ({MAX_TIMEOUTS} timeouts of {self.timeout_s:g} s)")

    # -- deadlines ---------------------------------------------------------------------------
    def _in_flight(self) -> tuple[int, int]:
        pending = self.flow.pending
        return (pending[0], pending[-1]) if pending else (self.sent_max + 1, self.sent_max)

    def _hard_s(self) -> float:
        """How long the printer may stay silent about the lines in flight."""
        return self.allowance.for_lines(*self._in_flight())

    def _overdue_s(self, hard_s: float) -> float:
        """When to ask the printer where it is: the learnt answer time, or the longest move that
        may be ahead of the lines in flight, or, behind a long command (heating, homing), the
        first ``busy:`` keep-alive that says the printer is working on it (M113: every 2 s); never
        later than ``hard_s``, the allowance of the lines in flight (:meth:`_hard_s`)."""
        first, last = self._in_flight()
        lo, hi = max(first - 1 - PLANNER_DEPTH, 0), max(min(last, self.last), 0)
        expected = max(self.motion_s[lo:hi]) if hi > lo else 0.0
        if first <= last and self._waits_before[last] > self._waits_before[first - 1]:
            expected = max(expected, BUSY_GRACE_S)
        return self.timer.overdue_s(hard_s, expected)

    # -- writing -----------------------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        if not self._try_write(data):
            raise Stop(f"the printer stopped taking data (none for {self._hard_s():.0f} s)")

    def _try_write(self, data: bytes) -> bool:
        """Write ``data``; False when the printer took no byte of it for the allowance."""
        try:
            self.link.write(data, self._hard_s())
        except LinkStalled:
            return False
        self.last_write = self.clock()
        return True

    def _frame(self, n: int) -> bytes:
        """The bytes of job line ``n``; the streaming loop asks for the next line's several times."""
        if self._framed[0] != n:
            self._framed = (n, frame(n, self.job.commands[n - 1]))
        return self._framed[1]

    def _send_lines(self, limit: int) -> None:
        """Send every line from ``next`` up to ``limit`` the flow control lets go, in one write
        (one system call instead of one per line)."""
        batch = []
        data = self._frame(self.next)
        while self.flow.can_send(self.next - 1, len(data)):
            batch.append(data)
            self.flow.sent(self.next, len(data))
            self.sent_max = max(self.sent_max, self.next)
            self.next += 1
            if self.next > limit:
                break
            data = self._frame(self.next)
        self._write(b"".join(batch))

    def _note(self, text: str) -> None:
        if self.log is not None:
            self.log.note(self.link.elapsed(), text)

    # -- handshake ---------------------------------------------------------------------------
    def handshake(self) -> None:
        """Wait for the banner, set the line counter with M110, learn the firmware."""
        end = self.clock() + BOOT_WAIT_S
        quiet_until = None
        while self.clock() < end and (quiet_until is None or self.clock() < quiet_until):
            text = self.link.read_line(min(end, quiet_until or end) - self.clock())
            if text is not None and (quiet_until is not None or text.strip() == "start"):
                quiet_until = self.clock() + BOOT_QUIET_S  # the banner's lines follow "start"
        base = self.first - 1
        silent_tries = 0
        for _ in range(8):
            self._write(frame(base, f"M110 N{base}"))
            answered = []
            if self._wait_for(lambda r, answered=answered: answered.append(r) or r.kind == "ok", self.timeout_s):
                if not any(r.kind in ("resend", "error") for r in answered):
                    advanced = answered[-1].buffer_free is not None  # the firmware reports ADVANCED_OK
                    break
                self._wait_quiet(1.0)  # a refused M110: let the rest of the refusal pass, try again
                continue
            silent_tries += 1
            if silent_tries >= 2:
                raise Stop(f"no answer from the printer (no 'start', no ok to M110 within {self.timeout_s:g} s, twice)")
        else:
            raise Stop("the printer does not take the line number (M110) after 8 tries")
        self.counter = self.acked = base
        self.beyond = None
        for reply in self._command("M115", collect=True):
            if reply.kind == "firmware":
                self.report.firmware = reply.text.split("FIRMWARE_NAME:", 1)[1].split(" SOURCE_CODE_URL")[0].strip()
            elif reply.kind == "cap":
                name, _, value = reply.text[4:].partition(":")
                self.report.capabilities[name] = value.strip() == "1"
        if self.report.capabilities.get("AUTOREPORT_TEMP"):
            self._command("M155 S2")
        else:
            self.poll_s, self.next_poll = POLL_TEMPS_S, self.clock()
        if advanced and (self.window is None or self.window > 1):
            self.flow = AdvancedWindow(self.window)
            self.report.flow_control = f"windowed ({self.window or 'printer buffer'})"
        if self.first > 1:
            for command in resume_prelude(modal_state(self.job.commands[: self.first - 1])):
                self._command(command)

    def _command(self, text: str, collect: bool = False) -> list[Reply]:
        """Send one unnumbered control command (nothing numbered in flight) and wait for its ok;
        returns the replies before it when ``collect``. A lost answer is a warning, not a stop:
        the command is not repeated (a relative move must not run twice)."""
        self._write(text.encode("ascii") + b"\n")
        replies: list[Reply] = []
        if not self._wait_for(lambda r: r.kind == "ok" or bool(collect and replies.append(r)),
                              self.allowance.for_command(text)):
            self.report.warnings.append(f"{text}: no answer from the printer")
        return replies

    # -- streaming ---------------------------------------------------------------------------
    def _stream_until(self, limit: int, controls: bool = False) -> None:
        """Send lines up to ``limit`` and return once the printer has all of them."""
        while True:
            if controls and self.control is not None and self.control.pending:
                self._controls()
            if controls:
                self._maybe_poll()
            if self.next <= limit and not self.poll_outstanding and self.flow.can_send(
                    self.next - 1, len(self._frame(self.next))):
                self._send_lines(limit)
                continue
            if self.next > limit and self.counter >= limit and not self.poll_outstanding:
                return
            hard = self._hard_s()
            self._check_stall(hard)
            quiet_since = max(self.last_answer, self.last_write)
            overdue = self._overdue_s(hard)
            reply = self._read(overdue - (self.clock() - quiet_since))
            if reply is None:
                if self.clock() - quiet_since >= overdue:
                    self._recover("overdue")
                continue
            self._on_streaming_reply(reply, self.clock() - quiet_since)
            if self.acked >= self._next_report:
                self._report_progress()

    def _on_streaming_reply(self, reply: Reply, waited_s: float) -> None:
        kind = reply.kind
        if kind == "ok":
            if _is_temperature_ok(reply) and self.poll_outstanding:
                self.poll_outstanding = False
                return
            if reply.line is not None and reply.line > self.sent_max:
                self._recover("beyond")
                return
            if reply.line is not None and not isinstance(self.flow, AdvancedWindow):
                done = self.flow.clear_before(reply.line + 1)  # ping-pong on ADVANCED_OK: N says which
                n = done[-1] if done else None
            else:
                n = self.flow.ok(reply, self.after_resend)
                if n is not None and n > self.counter and not isinstance(self.flow, AdvancedWindow):
                    self.counter = n  # ping-pong: this ok is the printer's for line n
                    self.judge.progress(n)
            if n is not None:
                self.timer.sample(waited_s)
                self._acked_to(n)
        elif kind == "resend":
            try:
                verdict = self.judge.judge(reply.resend, self.counter, self.sent_max)
            except ResendLoop as loop:
                raise Stop(str(loop)) from None
            if verdict != "stale":
                self._recover(verdict)
        elif kind == "wait" and self.flow.in_flight:
            self._recover("overdue")  # idle with an empty queue while lines are in flight: one was lost

    def _maybe_poll(self) -> None:
        if self.poll_s is not None and not self.flow.in_flight and not self.poll_outstanding \
                and self.clock() >= self.next_poll:
            self._write(b"M105\n")  # only with nothing in flight: its "ok T:" comes before any line's ok
            self.poll_outstanding = True
            self.next_poll = self.clock() + self.poll_s

    # -- recovering --------------------------------------------------------------------------
    def _recover(self, cause: str) -> None:
        """Bring the host back in step with the printer, then go on from the first line it lacks.

        ``cause``: ``"overdue"`` (an answer is late: ask where the printer is), ``"rewind"``
        (it refused a line), ``"resync"`` (it keeps refusing one), ``"beyond"`` (it named a
        counter beyond the lines sent)."""
        phase, self.phase = self.phase, Phase.RECOVERING
        windowed = isinstance(self.flow, AdvancedWindow)
        self._note(f"recovering ({cause}): printer has N{self.counter}, sent up to N{self.sent_max}")
        if windowed:
            self._wait_quiet(QUIET_FLOOR_S)
        if cause == "overdue":
            self._probe()
        refused = self.flow.pending[0] if self.flow.pending else None
        if not (windowed and cause == "rewind") or self.beyond is not None:
            extra_oks = self._barrier()
            if cause == "rewind" and refused == self.counter + 1 and not windowed:
                # the refused line cannot have an ok: any before the M105's is the one after Resend:
                self.report.resend_sends_ok = bool(extra_oks) or bool(self.report.resend_sends_ok)
        if self.beyond is not None or cause in ("resync", "beyond"):
            self._resync()
        if self.next > self.counter + 1:
            self.report.resends += 1
        self.next = self.counter + 1
        self.flow.discard_from(self.next)
        self.probe_answers_due = 0
        self.phase = phase

    def _wait_quiet(self, floor_s: float) -> None:
        """Wait until no answer came for a while (longer after each refusal of the same line),
        taking in the refusals of the lines that were on their way. Bounded by the allowance."""
        quiet_s = max(floor_s, 2 * (self.timer.smoothed_s or 0.0)) * 2 ** min(max(self.judge.repeats - 1, 0), 6)
        start = self.clock()
        while self.clock() - start < self._hard_s():
            reply = self._read(quiet_s - (self.clock() - self.last_answer))
            if reply is None:
                if self.clock() - self.last_answer >= quiet_s:
                    return
            elif reply.kind == "ok":
                self._absorb_ok(reply)

    def _probe(self) -> None:
        """Ask for the printer's counter: a numbered M105 older than any counter this session
        can have (``first - 2``), refused whatever the printer holds (never run, never a move
        of its counter, never the repeat of its last line a firmware may drop silently),
        answered with ``Resend:``. A probe lost on the way is sent again soon, once; after that
        only when the allowance ran out (a printer busy with M109 may not read it before), and a
        printer that takes no more bytes has not answered either."""
        while True:
            hard = self._hard_s()
            quick = min(max(8 * self._overdue_s(hard), 0.5), hard / 2)
            for wait_s in (quick, hard) if self.timeouts_in_row == 0 else (hard,):
                if not self._try_write(frame(self.first - 2, "M105")):
                    break  # the printer's input is full: it reads nothing
                self.report.probes += 1
                self.probe_answers_due += 1
                self._note("probe")
                if self._wait_for(_is_resend, wait_s):
                    return
            self._timeout("no answer to the probe")

    def _barrier(self) -> int:
        """M105 until its ``ok T:`` arrives: every command before it has run and said ok. Then
        nothing is in flight. Returns the plain oks that came before it."""
        extra = [0]

        def passed(reply: Reply) -> bool:
            if reply.kind == "ok" and not _is_temperature_ok(reply):
                extra[0] += 1
            return _is_temperature_ok(reply)

        while True:
            self._write(b"M105\n")
            if self._wait_for(passed, self._hard_s()):
                break
            self._timeout("no answer to M105")
        self.poll_outstanding = False
        self.flow.settle(self.counter)
        self._acked_to(self.counter)
        return extra[0]

    def _resync(self) -> None:
        """Set the printer's counter to the last line it confirmed (nothing is in flight)."""
        base = self.counter
        if self.beyond is not None and isinstance(self.flow, AdvancedWindow) and base < self.sent_max:
            # lines base+1..sent_max were in flight when the counter jumped: some may have run
            raise Stop(f"the printer's line counter jumped to N{self.beyond}, beyond the last line sent "
                       f"(N{self.sent_max}); lines N{base + 1}..N{self.sent_max} may or may not have run: "
                       f"check the print before you continue")
        while True:
            self.beyond = None
            self._write(frame(base, f"M110 N{base}"))
            if self._wait_for(lambda r: r.kind == "ok", self._hard_s()) and self.beyond is None:
                break
            self._timeout("no answer to M110")
        self.report.resyncs += 1
        self._note(f"line counter set to N{base}")

    # -- the end -----------------------------------------------------------------------------
    def _finish(self) -> None:
        """Wait until the printer executed everything: M400 (waits for the moves), then M105,
        whose ``ok T:`` comes after every earlier command's ok."""
        self.phase = Phase.FINISHING
        self._write(b"M400\n")
        while True:
            self._write(b"M105\n")
            if self._wait_for(_is_temperature_ok, self._hard_s() + self.allowance.for_command("M400")):
                break
            self._timeout("the end of the job is not confirmed (M400)")
        self.flow.settle(self.last)
        self._acked_to(self.last)

    def _report_progress(self) -> None:
        self._next_report = self.acked + self._report_every
        if self.progress is None:
            return
        done = self.acked - self.first + 1
        total = self.last - self.first + 1
        elapsed = self.clock() - self.t_start
        index = min(max(self.acked, 1), self.last) - 1
        eta = elapsed / done * (total - done) if done > 0 and elapsed > 0 else None
        self.progress(StreamStatus(self.state, done, total, int(self.job.layers[index]) if self.last else 0,
                                   self.job.layer_count, float(self.job.z_mm[index]) if self.last else 0.0,
                                   elapsed, eta, dict(self.temps)))

    # -- pause, cancel, emergency stop -------------------------------------------------------
    def _controls(self) -> None:
        control = self.control
        if control.stop_requested:
            self.emergency_stop()
        if control.cancel_requested:
            self.cancel("cancelled")
        if control.pause_requested:
            control.pause_requested = False
            self._pause()

    def _settle(self) -> None:
        """Finish every line already sent (resends included), then a barrier: nothing in flight."""
        self._stream_until(self.sent_max)
        self._barrier()

    def _pause(self) -> None:
        self.state = "pausing"
        self._settle()
        self._command("M400")
        self.position = None
        self._command("M114")
        saved = self.position
        mode = modal_state(self.job.commands[: self.next - 1])
        for command in ("G91", f"G1 Z{PARK_LIFT_MM:g} F600", "G90"):
            self._command(command)
        self.state = "paused"
        control = self.control
        while not (control.resume_requested or control.cancel_requested or control.stop_requested):
            self._report_progress()
            self._read(0.1)
        if not control.resume_requested:
            return
        control.resume_requested = False
        restore = ["G90"]
        if saved is not None:
            restore += [f"G1 X{saved['X']:.3f} Y{saved['Y']:.3f} F6000", f"G1 Z{saved['Z']:.3f} F600"]
        if mode.relative:
            restore.append("G91")
        if mode.feedrate_mm_min:
            restore.append(f"G1 F{mode.feedrate_mm_min:g}")
        for command in restore:
            self._command(command)
        self.state = "printing"
        self._progressed()

    def cancel(self, reason: str) -> None:
        """Stop sending, let the printer finish what it has, run the safe end sequence."""
        self.state = "cancelling"
        pending_code = self.job.commands[self.flow.pending[0] - 1].split()[0] if self.flow.pending else ""
        self._write(b"\n")  # ends a line an interrupt may have cut short; Marlin ignores empty lines
        if pending_code in ("M109", "M190") and self.report.capabilities.get("EMERGENCY_PARSER"):
            self._write(b"M108\n")  # break the heating wait now
        self.timeouts_in_row = 0
        self._settle()
        for command in END_SEQUENCE:
            self._command(command)
        raise Stop(f"job {reason}")

    def emergency_stop(self) -> None:
        """Send M112 at once (acted on as it arrives with EMERGENCY_PARSER) and end the job."""
        try:
            self.link.write(b"\nM112\n", self.timeout_s)
            end = self.clock() + 2.0
            while self.clock() < end:
                text = self.link.read_line(end - self.clock())
                if text is not None and "kill" in text.lower():
                    break
        except (LinkLost, LinkStalled):
            pass
        raise Stop("emergency stop: M112 sent, the printer is halted and must be reset")
