"""A simulated Marlin 2.x printer on a simulated clock: the other end of every test of the streamer.

The device is a discrete-event model of the parts of Marlin a host talks to: the serial RX buffer,
the line checks of ``queue.cpp`` (in Marlin's order, with its error strings), the command queue
(``BUFSIZE`` slots), the motion planner (moves take distance / feedrate), two heaters, the
keep-alive and auto-report messages, and a journal of every command it executed. Time passes
only when the host waits for a reply, so a three-hour print streams in seconds; with ``baud`` set,
bytes also take time on the wire (10 bits per byte) for throughput benchmarks.

Faults on the receive path come from :mod:`.faults`. Reach the device as the pyserial URL
``mock://?option=value&...`` (:mod:`.protocol_mock`) or as a real pseudo-terminal (:mod:`.pty_server`):
``python -m freeshell_fab.hardware_mocks.marlin --pty`` prints the device path.

Options (URL query keys, :meth:`MarlinConfig.from_query`)
---------------------------------------------------------
``advanced_ok=1``       ``ok N<last line> P<planner free> B<queue free>`` (ADVANCED_OK)
``style=1.1|2.0``       Marlin 1.1 sends ``ok`` after ``Resend:`` and refuses a checksum without a
                        line number; 2.0.x builds send no such ``ok`` and run that line as is
``drop_duplicate=1``    a repeat of the last accepted line is dropped silently
``bufsize=4``, ``planner=16``, ``rx=128``   queue slots, planner blocks, RX buffer bytes
``start=0``             no ``start`` banner on connect (a board without auto-reset)
``busy=2``              M113 keep-alive interval in s (0: no ``busy:`` messages)
``wait=0``              print ``wait`` every N s while idle (Marlin NO_TIMEOUTS), 0: never (1 s once ``stuck``)
``baud=250000``, ``latency=0.001``   simulated wire speed and reply latency in s
``bed=256x256x256``     soft-endstop volume in mm
``caps=AUTOREPORT_TEMP:0,EMERGENCY_PARSER:1``   M115 capability overrides
``faults=0.02&kinds=corrupt,drop_ok&seed=3``   rate faults (see :mod:`.faults`)
``fault_at=5000:reset,7000:corrupt+drop_line`` faults by line number (``+``: on its next receptions)
``silent=8``            how long a ``silent`` fault lasts, s
``hold=8``              how long a ``busy`` fault keeps its command, s
``drift=2``             how many lines a ``drift`` fault moves the line counter ahead
``name=printer1``       register the device so :func:`device_for` finds it after the port closed
``prusa=1``             Prusa's firmware (an MK3S on 3.14): its queries, EEPROM, reports and pause
                        (:mod:`.prusa`), what Prusa's PrusaLink needs of a printer

Example
-------
>>> import serial, freeshell_fab.hardware_mocks
>>> port = serial.serial_for_url("mock://?name=demo&advanced_ok=1", timeout=1)
>>> port.readline()
b'start\\n'
>>> device_for("mock://?name=demo").journal
[]
"""

from __future__ import annotations

import math
import re
from collections import deque
from dataclasses import dataclass, field, replace
from urllib.parse import parse_qsl, urlsplit

from .faults import RECOVERABLE, FaultInjector, FaultPlan
from .prusa import FIRMWARE as PRUSA_FIRMWARE
from .prusa import PrusaFirmware

ERR_LINE_NO = "Line Number is not Last Line Number+1, Last Line: "
ERR_CHECKSUM = "checksum mismatch, Last Line: "
ERR_NO_CHECKSUM = "No Checksum with line number, Last Line: "
ERR_NO_LINE_NUMBER = "No Line Number with checksum, Last Line: "
MSG_KILLED = "Error:Printer halted. kill() called!"
MSG_BUSY = "echo:busy: processing"
MSG_COLD = "echo: cold extrusion prevented"
MSG_UNKNOWN = "echo:Unknown command: "

