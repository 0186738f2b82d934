"""Stream a G-code job to a Marlin printer — never losing or repeating a line, never waiting
without a deadline — and say exactly where a stopped job can resume.

The pieces: :mod:`~freeshell_fab.printer.framing` numbers and frames the commands,
:mod:`~freeshell_fab.printer.link` moves bytes, :mod:`~freeshell_fab.printer.replies` classifies
what the printer says, :mod:`~freeshell_fab.printer.window` decides when the next line may go,
:mod:`~freeshell_fab.printer.resend` judges resend requests, :mod:`~freeshell_fab.printer.watchdog`
sets the deadlines, :mod:`~freeshell_fab.printer.protocol` is the state machine and
:mod:`~freeshell_fab.printer.linklog` keeps the record. This module is the entry point.

Error classes: *resend-pending* (line-number and checksum errors: a resend request follows and
is honoured), *recoverable* warnings (out-of-range move, unknown command, cold extrusion: counted,
the job goes on) and *fatal* (halted, stopped, thermal errors, unknown ``Error:``; an unexpected
``start``; a lost connection; too many consecutive timeouts; a resend loop that survives
resynchronisation): the job stops with a PrinterError naming the file line it stopped at and
the ``--resume-from-line`` that continues it.

Example
-------
>>> report = stream_gcode("plate.gcode", port="mock://?advanced_ok=1")
>>> report.completed, report.lines_acked == report.lines_total
(True, True)
"""

from __future__ import annotations

import os
from typing import Callable, Iterable

from freeshell_fab.errors import DestinationError, PrinterError, PrintStopped
from freeshell_fab.printer.control import StreamControl
from freeshell_fab.printer.framing import GcodeJob, load_job
from freeshell_fab.printer.link import Link, LinkLost
from freeshell_fab.printer.linklog import LinkLog
from freeshell_fab.printer.protocol import Phase, Session, Stop
from freeshell_fab.printer.report import StreamReport, StreamStatus

__all__ = ["StreamControl", "StreamReport", "StreamStatus", "stream_gcode"]


