"""Simulated hardware for tests, benchmarks and the embedded default printer (``mock://``).

Importing this package registers the ``mock://`` pyserial URL scheme
(:mod:`.protocol_mock`), so ``serial.serial_for_url("mock://?advanced_ok=1")``
opens a simulated Marlin printer (:mod:`.marlin`).
"""

from __future__ import annotations


def register() -> None:
    """Make pyserial resolve ``mock://`` URLs to :mod:`.protocol_mock` (idempotent)."""
    import serial

    if __name__ not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append(__name__)


register()
