"""Stream a G-code job to a Marlin printer: handshake, send, recover, finish — never losing or
repeating a line.

The pieces: :mod:`~freeshell_fab.printer.framing` numbers and frames the commands,
:mod:`~freeshell_fab.printer.link` moves bytes, :mod:`~freeshell_fab.printer.replies` classifies
what the printer says, :mod:`~freeshell_fab.printer.window` decides when the next line may go,
:mod:`~freeshell_fab.printer.resend` judges resend requests. This module is the state machine.

Correctness rests on the printer's own line counter: Marlin runs a numbered line only if it is
``last + 1``, and every resend repeats the exact bytes first sent, so no line can run twice and a
gap is always reported. When a reply is overdue the streamer sends a *probe* — a numbered line
with a deliberately wrong line number, which Marlin never executes — and the printer's answer
(``Last Line: L`` / ``Resend: L+1``) says exactly where it is. At the handshake two probes also
tell whether the firmware sends ``ok`` after ``Resend:`` (Marlin 1.1) or not (2.0.x).

Error classes: *resend-pending* (line-number and checksum errors: a resend request follows and
is honoured), *recoverable* warnings (out-of-range move, unknown command, cold extrusion: counted,
the job goes on) and *fatal* (halted, stopped, thermal errors, unknown ``Error:``; an unexpected
``start``; a lost connection; too many consecutive timeouts): the job stops with a PrinterError
naming the file line it stopped at and the ``--resume-from-line`` that continues it.

Example
-------
>>> report = stream_gcode("plate.gcode", port="mock://?advanced_ok=1")
>>> report.completed, report.lines_acked == report.lines_total
(True, True)
"""

from __future__ import annotations

import os
import threading
from collections import deque
from contextlib import ExitStack
from dataclasses import dataclass, field
from typing import Callable, Iterable, Iterator

from pydantic import BaseModel

from freeshell_fab.errors import PrinterError
from freeshell_fab.fileio import atomic_output
from freeshell_fab.printer.framing import GcodeJob, frame, load_job
from freeshell_fab.printer.link import Link, LinkLost
from freeshell_fab.printer.replies import OK, Reply, parse_reply
from freeshell_fab.printer.resend import ResendTracker
from freeshell_fab.printer.state import modal_state, resume_prelude
from freeshell_fab.printer.window import AdvancedWindow, PingPong

# Extra seconds a command may take before its ok is overdue (a printer without busy: messages).
LONG_COMMANDS_S = {"G28": 240.0, "G29": 900.0, "M109": 900.0, "M190": 900.0, "M400": 300.0, "M303": 1800.0}
END_SEQUENCE = ("M104 S0", "M140 S0", "M107", "G91", "G1 Z5 F600", "G90", "M84")
PARK_LIFT_MM = 5.0
# Replies that show the printer is working on what we sent. Auto-reported temperatures, "wait"
# and noise do not: they must not keep a lost command's deadline from expiring.
_ANSWERS = frozenset({"ok", "resend", "error", "busy", "position", "firmware", "cap"})


class StreamReport(BaseModel):
    """What happened on the link (times in the printer's clock: simulated for ``mock://``)."""

    port: str
    lines_total: int
    lines_sent: int = 0
    lines_acked: int = 0
    resends: int = 0
    timeouts: int = 0
    errors: int = 0
    warnings: list[str] = []
    seconds: float = 0.0
    completed: bool = False
    stopped_at_line: int | None = None
    resume_hint: str | None = None
    firmware: str | None = None
    capabilities: dict[str, bool] = {}
    flow_control: str = "ping-pong"
    resend_sends_ok: bool | None = None
    temperatures: dict[str, tuple[float, float | None]] = {}


@dataclass
class StreamStatus:
    """Progress of a running job, passed to the ``progress`` callback."""

    state: str
    lines_done: int
    lines_total: int
    layer: int
    layers: int
    z_mm: float
    elapsed_s: float
    eta_s: float | None
    temperatures: dict = field(default_factory=dict)

    @property
    def percent(self) -> float:
        """Lines done as a percentage of the job (0..100)."""
        return 100.0 * self.lines_done / self.lines_total if self.lines_total else 100.0