def stream_gcode(lines_or_path: str | os.PathLike | Iterable[str], port: str = "mock://",
                 baud: int | None = None, *, resume_from_line: int | None = None,
                 progress: Callable[[StreamStatus], None] | None = None, log_path: str | os.PathLike | None = None,
                 window: int | None = None, control: StreamControl | None = None,
                 timeout_s: float = 10.0, compact_log_path: str | os.PathLike | None = None,
                 on_compact_log: Callable[[str], None] | None = None) -> StreamReport:
    """Send a G-code file (path or lines) to the printer at ``port`` and wait until every line is
    acknowledged.

    ``port``: any pyserial URL or device path (``mock://?...`` is the simulated Marlin);
    ``baud``: 115200 or 250000 for real ports; ``resume_from_line``: the 1-based FILE line to
    start at (commands before it are skipped, its heater targets and modes are restored first);
    ``progress``: called with a :class:`StreamStatus`; ``log_path``: the full session log
    (every sent and received line with the printer-clock time in s), written as it happens;
    ``compact_log_path``: the compact session log (summary, every error and resend with the
    lines around it, the last lines), written atomically at the end, failed or not;
    ``on_compact_log``: called with the same compact log's text at the end instead (in memory,
    so a full disk stops no print);
    ``window``: None = several lines in flight when the firmware reports ADVANCED_OK buffer
    counts, 1 = ping-pong, k = at most k in flight; ``control``: pause/resume/cancel/emergency
    stop; ``timeout_s``: seconds without an answer, on top of what the commands in flight may
    take (heating, homing, moves), before a wait counts as a timeout (5 in a row stop the job).

    Returns a :class:`StreamReport` with ``completed=True``. Raises
    :class:`~freeshell_fab.errors.PrintStopped` (exit 1) with the file line the job stopped at
    (``.line``) and the ``--resume-from-line`` that continues it, its StreamReport as ``.report``;
    PrinterError when the port does not open; SliceError for an unreadable or invalid G-code file.
    Ctrl-C (KeyboardInterrupt) cancels like ``control.cancel()``; a second one sends M112."""
    job = lines_or_path if isinstance(lines_or_path, GcodeJob) else load_job(lines_or_path)
    first = 1
    if resume_from_line is not None:
        if resume_from_line < 1:
            raise DestinationError(f"--resume-from-line {resume_from_line}: line numbers start at 1")
        first = job.index_of_file_line(resume_from_line) + 1
        if first > len(job):
            raise DestinationError(f"--resume-from-line {resume_from_line}: {job.source} has no command at or after that line")
    report = StreamReport(port=port, lines_total=len(job) - first + 1)
    wants_compact = compact_log_path is not None or on_compact_log is not None
    log = LinkLog(log_path) if log_path is not None or wants_compact else None
    failure: PrinterError | DestinationError | None = None
    session = None
    try:
        try:
            link = Link(port, baud, log)
        except (PrinterError, DestinationError) as error:  # the compact log names why the port did not open
            failure = error
            raise
        try:
            session = Session(job, link, first, window, timeout_s, report, control, progress, log)
            try:
                try:
                    session.run()
                except KeyboardInterrupt:
                    try:
                        session.cancel("interrupted (Ctrl-C)")
                    except KeyboardInterrupt:
                        session.emergency_stop()
            except Stop as stop:
                failure = _failure(stop.reason, session, job, report)
            except LinkLost as lost:
                reason = f"the connection to {port} was lost ({lost})"
                if session.sent_max > session.acked:  # their oks may have been on the wire
                    reason += (f"; lines N{session.acked + 1}..N{session.sent_max} had been sent and may have run: "
                               f"check the print")
                failure = _failure(reason, session, job, report)
            report.seconds = link.clock() - session.t_start
            report.temperatures = session.temps
            report.lines_acked = session.acked - first + 1
            report.lines_sent = session.sent_max - first + 1
            report.completed = failure is None
        finally:
            link.close()
    finally:
        if log is not None:
            log.close()
            if log.full_error is not None:
                report.warnings.append(log.full_error)
            if compact_log_path is not None:
                log.write_compact(compact_log_path, _summary(report, baud, session, failure))
            if on_compact_log is not None:
                on_compact_log(log.compact(_summary(report, baud, session, failure)))
    if failure is not None:
        raise failure
    return report


def _failure(reason: str, session: Session, job: GcodeJob, report: StreamReport) -> PrintStopped:
    if session.log is not None:
        session.log.note(session.link.elapsed(), f"stop while {session.phase.value}: {reason}")
    session.phase = Phase.STOPPED
    resume = session.acked + 1  # the first command not acknowledged
    if resume > len(job):
        return PrintStopped(f"{reason}; every line had been acknowledged", report=report)
    line = int(job.file_lines[resume - 1])
    report.stopped_at_line = line
    report.resume_hint = f"--resume-from-line {line}"
    return PrintStopped(f"{reason} at line {line} of {job.source} (N{resume}); continue with --resume-from-line {line}",
                        line=line, report=report)


def _summary(report: StreamReport, baud: int | None, session: Session | None,
             failure: PrinterError | DestinationError | None) -> list[str]:
    """The head of the compact log: who, what, how it went."""
    if session is None:
        return [f"printer session on {report.port} at {baud or 115200} baud: {failure}"]
    outcome = "completed" if failure is None else f"stopped: {failure}"
    return [
        f"printer session on {report.port} at {baud or 115200} baud: {outcome}",
        f"firmware {report.firmware or 'unknown'}, {report.flow_control}, ok after Resend: {report.resend_sends_ok}",
        f"lines: {report.lines_total} to send, {report.lines_sent} sent, {report.lines_acked} acknowledged "
        f"in {report.seconds:.1f} s (printer clock)",
        f"resends {report.resends}, probes {report.probes}, timeouts {report.timeouts}, resyncs {report.resyncs}, "
        f"errors {report.errors}, unknown commands {report.unknown_commands}, warnings {len(report.warnings)}",
        f"temperatures {report.temperatures}",
    ]