DEFAULT_CAPS = {
    "SERIAL_XON_XOFF": 0, "BINARY_FILE_TRANSFER": 0, "EEPROM": 1, "VOLUMETRIC": 1,
    "AUTOREPORT_POS": 0, "AUTOREPORT_TEMP": 1, "PROGRESS": 0, "PRINT_JOB": 1, "AUTOLEVEL": 1,
    "RUNOUT": 0, "Z_PROBE": 1, "LEVELING_DATA": 1, "BUILD_PERCENT": 0, "SOFTWARE_POWER": 0,
    "TOGGLE_LIGHTS": 0, "CASE_LIGHT_BRIGHTNESS": 0, "EMERGENCY_PARSER": 1, "HOST_ACTION_COMMANDS": 0,
    "PROMPT_SUPPORT": 0, "SDCARD": 0, "AUTOREPORT_SD_STATUS": 0, "THERMAL_PROTECTION": 1,
}
# Commands the model accepts without simulating them (they only set values Marlin would store),
# with M593 (input shaping, Marlin 2.1) and what the shipped presets' Prusa firmware (Marlin-based
# Buddy) also takes: M862.x printer and nozzle checks (passing), M555 print area, M572.
_NO_OPS = {
    "G20", "G21", "G80", "M17", "M18", "M84", "M73", "M75", "M76", "M77", "M106", "M107", "M117",
    "M118", "M201", "M202", "M203", "M204", "M205", "M206", "M207", "M208", "M209", "M220", "M221",
    "M300", "M420", "M500", "M501", "M502", "M503", "M851", "M900", "M486", "M190.1", "M572",
    "M593", "M555", "M862.1", "M862.3", "M862.5", "M862.6",
}
_HEATER_CODES = frozenset({"M104", "M109", "M140", "M190"})
_EMERGENCY = re.compile(rb"(?:^|\n)(?:N-?\d+ +)?(M112|M108|M410)(?![0-9])")
_N_WORD = re.compile(r"N\s*(-?\d+)\s*")
_CHECKSUM_VALUE = re.compile(r"\s*(\d+)")
_CODE = re.compile(r"\s*([GMTgmt])\s*(\d+(?:\.\d+)?)")
_WORD = re.compile(r"([A-Z])\s*([-+]?(?:\d+\.?\d*|\.\d+))")
AMBIENT_C = 25.0


def _flag(value: str) -> bool:
    if value not in ("0", "1", "true", "false", "yes", "no"):
        raise ValueError(f"expected 0 or 1, got {value!r}")
    return value in ("1", "true", "yes")


@dataclass(frozen=True)
class MarlinConfig:
    """Everything configurable about the simulated printer (units in the names: s, mm, C)."""

    advanced_ok: bool = False
    resend_ok: bool = True
    drop_duplicate: bool = False
    start: bool = True
    bufsize: int = 4
    planner_blocks: int = 16
    rx_bytes: int = 128
    busy_interval_s: float = 2.0
    wait_interval_s: float = 0.0
    baud: float = 0.0
    latency_s: float = 0.0
    bed_mm: tuple[float, float, float] = (256.0, 256.0, 256.0)
    caps: dict[str, int] = field(default_factory=lambda: dict(DEFAULT_CAPS))
    firmware: str = "Marlin 2.1.2 (freeshell mock)"
    fault_rate: float = 0.0
    fault_kinds: tuple[str, ...] = RECOVERABLE
    fault_at: dict[int, str] = field(default_factory=dict)
    seed: int = 0
    silent_s: float = 8.0
    hold_s: float = 8.0
    drift_lines: int = 2
    name: str | None = None
    prusa: bool = False
    hotend_rate_c_s: float = 3.0
    bed_rate_c_s: float = 0.8
    cooling_rate_c_s: float = 1.0
    min_extrude_c: float = 170.0
    home_s: float = 8.0
    probe_s: float = 40.0

    @classmethod
    def from_query(cls, query: str) -> "MarlinConfig":
        """Parse URL query options (``advanced_ok=1&faults=0.02&seed=3``); ValueError names a bad key."""
        values: dict = {}
        caps = dict(DEFAULT_CAPS)
        for key, value in parse_qsl(query, keep_blank_values=True):
            try:
                if key == "advanced_ok":
                    values["advanced_ok"] = _flag(value)
                elif key == "style":
                    if value not in ("1.1", "2.0"):
                        raise ValueError("expected 1.1 or 2.0")
                    values["resend_ok"] = value == "1.1"
                elif key in ("drop_duplicate", "start", "prusa"):
                    values[key] = _flag(value)
                elif key in ("bufsize", "planner", "rx", "seed", "drift"):
                    values[{"planner": "planner_blocks", "rx": "rx_bytes", "drift": "drift_lines"}.get(key, key)] = int(value)
                elif key in ("busy", "wait", "baud", "latency", "silent", "hold", "faults"):
                    values[{"busy": "busy_interval_s", "wait": "wait_interval_s", "latency": "latency_s",
                            "silent": "silent_s", "hold": "hold_s", "faults": "fault_rate"}.get(key, key)] = float(value)
                elif key == "bed":
                    x, y, z = (float(v) for v in value.lower().split("x"))
                    values["bed_mm"] = (x, y, z)
                elif key == "caps":
                    for item in filter(None, value.split(",")):
                        cap, _, on = item.partition(":")
                        caps[cap] = int(_flag(on))
                elif key == "kinds":
                    values["fault_kinds"] = tuple(filter(None, value.split(",")))
                elif key == "fault_at":
                    at = {}
                    for item in filter(None, value.split(",")):
                        line, _, kind = item.partition(":")
                        at[int(line)] = kind
                    values["fault_at"] = at
                elif key in ("name", "firmware"):
                    values[key] = value
                else:
                    raise ValueError("unknown option")
            except ValueError as error:
                raise ValueError(f"mock option {key}={value!r}: {error}") from None
        if values.get("prusa") and "firmware" not in values:
            values["firmware"] = f"Prusa-Firmware {PRUSA_FIRMWARE}"  # M115 and the boot banner
        config = cls(caps=caps, **values)
        FaultPlan(config.fault_rate, config.fault_kinds, config.seed, config.fault_at)  # validates kinds
        if config.bufsize < 1 or config.planner_blocks < 1 or config.rx_bytes < 100:
            raise ValueError("mock option: bufsize and planner must be >= 1 and rx >= 100 bytes")
        return config


