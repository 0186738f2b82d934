"""pyserial URL handler for ``mock://``: a :class:`serial.SerialBase` over a simulated Marlin.

pyserial finds this module through ``serial.protocol_handler_packages`` (importing
``freeshell_fab.hardware_mocks`` registers it). Reads and writes go straight to the in-process
:class:`~.marlin.MarlinDevice`; ``timeout`` is in SIMULATED seconds, and :meth:`Serial.clock`
exposes the simulated clock so a host can measure its own timeouts on it. ``write`` may accept
fewer bytes than offered when the device's RX buffer is full (it returns the count), like a
non-blocking port.

Example
-------
>>> import serial, freeshell_fab.hardware_mocks
>>> port = serial.serial_for_url("mock://?style=2.0", timeout=2)
>>> port.readline()
b'start\\n'
>>> port.write(b"N1 M105*38\\n"); port.readline()
11
b'Error:Line Number is not Last Line Number+1, Last Line: 0\\n'
"""

from __future__ import annotations

from serial.serialutil import PortNotOpenError, SerialBase, SerialException

from .marlin import DeviceDisconnected, MarlinDevice, open_device


class Serial(SerialBase):
    """A pyserial port whose other end is a simulated Marlin printer."""

    device: MarlinDevice | None = None

    def open(self) -> None:
        """Create (or reconnect to a named) device from the URL options and connect to it."""
        if self.is_open:
            raise SerialException("Port is already open.")
        if self._port is None:
            raise SerialException("Port must be configured before it can be used.")
        # a bad URL option stays a ValueError, as pyserial's own URL handlers raise it: bad input
        self.device = open_device(self._port)
        self.device.connect()
        self.is_open = True

    def close(self) -> None:
        """Close the port (the named device keeps its journal)."""
        self.is_open = False

    def _reconfigure_port(self, *args, **kwargs) -> None:
        """Baud rate and framing changes have no effect on the simulated wire."""

    def _device(self) -> MarlinDevice:
        if not self.is_open:
            raise PortNotOpenError()
        return self.device

    def clock(self) -> float:
        """The device's simulated time in seconds."""
        return self.device.now if self.device else 0.0

    @property
    def in_waiting(self) -> int:
        """Bytes of replies readable now (a line already half read included)."""
        return len(getattr(self, "_spill", b"")) + self._device().waiting()

    def read(self, size: int = 1) -> bytes:
        """Up to ``size`` bytes, reading whole reply lines (the rest stays buffered)."""
        data = bytearray(getattr(self, "_spill", b""))
        self._spill = b""
        while len(data) < size:
            line = self.readline()
            if not line:
                break
            data += line
        self._spill = bytes(data[size:])
        return bytes(data[:size])

    def readline(self, size: int = -1) -> bytes:
        """One reply line, or ``b""`` after ``timeout`` simulated seconds of silence."""
        spill = getattr(self, "_spill", b"")
        if spill:
            self._spill = b""
            return spill
        try:
            return self._device().readline(self._timeout)
        except DeviceDisconnected as error:
            self.is_open = False
            raise SerialException(f"device reports readiness to read but returned no data ({error})") from None

    def write(self, data) -> int:
        """Offer ``data``; returns how many bytes the device's RX buffer took."""
        try:
            return self._device().write(bytes(data))
        except DeviceDisconnected as error:
            self.is_open = False
            raise SerialException(f"write failed: {error}") from None

    def reset_input_buffer(self) -> None:
        """Discard replies that are already readable."""
        device = self._device()
        self._spill = b""
        device.take_output()

    def reset_output_buffer(self) -> None:
        """Nothing is buffered on the host side of the simulated wire."""

    def flush(self) -> None:
        """Writes are handed to the device immediately."""
