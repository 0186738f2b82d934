"""Classify what a Marlin printer says: one :class:`Reply` per received line.

Kinds: ``ok`` (with ADVANCED_OK counts or a temperature report), ``resend`` (every form:
``Resend: 12``, ``Resend:12``, ``rs 12``, ``rs N12``), ``error`` with a class — ``resend``
(line-number and checksum errors: a resend request follows), ``fatal`` (halted, stopped, thermal
errors and unknown errors), ``warning`` (the printer went on: out-of-range move, unknown command,
cold extrusion) — and ``busy``, ``wait``, ``start``, ``temperature``, ``firmware``, ``cap``,
``position`` and ``other`` (echo lines, noise).

Example
-------
>>> parse_reply("ok N12 P15 B3")
Reply(kind='ok', text='ok N12 P15 B3', line=12, planner_free=15, buffer_free=3, resend=None, ...)
>>> parse_reply("Error:checksum mismatch, Last Line: 11").error_class
'resend'
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

_RESEND = re.compile(r"^(?:resend|rs)\b[:\s]*N?:?\s*(\d+)", re.IGNORECASE)
_ADVANCED = re.compile(r"\bN(-?\d+)\s+P(\d+)\s+B(\d+)")
_TEMP = re.compile(r"\b(T\d?|B|C|P):\s*(-?\d+\.?\d*)(?:\s*/\s*(-?\d+\.?\d*))?")
_POSITION = re.compile(r"^X:(-?\d+\.?\d*)\s+Y:(-?\d+\.?\d*)\s+Z:(-?\d+\.?\d*)\s+E:(-?\d+\.?\d*)")
_LAST_LINE = re.compile(r"Last Line:\s*(-?\d+)", re.IGNORECASE)
_RESEND_ERRORS = ("line number", "checksum", "no line number", "format error", "expected line")
_FATAL_ERRORS = ("halted", "kill", "stopped", "thermal", "maxtemp", "mintemp", "heating failed",
                 "runaway", "temp sensor")
_WARNINGS = ("move out of range", "unknown command", "cold extrusion", "invalid extruder",
             "too long extrusion", "probing failed")


@dataclass(frozen=True)
class Reply:
    """One classified line from the printer (``text`` is the line without its newline)."""

    kind: str
    text: str = ""
    line: int | None = None          # ADVANCED_OK: the last line number the printer received
    planner_free: int | None = None  # ADVANCED_OK P
    buffer_free: int | None = None   # ADVANCED_OK B
    resend: int | None = None        # the line a resend request asks for
    last_line: int | None = None     # "Last Line: n" of an error
    error_class: str | None = None   # resend | fatal | warning
    temperatures: dict = field(default_factory=dict)
    position: dict | None = None


OK = Reply("ok", "ok")  # what parse_reply("ok") gives, shared


def parse_temperatures(text: str) -> dict[str, tuple[float, float | None]]:
    """Heater readings ``{"T": (current C, target C), "B": (...)}`` found in ``text``.

    >>> parse_temperatures("ok T:200.10 /210.00 B:59.8 /60.0 @:127 B@:127")
    {'T': (200.1, 210.0), 'B': (59.8, 60.0)}
    """
    out: dict[str, tuple[float, float | None]] = {}
    for name, current, target in _TEMP.findall(text):
        if name not in out:
            out[name] = (float(current), float(target) if target else None)
    return out


def parse_reply(text: str) -> Reply:
    """Classify one printer line (``text`` without the line ending)."""
    if text == "ok":  # most replies of a print: no parsing
        return OK
    text = text.strip()
    low = text.lower()
    if low.startswith("ok"):
        advanced = _ADVANCED.search(text)
        temps = parse_temperatures(text) if "T:" in text else {}
        if advanced:
            return Reply("ok", text, line=int(advanced.group(1)), planner_free=int(advanced.group(2)),
                         buffer_free=int(advanced.group(3)), temperatures=temps)
        return Reply("ok", text, temperatures=temps)
    resend = _RESEND.match(text)
    if resend:
        return Reply("resend", text, resend=int(resend.group(1)))
    if low.startswith("error:") or low.startswith("!!"):
        last = _LAST_LINE.search(text)
        if any(key in low for key in _RESEND_ERRORS):
            cls = "resend"
        elif any(key in low for key in _WARNINGS):
            cls = "warning"
        else:
            cls = "fatal"
        return Reply("error", text, last_line=int(last.group(1)) if last else None, error_class=cls)
    if low.startswith("echo:busy") or low.startswith("busy:"):
        return Reply("busy", text)
    if low == "wait":
        return Reply("wait", text)
    if low == "start":
        return Reply("start", text)
    if low.startswith("echo:") and any(key in low for key in _WARNINGS):
        return Reply("error", text, error_class="warning")
    if low.startswith("firmware_name:"):
        return Reply("firmware", text)
    if low.startswith("cap:"):
        return Reply("cap", text)
    position = _POSITION.match(text)
    if position:
        x, y, z, e = (float(v) for v in position.groups())
        return Reply("position", text, position={"X": x, "Y": y, "Z": z, "E": e})
    if "T:" in text:
        temps = parse_temperatures(text)
        if temps:
            return Reply("temperature", text, temperatures=temps)
    return Reply("other", text)