class DeviceDisconnected(Exception):
    """The simulated cable was pulled (a ``disconnect`` fault)."""


class _Heater:
    """A heater that moves linearly toward its target (heating and cooling rates in C/s)."""

    def __init__(self, rate_c_s: float, cooling_c_s: float) -> None:
        self.rate, self.cooling = rate_c_s, cooling_c_s
        self.temp0, self.t0, self.target = AMBIENT_C, 0.0, 0.0

    def _goal(self) -> tuple[float, float]:
        goal = self.target if self.target > 0 else AMBIENT_C
        return goal, (self.rate if goal > self.temp0 else self.cooling)

    def temp(self, t: float) -> float:
        """Temperature in C at simulated time ``t`` (s)."""
        goal, rate = self._goal()
        step = rate * max(t - self.t0, 0.0)
        return goal if abs(goal - self.temp0) <= step else self.temp0 + math.copysign(step, goal - self.temp0)

    def set_target(self, t: float, target: float) -> None:
        """New target in C from time ``t`` on (0: heater off, cools toward ambient)."""
        self.temp0, self.t0, self.target = self.temp(t), t, max(target, 0.0)

    def reached_at(self, t: float, both_ways: bool) -> float:
        """Simulated time at which the target is reached (``t`` if no wait is needed)."""
        temp = self.temp(t)
        if self.target <= 0 or (temp >= self.target and not both_ways):
            return t
        goal, rate = self._goal()
        return t + abs(goal - temp) / rate


class _Command:
    __slots__ = ("n", "text", "drop_ok", "hold_s")

    def __init__(self, n: int | None, text: str, drop_ok: bool = False, hold_s: float = 0.0) -> None:
        self.n, self.text, self.drop_ok, self.hold_s = n, text, drop_ok, hold_s


def checksum(payload: bytes) -> int:
    """XOR of every byte, as Marlin computes it over the bytes before ``*``.

    Folds the bytes as one integer (XOR of the two halves, repeated): a few big-integer
    operations instead of a Python loop per byte."""
    value, width = int.from_bytes(payload, "little"), len(payload)
    while width > 1:
        half = (width + 1) // 2
        value = (value & ((1 << (8 * half)) - 1)) ^ (value >> (8 * half))
        width = half
    return value