class StreamControl:
    """Thread-safe requests to a running job: ``pause()``, ``resume()``, ``cancel()``,
    ``emergency_stop()``. A progress callback or another thread may call them."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.pause_requested = self.resume_requested = False
        self.cancel_requested = self.stop_requested = False

    @property
    def pending(self) -> bool:
        """Is any request waiting for the streamer?"""
        return self.pause_requested or self.cancel_requested or self.stop_requested

    def pause(self) -> None:
        """Finish the lines in flight, save the position (M400, M114) and park the head 5 mm up."""
        with self._lock:
            self.pause_requested, self.resume_requested = True, False

    def resume(self) -> None:
        """Return to the saved position and modes, then go on with the job."""
        with self._lock:
            self.resume_requested = True

    def cancel(self) -> None:
        """Stop sending, let the printer finish what it has, run the safe end sequence."""
        with self._lock:
            self.cancel_requested = True

    def emergency_stop(self) -> None:
        """Send M112 at once: the printer halts and must be reset."""
        with self._lock:
            self.stop_requested = True


class _Stop(Exception):
    """Internal: the job ends; ``reason`` completes the PrinterError message."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class _Session:
    def __init__(self, job: GcodeJob, link: Link, first: int, window: int | None, timeout_s: float,
                 control: StreamControl | None, progress: Callable[[StreamStatus], None] | None,
                 report: StreamReport) -> None:
        self.job, self.link, self.clock = job, link, link.clock
        self.first, self.last = first, len(job)
        self.window, self.timeout_s = window, timeout_s
        self.control, self.progress, self.report = control, progress, report
        self.framed: dict[int, bytes] = {}
        self.flow: PingPong = PingPong()
        self.tracker = ResendTracker()
        self.backlog: deque[str] = deque()
        self.next = first
        self.sent_max = self.acked = self.confirmed = first - 1
        self.advanced = False
        self.resend_ok = False
        self.after_resend = self.line_number_error = False
        self.probe_outstanding = self.poll_outstanding = self.command_outstanding = False
        self.cancelling = False
        self.timeouts_in_row = 0
        self.max_timeouts = 5
        self.poll_s: float | None = None
        self.next_poll = 0.0
        self.position: dict | None = None
        self.temps: dict = {}
        self.last_activity = self.clock()
        self.last_progress = self.clock()  # a line acknowledged, or the printer busy with one
        self.t_start = self.clock()
        self.state = "connecting"
        self._report_every = max(1, (self.last - first + 1) // 500)
        self._next_report = first

    # -- reading and handling replies --------------------------------------------------------
    def _read_into_backlog(self) -> None:
        text = self.link.readline()
        if text is not None:
            self.backlog.append(text)
            if parse_reply(text).kind in _ANSWERS:
                self.last_activity = self.clock()
        # checked after chatter too (temperature reports must not keep a blocked write alive),
        # with the allowance of the command the printer is busy with (a heating M109 reports T:)
        if self.clock() - self.last_activity > self._deadline_s() * self.max_timeouts:
            raise _Stop("the printer stopped taking data")

    def _step(self) -> None:
        """Handle one reply, or notice that one is overdue."""
        stalled_s = self.clock() - self.last_progress
        if stalled_s > 2 * self.max_timeouts * self._deadline_s():
            # replies keep coming (so no timeout fires) but no line gets through: stop, never hang
            raise _Stop(f"no line was acknowledged for {stalled_s:.0f} s although the printer keeps answering")
        text = self.backlog.popleft() if self.backlog else self.link.readline()
        if text is not None:
            self._handle(text)
        # Checked after every line, not only after a silent read: auto-reported temperatures
        # (every 10 ms on a fast pty) must not keep an overdue reply from timing out.
        waiting = self.flow.in_flight or self.probe_outstanding or self.poll_outstanding or self.command_outstanding
        if waiting and self.clock() - self.last_activity > self._deadline_s():
            self._on_timeout()

    def _deadline_s(self) -> float:
        if not self.flow.pending:
            return self.timeout_s
        command = self.job.commands[self.flow.pending[0] - 1]
        code = command.split(None, 1)[0].upper()
        extra = LONG_COMMANDS_S.get(code, 0.0)
        if code == "G4":
            words = dict((w[0], w[1:]) for w in command.split()[1:] if len(w) > 1)
            try:
                extra = float(words.get("S", 0)) + float(words.get("P", 0)) / 1000.0
            except ValueError:
                extra = 0.0
        return self.timeout_s + extra

    def _handle(self, text: str) -> None:
        after_resend, self.after_resend = self.after_resend, False
        reply = OK if text == "ok" else parse_reply(text)
        kind = reply.kind
        if kind in _ANSWERS:
            # Auto-reported temperatures and noise say nothing about the command we wait for.
            self.last_activity = self.clock()
        if kind == "ok":
            if reply.temperatures:
                self.temps.update(reply.temperatures)
                if self.poll_outstanding and reply.buffer_free is None:
                    self.poll_outstanding = False
                    return
            elif after_resend and self.resend_ok and not self.advanced:
                return  # Marlin 1.1's ok after "Resend:" acknowledges nothing
            if self.command_outstanding:
                self.command_outstanding = False
                return
            if reply.line is not None:
                self.confirmed = max(self.confirmed, reply.line)
            n = self.flow.ok(reply, after_resend and self.resend_ok)
            if n is not None and n > self.acked:
                self.acked = n
                self.last_progress = self.clock()
            self.timeouts_in_row = 0
        elif kind == "resend":
            self._on_resend(reply.resend)
            self.after_resend = True
        elif kind == "error":
            self.report.errors += 1
            if reply.error_class == "resend":
                if self.probe_outstanding:
                    self.report.errors -= 1  # the probe's own error was asked for
                self.line_number_error = "line number" in text.lower() and "no line number" not in text.lower()
            elif reply.error_class == "warning":
                if len(self.report.warnings) < 20:
                    self.report.warnings.append(text)
            else:
                raise _Stop(f"the printer reported {text!r}")
        elif kind == "busy":
            self.last_progress = self.clock()
        elif kind == "start":
            raise _Stop("the printer reset itself (it printed 'start') and lost its queue and position")
        elif kind == "wait":
            if self.flow.in_flight and not self.probe_outstanding:
                self._probe()  # idle with an empty queue while we wait: an ok or a line was lost
        elif kind == "temperature":
            self.temps.update(reply.temperatures)
        elif kind == "position":
            self.position = reply.position

    def _on_resend(self, n: int) -> None:
        line_error, self.line_number_error = self.line_number_error, False
        self.timeouts_in_row = 0
        if n - 1 > self.confirmed:
            self.confirmed = n - 1
        if self.probe_outstanding:
            # The answer to a probe: everything before n arrived, stop waiting for lost oks.
            self.probe_outstanding = False
            self.flow.clear_before(n)
            self.acked = max(self.acked, min(n - 1, self.sent_max))
        if n > self.sent_max + 1:
            raise _Stop(f"the printer asked for line N{n}, which was never sent (last sent: N{self.sent_max})")
        if self.cancelling:
            self.flow.discard_from(n)
            return
        if self.tracker.request(n, self.next - 1 if n <= self.next else self.sent_max, line_error):
            if n < self.next:
                self.report.resends += 1
            self.flow.discard_from(n)
            self.next = n
            self.acked = min(self.acked, n - 1)

    def _on_timeout(self) -> None:
        self.report.timeouts += 1
        self.timeouts_in_row += 1
        if self.timeouts_in_row > self.max_timeouts:
            raise _Stop(f"the printer stopped answering ({self.max_timeouts} timeouts of {self.timeout_s:g} s)")
        self.last_activity = self.clock()
        if self.command_outstanding:
            self.command_outstanding = False
            self.report.warnings.append("a control command got no answer")
            return
        self.poll_outstanding = False
        self._probe()

    # -- writing -----------------------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        self.link.write(data, self._read_into_backlog)

    def _probe(self) -> None:
        """A numbered line Marlin refuses, whose answer tells the printer's line counter.

        Its number is two past the last line sent (the printer can only be waiting for one past
        at most) and its checksum is right, so no single corrupted byte can make it acceptable:
        the number check comes first, and a byte that fixed the number would break the checksum.
        A wrong checksum instead would be "repaired" by a one-bit error. It is an M105 anyway."""
        self._write(frame(self.sent_max + 2, "M105"))
        self.probe_outstanding = True
        self.tracker.probe_sent()

    def _send_next(self) -> None:
        n = self.next
        data = self.framed.get(n)
        if data is None:
            data = self.framed[n] = frame(n, self.job.commands[n - 1])
        self._write(data)
        self.flow.sent(n)
        self.next = n + 1
        if n > self.sent_max:
            self.sent_max = n
            self.framed.pop(n - self.tracker.history, None)

    def _command(self, text: str) -> None:
        """Send one unnumbered control command (nothing else in flight) and wait for its ok."""
        self._write(text.encode("ascii") + b"\n")
        self.command_outstanding = True
        self.last_activity = self.clock()
        while self.command_outstanding:
            self._step()

    # -- phases ------------------------------------------------------------------------------
    def handshake(self) -> None:
        """Wait for ``start`` (or nothing), set the line counter with M110, learn the firmware."""
        link = self.link
        end = self.clock() + 3.0
        saw_start = False
        while self.clock() < end:
            text = link.readline()
            if text is None:
                if saw_start:
                    break
                continue
            saw_start = saw_start or text.strip() == "start"
        base = self.first - 1
        silent_tries = 0
        for _ in range(8):
            self._write(frame(base, f"M110 N{base}"))
            replies = self._collect_until_ok()
            if replies is None:
                silent_tries += 1
                if silent_tries >= 2:
                    raise _Stop(f"no answer from the printer (no 'start', no ok to M110 within {self.timeout_s:g} s, twice)")
                continue
            if any(r.kind in ("resend", "error") for r in replies):
                self._collect_quiet()
                continue
            self.advanced = replies[-1].buffer_free is not None
            styles = [self._calibrate() for _ in range(2)]
            if all(s is not None and s[0] for s in styles):
                self.resend_ok = any(s[1] for s in styles)
                break
        else:
            raise _Stop("the printer does not take the line number (M110) after 8 tries")
        self.report.resend_sends_ok = self.resend_ok
        replies = self._command_replies("M115")
        for r in replies:
            if r.kind == "firmware":
                self.report.firmware = r.text.split("FIRMWARE_NAME:", 1)[1].split(" SOURCE_CODE_URL")[0].strip()
            elif r.kind == "cap":
                name, _, value = r.text[4:].partition(":")
                self.report.capabilities[name] = value.strip() == "1"
        caps = self.report.capabilities
        if caps.get("AUTOREPORT_TEMP"):
            self._command_replies("M155 S2")
        else:
            self.poll_s = 5.0
            self.next_poll = self.clock()
        if self.advanced and (self.window is None or self.window > 1):
            self.flow = AdvancedWindow(self.window)
            self.report.flow_control = f"windowed ({self.window or 'printer buffer'})"
        self.tracker.reset(self.first)
        for command in resume_prelude(modal_state(self.job.commands[: self.first - 1])) if self.first > 1 else ():
            self._command(command)

    def _answers(self) -> Iterator[tuple[str, Reply]]:
        """Replies as they arrive, until ``timeout_s`` pass without an answer: chatter
        (temperature reports, wait) is no answer, so the deadline runs on through it."""
        last = self.clock()
        while True:
            text = self.link.readline()
            reply = None if text is None else parse_reply(text)
            if reply is not None and reply.kind in _ANSWERS:
                last = self.clock()
            elif self.clock() - last > self.timeout_s:
                return
            if reply is not None:
                yield text, reply

    def _collect_until_ok(self) -> list[Reply] | None:
        """Replies up to and including the next ok, or None after ``timeout_s`` of silence."""
        replies = []
        for text, reply in self._answers():
            if reply.kind == "start":
                continue
            if reply.kind == "error" and reply.error_class == "fatal":
                raise _Stop(f"the printer reported {text!r}")
            replies.append(reply)
            if reply.kind == "ok":
                return replies
        return None

    def _collect_quiet(self, quiet_s: float = 1.0) -> None:
        last = self.clock()
        while self.clock() - last < quiet_s:
            text = self.link.readline()
            if text is not None and parse_reply(text).kind in _ANSWERS:
                last = self.clock()

    def _calibrate(self) -> tuple[bool, bool] | None:
        """Probe once, then (after the answer: Marlin drops what waits behind a bad line) M105:
        returns (the counter is right, an ok follows Resend), or None if the answer was unclear."""
        self._write(frame(self.first + 1, "M105"))  # refused by the number check, see _probe
        resend, oks = None, 0
        for _, reply in self._answers():
            if reply.kind == "resend" and resend is None:
                resend = reply.resend
                self._write(b"M105\n")
            elif reply.kind == "ok" and reply.temperatures:
                self.temps.update(reply.temperatures)
                return None if resend is None else (resend == self.first, oks > 0)
            elif reply.kind == "ok" and resend is not None:
                oks += 1
        return None

    def _command_replies(self, text: str) -> list[Reply]:
        self._write(text.encode("ascii") + b"\n")
        return self._collect_until_ok() or []

    def run(self) -> None:
        """The whole job: handshake, stream every line, confirm the end."""
        self.handshake()
        self.state = "printing"
        self.t_start = self.clock()
        self._report_progress()
        control = self.control
        while True:
            if control is not None and control.pending:
                self._controls()
            if (self.poll_s is not None and not self.flow.in_flight and not self.poll_outstanding
                    and self.clock() >= self.next_poll):
                # Polled only with nothing in flight, so its "ok T:" comes before any line's ok.
                self._write(b"M105\n")
                self.poll_outstanding = True
                self.next_poll = self.clock() + self.poll_s
            if self.next <= self.last and self.flow.can_send(self.next - 1):
                self._send_next()
                continue
            if self.next > self.last and not self.flow.in_flight and not self.probe_outstanding:
                if self.confirmed >= self.last:
                    break
                self._probe()  # final check: did the printer really get the last line?
                continue
            self._step()
            if self.acked >= self._next_report and self.progress is not None:
                self._report_progress()
        self._finish_sync()
        self.acked = self.last
        self.state = "done"
        self._report_progress()

    def _finish_sync(self) -> None:
        """Wait until the printer executed everything: M400 (waits for the moves) then M105, whose
        ``ok T:`` cannot be mistaken for a line's ok, comes after every earlier command's ok."""
        self._write(b"M400\nM105\n")
        self.poll_outstanding = True
        self.last_activity = self.clock()
        while self.poll_outstanding:
            text = self.backlog.popleft() if self.backlog else self.link.readline()
            if text is not None:
                self._handle(text)
            elif self.clock() - self.last_activity > self.timeout_s + LONG_COMMANDS_S["M400"]:
                raise _Stop("the printer did not confirm the end of the job (M400)")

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

    def _drain(self) -> None:
        """Finish every line already sent (resends included) without sending new ones."""
        limit = self.sent_max
        while True:
            if self.next <= limit and self.flow.can_send(self.next - 1):
                self._send_next()
            elif not self.flow.in_flight and not self.probe_outstanding and self.next > limit:
                return
            else:
                self._step()

    def _controls(self) -> None:
        control = self.control
        if control.stop_requested:
            self.emergency_stop()
        if control.cancel_requested:
            self.cancel("cancelled")
        if control.pause_requested:
            control.pause_requested = False
            self._pause()

    def _pause(self) -> None:
        self.state = "pausing"
        self._drain()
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
            self._step()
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
        self.last_activity = self.clock()

    def cancel(self, reason: str) -> None:
        """Stop sending, let the printer finish what it has, run the safe end sequence."""
        self.state = "cancelling"
        self.cancelling = True
        pending_code = self.job.commands[self.flow.pending[0] - 1].split()[0] if self.flow.pending else ""
        self._write(b"\n")  # ends a line an interrupt may have cut short; Marlin ignores empty lines
        if pending_code in ("M109", "M190") and self.report.capabilities.get("EMERGENCY_PARSER"):
            self._write(b"M108\n")  # break the heating wait now
        self.timeouts_in_row = 0
        while self.flow.in_flight or self.probe_outstanding:
            self._step()
        for command in END_SEQUENCE:
            self._command(command)
        raise _Stop(f"job {reason}")

    def emergency_stop(self) -> None:
        """Send M112 at once (acted on as it arrives with EMERGENCY_PARSER) and end the job."""
        try:
            self._write(b"\nM112\n")
            end = self.clock() + 2.0
            while self.clock() < end:
                text = self.link.readline()
                if text is not None and "kill" in text.lower():
                    break
        except LinkLost:
            pass
        raise _Stop("emergency stop: M112 sent, the printer is halted and must be reset")


def stream_gcode(lines_or_path: str | os.PathLike | Iterable[str], port: str = "mock://",
                 baud: int | None = None, *, resume_from_line: int | None = None,
                 progress: Callable[[StreamStatus], None] | None = None, log_path: str | os.PathLike | None = None,
                 window: int | None = None, control: StreamControl | None = None,
                 timeout_s: float = 10.0) -> StreamReport:
    """Send a G-code file (path or lines) to the printer at ``port`` and wait until every line is
    acknowledged.

    ``port``: any pyserial URL or device path (``mock://?...`` is the simulated Marlin);
    ``baud``: 115200 or 250000 for real ports; ``resume_from_line``: the 1-based FILE line to
    start at (commands before it are skipped, its heater targets and modes are restored first);
    ``progress``: called with a :class:`StreamStatus`; ``log_path``: the session log (every sent
    and received line with the printer-clock time in s), written atomically even when the job
    fails; ``window``: None = several lines in flight when the firmware reports ADVANCED_OK
    buffer counts, 1 = ping-pong, k = at most k in flight; ``control``: pause/resume/cancel/
    emergency stop; ``timeout_s``: seconds of silence before a reply is overdue.

    Returns a :class:`StreamReport` with ``completed=True``. Raises PrinterError (exit 1) with
    the file line the job stopped at and the ``--resume-from-line`` that continues it (the error
    carries the report as ``.report``); SliceError for an unreadable or invalid G-code file.
    Ctrl-C (KeyboardInterrupt) cancels like ``control.cancel()``; a second one sends M112."""
    job = lines_or_path if isinstance(lines_or_path, GcodeJob) else load_job(lines_or_path)
    first = 1
    if resume_from_line is not None:
        if resume_from_line < 1:
            raise PrinterError(f"--resume-from-line {resume_from_line}: line numbers start at 1")
        first = job.index_of_file_line(resume_from_line) + 1
        if first > len(job):
            raise PrinterError(f"--resume-from-line {resume_from_line}: {job.source} has no command at or after that line")
    report = StreamReport(port=port, lines_total=len(job) - first + 1)
    failure: PrinterError | None = None
    with ExitStack() as stack:
        log = stack.enter_context(atomic_output(log_path)) if log_path is not None else None
        link = Link(port, baud, log)
        stack.callback(link.close)
        session = _Session(job, link, first, window, timeout_s, control, progress, report)
        try:
            try:
                session.run()
            except KeyboardInterrupt:
                try:
                    session.cancel("interrupted (Ctrl-C)")
                except KeyboardInterrupt:
                    session.emergency_stop()
        except _Stop as stop:
            failure = _failure(stop.reason, session, job, report)
        except LinkLost as lost:
            failure = _failure(f"the connection to {port} was lost ({lost})", session, job, report)
        except PrinterError as error:
            failure = _failure(str(error), session, job, report)
        report.seconds = link.clock() - session.t_start
        report.temperatures = session.temps
        report.lines_acked = session.acked - first + 1
        report.lines_sent = session.sent_max - first + 1
        if failure is None:
            report.completed = True
    if failure is not None:
        raise failure
    return report


def _failure(reason: str, session: _Session, job: GcodeJob, report: StreamReport) -> PrinterError:
    resume = session.acked + 1  # the first command not acknowledged
    if resume > len(job):
        error = PrinterError(f"{reason}; every line had been acknowledged")
    else:
        line = int(job.file_lines[resume - 1])
        report.stopped_at_line = line
        report.resume_hint = f"--resume-from-line {line}"
        error = PrinterError(f"{reason} at line {line} of {job.source} (N{resume}); "
                             f"continue with --resume-from-line {line}")
    error.report = report
    return error
