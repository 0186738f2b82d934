"""The record of one serial link's session, kept two ways (the job's whole session with its
printers is :class:`freeshell_fab.printers.SessionLog`, which takes this compact log per plate).

The *full* log (``send --log FILE``) is every line sent (``>``) and received (``<``) and every
note of the streamer (``#``), with the link-clock time in seconds, written as it happens (line
buffered: a killed or hung session still leaves it on disk). If the file system refuses a write
(a full disk), the full log is removed and :attr:`LinkLog.full_error` says so: the print goes on. The *compact* log is what a job
folder keeps as ``printer.log``: a summary of the session, every error, resend request, probe,
timeout and resynchronisation with the lines around it, and the last :data:`TAIL_LINES` lines
— kilobytes where the full log of a print is tens of megabytes.

Example
-------
>>> log = LinkLog()
>>> log.sent(0.0, "N1 G28*18"); log.received(0.1, "Error:checksum mismatch, Last Line: 0")
>>> log.events[0].lines[-1]
'       0.100 < Error:checksum mismatch, Last Line: 0'
"""

from __future__ import annotations

import os
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

from freeshell_fab.fileio import open_live_text, os_reason, write_text_atomic

TAIL_LINES = 3000   # lines at the end of the session kept in the compact log
CONTEXT_LINES = 6   # lines kept before and after each event
MAX_EVENTS = 3000   # events kept with their context (the count of the rest is given)
_EVENT_STARTS = ("error", "resend", "rs ", "!!", "start")


@dataclass
class Event:
    """One error, resend request or streamer note, with the lines around it."""

    lines: list[str] = field(default_factory=list)
    after: int = CONTEXT_LINES  # lines still to add after the last event line


class LinkLog:
    """Collects a session; ``full_path`` (optional) receives the full log as it happens."""

    def __init__(self, full_path: str | os.PathLike | None = None) -> None:
        self.tail: deque[str] = deque(maxlen=TAIL_LINES)
        self.events: list[Event] = []
        self.events_dropped = 0
        self.lines = 0
        self._open: Event | None = None
        self._full_path = full_path
        self._full = open_live_text(full_path) if full_path is not None else None
        #: why the full log stopped, when the file system refused a write (the session goes on)
        self.full_error: str | None = None

    def sent(self, t: float, text: str) -> None:
        """A line the host wrote (without its newline)."""
        self._add(f"{t:12.3f} > {text}", event=False)

    def received(self, t: float, text: str) -> None:
        """A line the printer sent; errors, resend requests and ``start`` become events."""
        self._add(f"{t:12.3f} < {text}", event=text.strip().lower().startswith(_EVENT_STARTS))

    def note(self, t: float, text: str) -> None:
        """A decision of the streamer (probe, timeout, resynchronisation, stop): always an event."""
        self._add(f"{t:12.3f} # {text}", event=True)

    def _add(self, line: str, event: bool) -> None:
        self.lines += 1
        if self._full is not None:
            try:
                self._full.write(line + "\n")
            except OSError as error:  # a full disk must not stop the print: drop the log, say so
                self._drop_full(error)
        current = self._open
        if event:
            if current is None:
                if len(self.events) >= MAX_EVENTS:
                    self.events_dropped += 1
                else:
                    current = Event(list(self.tail)[-CONTEXT_LINES:])
                    self.events.append(current)
            if current is not None:
                current.after = CONTEXT_LINES
        if current is not None:
            current.lines.append(line)
            if not event:
                current.after -= 1
            self._open = current if current.after > 0 else None
        self.tail.append(line)

    def _drop_full(self, error: OSError) -> None:
        """Stop the full log and remove its half: a final name holds only a whole log."""
        self.full_error = (f"{self._full_path}: {os_reason(error)}; the session log stopped at line "
                           f"{self.lines} and was removed (the print went on)")
        try:
            self._full.close()
        except OSError:
            pass
        self._full = None
        Path(self._full_path).unlink(missing_ok=True)

    def close(self) -> None:
        """Close the full log file (the compact record stays in memory)."""
        if self._full is not None:
            try:
                self._full.close()
            except OSError as error:  # the last buffered lines did not fit
                self._drop_full(error)
            self._full = None

    def compact(self, summary: list[str]) -> str:
        """The compact log: ``summary`` lines, the events with their context, the tail."""
        out = [f"# {line}" for line in summary]
        dropped = f" (and {self.events_dropped} more not kept)" if self.events_dropped else ""
        out.append(f"# --- {len(self.events)} errors, resend requests and streamer notes, each with the "
                   f"lines around it{dropped} ---")
        for event in self.events:
            out += event.lines
            out.append("#")
        shown = len(self.tail)
        out.append(f"# --- the last {shown} of {self.lines} lines ---")
        out += self.tail
        return "\n".join(out) + "\n"

    def write_compact(self, path: str | os.PathLike, summary: list[str]) -> None:
        """Write :meth:`compact` atomically to ``path``."""
        write_text_atomic(path, self.compact(summary))