class MarlinDevice:
    """The simulated printer. The host side calls :meth:`connect`, :meth:`write`, :meth:`readline`.

    Attributes for tests: ``journal`` (list of ``(line number or None, command text)`` for every
    executed command, without ``N`` and checksum; ``journal_sink``, if set, is called with each
    entry as it is made), ``unknown`` (the lines it answered "Unknown command" to: not executed,
    so not in the journal), ``now`` (simulated seconds), ``position`` (``{"X","Y","Z","E"}`` in
    mm), ``faults.counts`` (fired faults by kind), ``halted``. ``chatter_floor_s`` (simulated s,
    default 0) is the least time between two periodic messages of one kind (``wait``, ``busy:``,
    temperature reports): a server running the clock fast raises it so a fast clock cannot flood
    the host.
    """

    def __init__(self, config: MarlinConfig | None = None) -> None:
        self.config = config or MarlinConfig()
        plan = FaultPlan(self.config.fault_rate, self.config.fault_kinds, self.config.seed, self.config.fault_at)
        self.faults = FaultInjector(plan, self.config.silent_s, self.config.hold_s, self.config.drift_lines)
        self.journal: list[tuple[int | None, str]] = []
        self.journal_sink = None
        self.unknown: list[str] = []
        self.chatter_floor_s = 0.0
        self.now = 0.0
        self.connected = False
        self.resets = 0
        self._bit_s = 10.0 / self.config.baud if self.config.baud else 0.0
        self._out: deque[tuple[float, bytes]] = deque()
        self._out_free = 0.0
        self._wire: deque[tuple[float, bytes]] = deque()
        self._wire_bytes = 0
        self._wire_free = 0.0
        self.hotend = _Heater(self.config.hotend_rate_c_s, self.config.cooling_rate_c_s)
        self.bed = _Heater(self.config.bed_rate_c_s, self.config.cooling_rate_c_s / 4)
        self.prusa = PrusaFirmware() if self.config.prusa else None
        self._power_on()

    # -- state ------------------------------------------------------------------------------
    def _power_on(self) -> None:
        self.last_n = 0
        self.halted = False
        self._rx = bytearray()
        self._queue: deque[_Command] = deque()
        self._started = False
        self._block_until: float | None = None
        self._block_kind = ""
        self._heating_bed = False
        self._next_busy = math.inf
        self._next_temp_line = math.inf
        self._planner: deque[float] = deque()
        self._planner_end = self.now
        self._autoreport_s = 0.0
        self._next_autoreport = math.inf
        self._wait_s = self.config.wait_interval_s
        self._next_wait = self.now + self._wait_s if self._wait_s else math.inf
        self.faults.power_on()
        self.relative = False
        self.relative_e = False
        self.feedrate_mm_min = 1500.0
        self.position = {"X": 0.0, "Y": 0.0, "Z": 0.0, "E": 0.0}
        self.allow_cold = False
        self.hotend.set_target(self.now, 0.0)
        self.bed.set_target(self.now, 0.0)
        if self.prusa is not None:
            self.prusa.power_on()

    def _boot(self) -> None:
        self.emit("start")
        self.emit(f"echo:{self.config.firmware}")
        self.emit("echo: Free Memory: 4096  PlannerBufferBytes: 1792")

    def reset(self) -> None:
        """Reset the board: RX, queue, planner, line number and heaters are lost; prints ``start``."""
        self.resets += 1
        self._wire.clear()
        self._wire_bytes = 0
        self._power_on()
        self._boot()

    def put_back(self, raw: bytes) -> None:
        """Return received bytes to the front of the RX buffer (a fault delays or merges a line)."""
        self._rx[:0] = raw

    def hang(self) -> None:
        """The firmware hangs (a ``stuck`` or ``babble`` fault): it keeps printing its idle message
        (``wait``, or an error without a Resend) every ``wait`` s, 1 s if ``wait`` is 0."""
        self._wait_s = self._wait_s or 1.0
        self._next_wait = min(self._next_wait, self.now + self._wait_s)

    def connect(self) -> None:
        """Open the port; like a DTR auto-reset this resets the board if ``start`` is enabled."""
        self.connected = True
        self._out.clear()
        if self.config.start:
            self.reset()

    def disconnect(self) -> None:
        """Pull the cable: the host's next read or write fails; unread replies are lost."""
        self.connected = False
        self._out.clear()

    # -- host side --------------------------------------------------------------------------
    def write(self, data: bytes) -> int:
        """Offer bytes to the RX buffer; returns how many it took (0..len), the rest must wait."""
        if not self.connected:
            raise DeviceDisconnected("mock printer disconnected")
        free = self.config.rx_bytes - len(self._rx) - self._wire_bytes
        n = min(len(data), max(free, 0))
        if n:
            start = max(self.now, self._wire_free)
            self._wire_free = start + n * self._bit_s
            self._wire.append((self._wire_free, bytes(data[:n])))
            self._wire_bytes += n
            self._run(self.now)
        if not self.connected:
            raise DeviceDisconnected("mock printer disconnected")
        return n

    def readline(self, timeout: float | None) -> bytes:
        """The next reply line, waiting up to ``timeout`` simulated seconds; ``b""`` on timeout."""
        if not self.connected:
            raise DeviceDisconnected("mock printer disconnected")
        out = self._out
        if not out or out[0][0] > self.now:
            self._run(self.now + (3600.0 if timeout is None else timeout), stop_on_output=True)
            if not self.connected:
                raise DeviceDisconnected("mock printer disconnected")
        if out and out[0][0] <= self.now:
            return out.popleft()[1]
        return b""

    def waiting(self) -> int:
        """Bytes of replies the host could read now."""
        return sum(len(line) for t, line in self._out if t <= self.now)

    def run_until(self, t: float) -> None:
        """Let simulated time pass until ``t`` (used by the pty server to follow the real clock)."""
        self._run(t)

    def take_output(self) -> bytes:
        """All reply bytes due by now, removed from the output (the pty server writes them)."""
        chunks = []
        while self._out and self._out[0][0] <= self.now:
            chunks.append(self._out.popleft()[1])
        return b"".join(chunks)

    def temperatures(self) -> str:
        """Marlin's heater report, e.g. ``T:210.00 /210.00 B:60.00 /60.00 @:127 B@:127``."""
        t, b = self.hotend, self.bed
        if self.prusa is not None:
            return self.prusa.temperatures(t.temp(self.now), t.target, b.temp(self.now), b.target)
        return (f"T:{t.temp(self.now):.2f} /{t.target:.2f} B:{b.temp(self.now):.2f} /{b.target:.2f} "
                f"@:{127 if t.target else 0} B@:{127 if b.target else 0}")

    # -- event loop -------------------------------------------------------------------------
    def emit(self, text: str) -> None:
        """Queue one reply line (``text`` without its newline) for the host."""
        data = text.encode("latin-1") + b"\n"
        if self._bit_s:
            self._out_free = max(self.now, self._out_free) + len(data) * self._bit_s
            self._out.append((self._out_free + self.config.latency_s, data))
        else:
            self._out.append((self.now + self.config.latency_s, data))

    def _run(self, until: float, stop_on_output: bool = False) -> None:
        """Process every event up to simulated time ``until`` (stop early once a reply is readable)."""
        while True:
            self._settle()
            if stop_on_output and self._out and self._out[0][0] <= self.now:
                return
            t = self.next_event()
            if t > until:
                if until > self.now:
                    self.now = until
                    self._settle()
                return
            self.now = t

    def next_event(self) -> float:
        """Simulated time of the next thing the device does by itself (a byte arriving, a reply
        due, a command finishing, a periodic message), ``inf`` if none."""
        if not self.connected:
            return math.inf
        candidates = [self._out[0][0]] if self._out and self._out[0][0] > self.now else []
        if self.halted:
            return min(candidates, default=math.inf)
        if self.now < self.faults.silent_until:
            return min([*candidates, self.faults.silent_until])
        if self._wire:
            candidates.append(self._wire[0][0])
        if self._block_until is not None:
            candidates += [self._block_until, self._next_busy, self._next_temp_line]
        candidates += [self._next_autoreport, self._next_wait]
        return min(candidates, default=math.inf)

    def _settle(self) -> None:
        """Do all the work that is due at ``now`` without letting time pass."""
        if not self.connected or self.halted or self.now < self.faults.silent_until:
            return
        now = self.now
        if self._next_autoreport <= now:
            for line in (self.prusa.autoreport(self.temperatures(), self.position) if self.prusa is not None
                         else [" " + self.temperatures()]):
                self.emit(line)
            self._next_autoreport = now + max(self._autoreport_s, self.chatter_floor_s)
        if self._next_wait <= now:
            if not self._queue and not self._rx and not self._wire:
                self.emit(f"Error:checksum mismatch, Last Line: {self.last_n}" if self.faults.babbling else "wait")
            self._next_wait = now + max(self._wait_s, self.chatter_floor_s)
        while True:
            while self._wire and self._wire[0][0] <= now:
                chunk = self._wire.popleft()[1]
                self._wire_bytes -= len(chunk)
                self._rx += chunk
                if self.caps_on("EMERGENCY_PARSER") and _EMERGENCY.search(chunk):
                    self._emergency(chunk)
                    if self.halted:
                        return
            progress = False
            while len(self._queue) < self.config.bufsize and b"\n" in self._rx:
                self._parse_line()
                progress = True
                if self.halted or not self.connected or self.now < self.faults.silent_until:
                    return
            if self._queue and self._execute_head():
                progress = True
            if not progress:
                return

    # -- line checks (queue.cpp) ------------------------------------------------------------
    def _parse_line(self) -> None:
        i = self._rx.index(b"\n")
        raw = bytes(self._rx[: i + 1])
        del self._rx[: i + 1]
        delivery = self.faults.receive(raw, self)
        if delivery is None:
            return
        raw, drop_ok, no_resend_ok = delivery.raw, delivery.drop_ok, delivery.no_resend_ok
        line = raw.decode("latin-1").split(";", 1)[0].strip()
        if not line:
            return
        if line[0] == "N":
            m110 = "M110" in line
            npos = line.find("N", line.find("M110") + 4) if m110 else 0
            if m110 and npos < 0:
                npos = 0
            m = _N_WORD.match(line, npos)
            n = int(m.group(1)) if m else 0
            if self.config.drop_duplicate and n == self.last_n and not m110:
                return
            if no_resend_ok:
                return self._line_error(ERR_CHECKSUM, send_ok=False)
            if n != self.last_n + 1 and not m110:
                return self._line_error(ERR_LINE_NO)
            star = line.rfind("*")
            if star < 0:
                return self._line_error(ERR_NO_CHECKSUM)
            m = _CHECKSUM_VALUE.match(line, star + 1)
            if (int(m.group(1)) if m else 0) != checksum(line[:star].encode("latin-1")):
                return self._line_error(ERR_CHECKSUM)
            self.last_n = n
            head = _N_WORD.match(line)
            text = line[head.end() if head else 0: star].strip()
            self._queue.append(_Command(n, text, drop_ok, delivery.hold_s))
        elif "*" in line and self.config.resend_ok:
            # Marlin 1.1 refuses a checksum without a line number; 2.0.x runs the line as it is.
            self._line_error(ERR_NO_LINE_NUMBER)
        else:
            self._queue.append(_Command(None, line.split("*", 1)[0].strip()))

    def _line_error(self, message: str, send_ok: bool = True) -> None:
        self.emit(f"Error:{message}{self.last_n}")
        self._rx.clear()  # Marlin drains what is waiting in its RX buffer
        self.emit(f"Resend: {self.last_n + 1}")
        if self.config.resend_ok and send_ok:
            self._ok()

    def _ok(self) -> None:
        if self.config.advanced_ok:
            self.emit(f"ok N{self.last_n} P{self._planner_free()} B{self.config.bufsize - len(self._queue)}")
        else:
            self.emit("ok")

    def caps_on(self, cap: str) -> bool:
        """Is capability ``cap`` (an M115 ``Cap:`` name) enabled in this firmware?"""
        return bool(self.config.caps.get(cap, 0))

    def _emergency(self, chunk: bytes) -> None:
        for m in _EMERGENCY.finditer(chunk):
            code = m.group(1)
            if code == b"M112":
                self._kill("M112")
                return
            if code == b"M108" and self._block_kind == "heat":
                self._block_until = self.now
            if code == b"M410":
                self._planner.clear()
                self._planner_end = self.now

    def _record(self, n: int | None, text: str) -> None:
        self.journal.append((n, text))
        if self.journal_sink is not None:
            self.journal_sink(n, text)

    def _kill(self, text: str, n: int | None = None) -> None:
        self._record(n, text)
        self.emit(MSG_KILLED)
        self.halted = True
        self._queue.clear()
        self._rx.clear()
        self._block_until = None
        self.hotend.set_target(self.now, 0)
        self.bed.set_target(self.now, 0)

    # -- execution --------------------------------------------------------------------------
    def _planner_free(self) -> int:
        while self._planner and self._planner[0] <= self.now:
            self._planner.popleft()
        return self.config.planner_blocks - len(self._planner)

    def _block(self, kind: str, until: float) -> None:
        self._block_kind, self._block_until = kind, until
        interval = self.config.busy_interval_s
        self._next_busy = self.now + interval if interval > 0 else math.inf
        self._next_temp_line = self.now + 1.0 if kind == "heat" else math.inf

    def _execute_head(self) -> bool:
        """Run the command at the head of the queue; True when it finished (and said ``ok``)."""
        now = self.now
        if self._block_until is not None:
            if self._block_until > now:
                if self._next_busy <= now:
                    self.emit(MSG_BUSY)
                    self._next_busy = now + max(self.config.busy_interval_s, self.chatter_floor_s)
                if self._next_temp_line <= now:
                    self.emit(self._heating_line())
                    self._next_temp_line = now + max(1.0, self.chatter_floor_s)
                return False
            kind = self._block_kind
            self._block_until = None
            self._next_busy = self._next_temp_line = math.inf
            if kind in ("heat", "timed"):
                return self._finish(self._queue[0], [])
            if kind == "planner":
                return self._finish(self._queue[0], self._plan(*self._waiting_move))
            # A "sync" or "hold" wait is over: run the command, now without waiting.
        cmd = self._queue[0]
        if cmd.hold_s > 0:
            self._block("hold", now + cmd.hold_s)
            cmd.hold_s = 0.0
            return False
        replies = self._dispatch(cmd)
        if replies is None:
            return False
        return self._finish(cmd, replies)

    def _finish(self, cmd: _Command, replies: list[str]) -> bool:
        if replies and replies[0].startswith(MSG_UNKNOWN):
            self.unknown.append(cmd.text)  # Marlin ran nothing: only its echo and ok
        else:
            self._record(cmd.n, cmd.text)
        own_ok = False
        for reply in replies:
            if reply.startswith("ok"):
                own_ok = True
                if cmd.drop_ok:
                    continue
            self.emit(reply)
        if not own_ok and not cmd.drop_ok:
            self._ok()
        self._queue.popleft()
        if self._wait_s:
            self._next_wait = self.now + self._wait_s
        return True

    def _dispatch(self, cmd: _Command) -> list[str] | None:
        """Execute ``cmd``; its replies (an ``ok`` among them replaces the default ``ok``), or None
        when it must wait (``_block`` was called)."""
        text = cmd.text
        m = _CODE.match(text)
        if m is None:
            replies = self.prusa.reply(self, None, text, {}) if self.prusa is not None else None
            return replies if replies is not None else [f'{MSG_UNKNOWN}"{text}"']
        number = m.group(2)
        code = m.group(1).upper() + (str(int(number)) if number.isdigit() else number)
        words = {k: float(v) for k, v in _WORD.findall(text[m.end():].upper())}
        if self.prusa is not None:
            if code == "M601" and self._planner_end > self.now:  # Prusa's pause lets the moves end first
                self._block("sync", self._planner_end)
                return None
            replies = self.prusa.reply(self, code, text, words)
            if replies is not None:
                return replies
        now = self.now
        if code in ("G0", "G1"):
            return self._move(words)
        if code in ("G28", "G29", "G4", "M400"):
            if self._planner_end > now:
                self._block("sync", self._planner_end)  # these wait for the planner to drain first
                return None
            return self._timed(code, words)
        if code in ("G90", "G91"):
            self.relative = code == "G91"
            self.relative_e = self.relative
            return []
        if code in ("M82", "M83"):
            self.relative_e = code == "M83"
            return []
        if code == "G92":
            for axis in "XYZE":
                if axis in words:
                    self.position[axis] = words[axis]
            return []
        if code in _HEATER_CODES:  # set a target; M109 / M190 then wait until it is reached
            heater = self.hotend if code in ("M104", "M109") else self.bed
            self._heating_bed = heater is self.bed
            target = words.get("S", words.get("R"))
            if target is not None:
                heater.set_target(now, target)
            if code in ("M109", "M190"):
                until = heater.reached_at(now, both_ways="R" in words)
                if until > now:
                    self._block("heat", until)
                    return None
            return []
        if code == "M105":
            return ["ok " + self.temperatures()]
        if code == "M155" and self.caps_on("AUTOREPORT_TEMP"):
            self._autoreport_s = words.get("S", 1.0)
            self._next_autoreport = now + self._autoreport_s if self._autoreport_s > 0 else math.inf
            return []
        if code == "M113":
            if "S" in words:
                self.config = replace(self.config, busy_interval_s=words["S"])
                return []
            return [f"echo:M113 S{self.config.busy_interval_s:g}"]
        if code == "M114":
            p = self.position
            return [f"X:{p['X']:.2f} Y:{p['Y']:.2f} Z:{p['Z']:.2f} E:{p['E']:.2f} Count X:"
                    f"{round(p['X'] * 80)} Y:{round(p['Y'] * 80)} Z:{round(p['Z'] * 400)}"]
        if code == "M115":
            caps = [f"Cap:{k}:{v}" for k, v in self.config.caps.items()]
            return [f"FIRMWARE_NAME:{self.config.firmware} SOURCE_CODE_URL:github.com/MarlinFirmware/Marlin "
                    "PROTOCOL_VERSION:1.0 MACHINE_TYPE:Mock EXTRUDER_COUNT:1", *caps]
        if code == "M110":
            if "N" in words:
                self.last_n = int(words["N"])
            return []
        if code == "M112":
            self._kill(text, cmd.n)
            return None
        if code in ("M108", "M410"):
            if code == "M410":
                self._planner.clear()
                self._planner_end = now
            return []
        if code == "M999":
            return [] if words.get("S") else [f"Resend: {self.last_n + 1}"]
        if code == "M302":
            self.allow_cold = bool(words.get("P", 1)) or words.get("S", 1) == 0
            return []
        if code == "T0":
            return []
        if code[:1] == "T" and code[1:].isdigit():
            return [f"echo:Invalid extruder {code[1:]}"]
        if code in _NO_OPS:
            return []
        return [f'{MSG_UNKNOWN}"{text}"']

    def stop_print(self) -> None:
        """Abort what is printing: the planned moves are dropped and the heaters switched off."""
        self._planner.clear()
        self._planner_end = self.now
        self.hotend.set_target(self.now, 0.0)
        self.bed.set_target(self.now, 0.0)

    def _heating_line(self) -> str:
        """What M109 / M190 print about once a second while they wait (Prusa: its own lines)."""
        if self.prusa is None:
            return self.temperatures()
        nozzle = f"T:{self.hotend.temp(self.now):.1f} E:0"
        return f"{nozzle} B:{self.bed.temp(self.now):.1f}" if self._heating_bed else f"{nozzle} W:?"

    def _timed(self, code: str, words: dict) -> list[str] | None:
        if code == "M400":
            return []
        if code == "G4":
            seconds = words.get("S", 0.0) + words.get("P", 0.0) / 1000.0
        elif code == "G28":
            seconds = self.config.home_s
            axes = [a for a in "XYZ" if a in words] or ["X", "Y", "Z"]
            for axis in axes:
                self.position[axis] = 0.0
        else:
            seconds = self.config.probe_s
        if seconds <= 0:
            return []
        self._block("timed", self.now + seconds)
        return None

    def _move(self, words: dict) -> list[str] | None:
        if "F" in words and words["F"] > 0:
            self.feedrate_mm_min = words["F"]
        target = dict(self.position)
        for axis in "XYZ":
            if axis in words:
                target[axis] = self.position[axis] + words[axis] if self.relative else words[axis]
        if "E" in words:
            target["E"] = self.position["E"] + words["E"] if self.relative_e else words["E"]
        replies = []
        bx, by, bz = self.config.bed_mm
        x, y, z = target["X"], target["Y"], target["Z"]
        if not (0.0 <= x <= bx and 0.0 <= y <= by and 0.0 <= z <= bz):
            out = [f"{a}{target[a]:.2f}" for a, hi in zip("XYZ", self.config.bed_mm) if not 0.0 <= target[a] <= hi]
            replies.append(f"Error:Move out of range: {' '.join(out)}")
            for axis, hi in zip("XYZ", self.config.bed_mm):
                target[axis] = min(max(target[axis], 0.0), hi)
        p = self.position
        de = target["E"] - p["E"]
        if de > 0 and not self.allow_cold and self.hotend.temp(self.now) < self.config.min_extrude_c:
            replies.append(MSG_COLD)
        dist = math.sqrt((target["X"] - p["X"]) ** 2 + (target["Y"] - p["Y"]) ** 2 + (target["Z"] - p["Z"]) ** 2)
        seconds = (dist or abs(de)) / (self.feedrate_mm_min / 60.0)
        if seconds > 0 and self._planner_free() == 0:
            self._waiting_move = (target, seconds, replies)
            self._block("planner", self._planner[0])  # Marlin waits for a free planner block
            return None
        return self._plan(target, seconds, replies)

    def _plan(self, target: dict, seconds: float, replies: list[str]) -> list[str]:
        if seconds > 0:
            self._planner_free()
            self._planner_end = max(self.now, self._planner_end) + seconds
            self._planner.append(self._planner_end)
        self.position = target
        return replies



