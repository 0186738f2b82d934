"""The byte level of the printer link: open a pyserial port, read reply lines, write whole lines,
and never wait longer than asked.

:class:`Link` opens any pyserial URL or device path (``mock://`` registers the simulated printer
first). :meth:`Link.read_line` returns the next complete reply line or ``None`` once its timeout
passed: it reads whatever the port has in chunks (not byte by byte) and keeps a line cut by a
read until its end arrives. :meth:`Link.write` writes a framed line completely even when the port
takes it in parts, reading replies meanwhile (kept for ``read_line``, so a printer that talks
while the host writes can never deadlock the two), and raises :class:`LinkStalled` if the port
took nothing for its timeout. Its ``clock`` is the port's own clock when it has one (the mock's
simulated time), else ``time.monotonic``, so every timeout of the streamer is measured in the
printer's time.

Example
-------
>>> link = Link("mock://", baud=115200)
>>> link.read_line(timeout_s=1.0)
'start'
"""

from __future__ import annotations

import os
import time
from collections import deque
from typing import Callable

from freeshell_fab.errors import DestinationError, PrinterError

POLL_S = 0.05  # the longest single wait inside the port: every deadline is checked this often


class LinkLost(Exception):
    """The port failed under the streamer (cable pulled, device gone)."""


class LinkStalled(Exception):
    """The port took no byte of a write for the whole timeout (the printer stopped reading)."""


class Link:
    """An open printer port. ``log`` (a :class:`~freeshell_fab.printer.linklog.LinkLog`)
    records every line sent and received."""

    def __init__(self, port: str, baud: int | None = None, log=None) -> None:
        import serial

        if port.startswith("mock://"):
            from freeshell_fab import hardware_mocks

            hardware_mocks.register()
        self.port_name = port
        try:
            self.port = serial.serial_for_url(port, baudrate=baud or 115200, timeout=POLL_S, write_timeout=POLL_S)
        except ValueError as error:  # a malformed port URL or option: bad input, not a link failure
            raise DestinationError(f"cannot open printer port {port}: {error}") from None
        except (serial.SerialException, OSError) as error:
            raise PrinterError(f"cannot open printer port {port}: {error}") from None
        self.clock: Callable[[], float] = getattr(self.port, "clock", time.monotonic)
        self.t0 = self.clock()
        self.log = log
        self._fd = self.port.fd if isinstance(getattr(self.port, "fd", None), int) else None
        self._partial = b""
        self._lines: deque[str] = deque()

    def close(self) -> None:
        """Close the port (errors on close are irrelevant: the job is over)."""
        try:
            self.port.close()
        except Exception:  # noqa: BLE001 - a failing close must not hide the job's outcome
            pass

    def elapsed(self) -> float:
        """Seconds on the link's clock since the port opened."""
        return self.clock() - self.t0

    # -- reading ----------------------------------------------------------------------------
    def read_line(self, timeout_s: float) -> str | None:
        """The next complete reply line without its line ending, or None when none arrived within
        ``timeout_s`` (on the link's clock; 0 returns only what is already here)."""
        if self._lines:
            return self._lines.popleft()
        deadline = self.clock() + max(timeout_s, 0.0)
        while True:
            self._fill()
            if self._lines:
                return self._lines.popleft()
            if self.clock() >= deadline:
                return None

    def _fill(self) -> None:
        """Read what the port has (waiting at most POLL_S for the first byte) and split it into lines."""
        import serial

        try:
            waiting = self.port.in_waiting
            data = self.port.read(waiting or 1)
        except (serial.SerialException, OSError) as error:
            raise LinkLost(str(error)) from None
        if not data:
            return
        *lines, self._partial = (self._partial + data).split(b"\n")
        for raw in lines:
            text = raw.decode("ascii", "replace").rstrip("\r")
            if self.log is not None:
                self.log.received(self.elapsed(), text)
            self._lines.append(text)

    # -- writing ----------------------------------------------------------------------------
    def write(self, data: bytes, timeout_s: float) -> None:
        """Write all of ``data``, reading replies while the port takes nothing. Raises LinkStalled
        when no byte could be written for ``timeout_s``, LinkLost when the port fails."""
        import serial

        if self.log is not None:
            t = self.elapsed()
            for line in data.decode("ascii", "replace").rstrip("\n").split("\n"):
                self.log.sent(t, line)
        view = memoryview(data)
        last_progress = self.clock()
        while view:
            try:
                n = self._write_some(view)
            except (serial.SerialException, OSError) as error:
                raise LinkLost(str(error)) from None
            if n:
                view = view[n:]
                last_progress = self.clock()
            elif self.clock() - last_progress > timeout_s:
                raise LinkStalled(f"the printer took no data for {timeout_s:.0f} s")
            else:
                self._fill()  # lets the printer's replies (and simulated time) move on

    def _write_some(self, view: memoryview) -> int:
        """Bytes of ``view`` the port took now (a posix port is written without blocking: a
        pyserial write that times out half way cannot say how much went out)."""
        import serial

        if self._fd is not None:
            try:
                return os.write(self._fd, view)
            except BlockingIOError:
                return 0
        try:
            n = self.port.write(view)
        except serial.SerialTimeoutException:
            return 0
        return len(view) if n is None else n
