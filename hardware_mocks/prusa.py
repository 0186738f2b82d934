"""The Prusa firmware's own replies (an MK3S on firmware 3.14), for the mock Marlin's ``prusa=1`` mode.

Prusa's PrusaLink (the Python server for an MK3S on a Raspberry Pi) talks to the printer with
commands plain Marlin does not have, and waits for each answer line before it takes the ``ok``
(a query answered with only ``ok`` stalls its queue). These are the replies PrusaLink 0.8.1
sends for and parses (its ``regular_expressions.py``), in the firmware's formats:

=====================  ========================================================================
``PRUSA Fir``          the firmware version, ``3.14.1-8237`` (PrusaLink wants >= 3.14.0)
``PRUSA SN``           the serial number, ``CZPX4720X004XC12345``
``M862.2 Q``           the printer type code, ``302`` (MK3S); ``M862.1 Q`` the nozzle, ``0.40``
``M27 P``              ``Not SD printing``, or ``Print saved`` while a host print is paused
``M220``, ``M221``     speed and flow factors, ``100%`` (``S`` sets them)
``M73``                ``NORMAL MODE: Percent done: P; print time remaining in mins: R; Change
                       in mins: C`` and the ``SILENT MODE`` line (``P R C Q S D`` set them)
``M420``               ``Mesh bed leveling not active.`` until ``G80`` / ``G29`` ran, then the
                       7 x 7 mesh (``Num X,Y: 7,7`` and its rows)
``M21``, ``M20 LT``    ``echo:SD card ok``; an empty card (``Begin file list``, ``End file list``)
``D3 Ax<addr> C<n>``   EEPROM bytes as the firmware's ``print_mem`` writes them (``0d05  00 00
                       00 00``); ``D3 Ax<addr> X<hex>`` writes them (the job id), then reads back
``M155 S<s> C<mask>``  auto-report every s seconds: 1 temperatures (with the ``T0``, ``P`` PINDA and
                       ``A`` ambient fields), 2 fans, 4 position
``M601``, ``M602``     pause and resume a host print: ``// action:paused``, ``// action:resumed``
``M603``               stop it: ``// action:cancel`` (heaters off, planner emptied)
``M79``, ``M552``      host keep-alive and the IP address for the LCD: taken, nothing to say
=====================  ========================================================================

While ``M109`` / ``M190`` wait, the heating lines are Prusa's (``T:25.0 E:0 W:?``,
``T:25.0 E:0 B:25.0``), which PrusaLink counts as signs of life.

Example
-------
>>> import serial, freeshell_fab.hardware_mocks
>>> port = serial.serial_for_url("mock://?prusa=1&start=0", timeout=1)
>>> _ = port.write(b"M862.2 Q\\n"); port.readline(), port.readline()
(b'302\\n', b'ok\\n')
"""

from __future__ import annotations

import re
import struct

FIRMWARE = "3.14.1-8237"
TYPE_CODE = 302  # MK3S
NOZZLE_MM = 0.40
SERIAL_NUMBER = "CZPX4720X004XC12345"
EEPROM_BYTES = 4096
JOB_ID_ADDRESS = 0x0D05  # uint32, written by PrusaLink as 8 hex digits (most significant first)
SHEETS_ADDRESS = 0x0D49  # 8 sheets x 11 bytes: name (7 ASCII), Z offset (uint16), bed C, PINDA C
ACTIVE_SHEET_ADDRESS = 0x0DA1
SHEET_NAMES = ("Smooth1", "Smooth2", "Textur1", "Textur2", "Satin 1", "Satin 2", "Custom1", "Custom2")
MESH_POINTS = 7
_QUERY = re.compile(r"(?:^|\s)Q(?:\s|$)", re.IGNORECASE)  # M862.x Q: a bare Q, no number
_D3 = re.compile(r"D3(?P<args>.*)$", re.IGNORECASE)
_D3_ARG = re.compile(r"([ACX])\s*(\S+)")


def _eeprom() -> bytearray:
    """A fresh EEPROM: erased (0xff) but for what PrusaLink reads (job id 0, print mode NORMAL,
    no FlashAir, eight named sheets, sheet 0 active, zero statistics)."""
    memory = bytearray(b"\xff" * EEPROM_BYTES)
    memory[JOB_ID_ADDRESS:JOB_ID_ADDRESS + 4] = bytes(4)
    for i, name in enumerate(SHEET_NAMES):
        memory[SHEETS_ADDRESS + 11 * i: SHEETS_ADDRESS + 11 * (i + 1)] = name.encode("ascii") + struct.pack("<HBB", 0, 60, 35)
    memory[ACTIVE_SHEET_ADDRESS] = 0
    memory[0x0FBB] = 0  # FlashAir off
    memory[0x0FFF] = 0  # print mode NORMAL
    memory[0x0FED:0x0FF5] = bytes(8)  # total print time (min), total filament (m)
    return memory


def _number(text: str) -> int:
    """``x0D05`` (hex, as PrusaLink writes addresses) or ``3333`` (decimal)."""
    return int(text[1:], 16) if text[:1] in "xX" else int(float(text))