# -- registry: the device behind a URL, for tests and the print command -----------------------
DEVICES: dict[str, MarlinDevice] = {}


def open_device(url: str) -> MarlinDevice:
    """The device for a ``mock://?...`` URL: a new one, or the registered one for ``name=``.

    Options are read when a named device is first created; opening it again reconnects to the
    same device (like re-plugging the cable, which resets the board when ``start`` is on).
    Raises ValueError for a bad URL or option."""
    parts = urlsplit(url)
    if parts.scheme != "mock":
        raise ValueError(f"{url}: not a mock:// URL")
    config = MarlinConfig.from_query(parts.query)
    if config.name is not None and config.name in DEVICES:
        return DEVICES[config.name]
    device = MarlinDevice(config)
    if config.name is not None:
        DEVICES[config.name] = device
    return device


def device_for(target) -> MarlinDevice:
    """The device behind an open mock port (its ``.device``) or a ``mock://?name=...`` URL.

    Example: ``device_for("mock://?name=job1").journal`` after ``stream_gcode(..., port=that URL)``.
    Raises KeyError when no device of that name was opened."""
    if isinstance(target, MarlinDevice):
        return target
    device = getattr(target, "device", None)
    if isinstance(device, MarlinDevice):
        return device
    name = MarlinConfig.from_query(urlsplit(str(target)).query).name
    if name is None or name not in DEVICES:
        raise KeyError(f"no mock printer registered for {target!r} (open it with a name= option)")
    return DEVICES[name]


def forget(name: str) -> None:
    """Remove a named device from the registry (the next open creates a fresh one)."""
    DEVICES.pop(name, None)


if __name__ == "__main__":  # python -m freeshell_fab.hardware_mocks.marlin --pty: see .pty_server
    from .pty_server import main

    raise SystemExit(main())
