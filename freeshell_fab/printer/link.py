"""The byte level of the printer link: open a pyserial port, read reply lines, write whole lines.

:class:`Link` opens any pyserial URL or device path (``mock://`` registers the simulated printer
first), reads one reply line at a time (a line cut by a read timeout is kept until its end
arrives), writes a framed line completely even when the port takes it in parts, and keeps the
session log. Its ``clock`` is the port's own clock when it has one (the mock's simulated time),
else ``time.monotonic``, so every timeout of the streamer is measured in the printer's time.

Example
-------
>>> link = Link("mock://", baud=115200)
>>> link.readline()
'start'
"""

from __future__ import annotations

import time
from typing import Callable, TextIO

from freeshell_fab.errors import PrinterError

READ_TIMEOUT_S = 0.25


class LinkLost(Exception):
    """The port failed under the streamer (cable pulled, device gone)."""


class Link:
    """An open printer port. ``log`` (a text file) receives every sent and received line."""

    def __init__(self, port: str, baud: int | None = None, log: TextIO | None = None) -> None:
        import serial

        if port.startswith("mock://"):
            import hardware_mocks

            hardware_mocks.register()
        self.port_name = port
        try:
            self.port = serial.serial_for_url(port, baudrate=baud or 115200, timeout=READ_TIMEOUT_S,
                                              write_timeout=10)
        except (serial.SerialException, ValueError, OSError) as error:
            raise PrinterError(f"cannot open printer port {port}: {error}") from None
        self.clock: Callable[[], float] = getattr(self.port, "clock", time.monotonic)
        self.t0 = self.clock()
        self.log = log
        self._partial = b""

    def close(self) -> None:
        """Close the port (errors on close are irrelevant: the job is over)."""
        try:
            self.port.close()
        except Exception:  # noqa: BLE001 - a failing close must not hide the job's outcome
            pass

    def _log(self, direction: str, text: str) -> None:
        self.log.write(f"{self.clock() - self.t0:12.3f} {direction} {text}\n")

    def readline(self) -> str | None:
        """The next complete reply line without its line ending, or None after a read timeout."""
        import serial

        try:
            raw = self.port.readline()
        except (serial.SerialException, OSError) as error:
            raise LinkLost(str(error)) from None
        if not raw:
            return None
        if not raw.endswith(b"\n"):
            self._partial += raw
            return None
        if self._partial:
            raw, self._partial = self._partial + raw, b""
        text = raw.decode("ascii", "replace").rstrip("\r\n")
        if self.log is not None:
            self._log("<", text)
        return text

    def write(self, data: bytes, while_blocked: Callable[[], None]) -> None:
        """Write all of ``data``; while the port takes nothing, call ``while_blocked`` (which
        reads a reply, so simulated and real time pass). Raises LinkLost on a port failure."""
        import serial

        if self.log is not None:
            self._log(">", data.decode("ascii", "replace").rstrip("\n"))
        view = memoryview(data)
        try:
            while view:
                n = self.port.write(view)
                n = len(view) if n is None else n
                view = view[n:]
                if view and n == 0:
                    while_blocked()
        except (serial.SerialException, OSError) as error:
            raise LinkLost(str(error)) from None