class PrusaFirmware:
    """The Prusa-only state of the printer (EEPROM, progress report, pause, mesh) and its replies.

    :meth:`reply` answers one command's text for :class:`~.marlin.MarlinDevice`:
    the reply lines (an ``ok`` among them replaces the default one), or None when the command is
    plain Marlin's and the device runs it as usual."""

    def __init__(self) -> None:
        self.eeprom = _eeprom()
        self.power_on()

    def power_on(self) -> None:
        """A reset: everything but the EEPROM is lost."""
        self.paused = False
        self.mesh_valid = False
        self.speed_percent = 100
        self.flow_percent = 100
        self.report_mask = 1
        # M73 values per mode (percent, remaining min, to change min); -1: not known
        self.progress = {"NORMAL": [-1, -1, -1], "SILENT": [-1, -1, -1]}

    @property
    def job_id(self) -> int:
        """The job id PrusaLink last wrote to the EEPROM."""
        return int.from_bytes(self.eeprom[JOB_ID_ADDRESS:JOB_ID_ADDRESS + 4], "big")

    def reply(self, device, code: str | None, text: str, words: dict) -> list[str] | None:
        """The replies to ``text`` (``code`` is its ``G``/``M`` code, None for other words)."""
        if code is None:
            head = text.split(None, 1)[0].upper() if text.split() else ""
            if head == "PRUSA":
                return self._prusa(text[5:].strip())
            m = _D3.match(text)
            if m:
                return self._d3(m.group("args"))
            return None
        query = _QUERY.search(text) is not None
        if code == "M862.2" and query:
            return [str(TYPE_CODE)]
        if code == "M862.1" and query:
            return [f"{NOZZLE_MM:.2f}"]
        if code == "M27":
            return ["Print saved" if self.paused else "Not SD printing"]
        if code in ("M220", "M221"):
            attribute = "speed_percent" if code == "M220" else "flow_percent"
            if "S" in words:
                setattr(self, attribute, int(words["S"]))
                return []
            return [f"{getattr(self, attribute)}%"]
        if code == "M73":
            return self._m73(words)
        if code in ("G80", "G29"):
            self.mesh_valid = True
            return None  # the device times the probing
        if code == "M420":
            if not self.mesh_valid:
                return ["Mesh bed leveling not active."]
            row = " ".join(["0.01000"] * MESH_POINTS)
            return [f"Num X,Y: {MESH_POINTS},{MESH_POINTS}", *[row] * MESH_POINTS]
        if code == "M21":
            return ["echo:SD card ok"]
        if code == "M20":
            return ["Begin file list", "End file list"]
        if code == "M155":
            self.report_mask = int(words.get("C", self.report_mask))
            return None  # the device keeps the period
        if code == "M601":  # the device has waited for the moves to end
            self.paused = True
            return ["ok", "// action:paused"]  # the firmware says ok first, then pauses
        if code == "M602":
            if not self.paused:
                return []
            self.paused = False
            return ["// action:resumed"]
        if code == "M603":
            self.paused = False
            device.stop_print()
            return ["// action:cancel"]
        if code in ("M79", "M552", "M72", "M0", "M1"):
            return []  # keep-alive, IP on the LCD, mode, user prompts: no user to wait for here
        return None

    def _prusa(self, what: str) -> list[str]:
        if what.startswith("Fir"):
            return [FIRMWARE]
        if what.startswith("SN"):
            return [SERIAL_NUMBER]
        return []

    def _d3(self, args: str) -> list[str]:
        values = {key.upper(): value for key, value in _D3_ARG.findall(args)}
        address = _number(values.get("A", "0")) % EEPROM_BYTES
        count = int(values.get("C", "16"))
        if "X" in values:  # write, then print what was written (the firmware's dcode_3)
            data = bytes.fromhex(values["X"])[:16]
            self.eeprom[address:address + len(data)] = data
            count = len(data)
        count = max(0, min(count, EEPROM_BYTES - address))
        lines = []
        for start in range(address, address + count, 16):
            chunk = self.eeprom[start:min(start + 16, address + count)]
            lines.append(f"{start:04x} " + "".join(f" {byte:02x}" for byte in chunk))
        return lines

    def _m73(self, words: dict) -> list[str]:
        for mode, keys in (("NORMAL", "PRC"), ("SILENT", "QSD")):
            for i, key in enumerate(keys):
                if key in words:
                    self.progress[mode][i] = int(words[key])
        return [f"{mode} MODE: Percent done: {p}; print time remaining in mins: {r}; Change in mins: {c}"
                for mode, (p, r, c) in self.progress.items()]

    def temperatures(self, nozzle: float, nozzle_target: float, bed: float, bed_target: float) -> str:
        """Prusa's heater report: ``T:25.0 /0.0 B:25.0 /0.0 T0:25.0 /0.0 @:0 B@:0 P:25.0 A:26.0``."""
        return (f"T:{nozzle:.1f} /{nozzle_target:.1f} B:{bed:.1f} /{bed_target:.1f} T0:{nozzle:.1f} /{nozzle_target:.1f} "
                f"@:{127 if nozzle_target else 0} B@:{127 if bed_target else 0} P:{bed - 2:.1f} A:26.0")

    def autoreport(self, temperatures: str, position: dict) -> list[str]:
        """The lines of one auto-report (``M155 C`` mask: 1 temperatures, 2 fans, 4 position)."""
        lines = [temperatures] if self.report_mask & 1 else []
        if self.report_mask & 2:
            lines.append("E0:0 RPM PRN1:0 RPM E0@:0 PRN1@:0")
        if self.report_mask & 4:
            p = position
            lines.append(f"X:{p['X']:.2f} Y:{p['Y']:.2f} Z:{p['Z']:.2f} E:{p['E']:.2f} Count X: {p['X']:.2f} "
                         f"Y:{p['Y']:.2f} Z:{p['Z']:.2f} E:{p['E']:.2f}")
        return lines
