"""Serve the mock Marlin on a pseudo-terminal: a real serial device for any host program.

``python -m freeshell_fab.hardware_mocks.marlin --pty [--speed K] [--options QUERY] [--journal FILE]`` prints the
device path (``/dev/pts/N``) and serves until SIGINT or SIGTERM. The simulated clock follows the
real one times ``speed``; periodic messages (``wait``, ``busy:``, temperature reports) come at
most every :data:`CHATTER_REAL_S` real seconds whatever the speed, so a fast clock cannot flood
the host. The journal file gets one JSON line ``[line number or null, command]`` per executed
command as it runs, so it is complete however the server ends.

The host may close and reopen the device: opening it resets the board, as the DTR line of a USB
serial adapter does (``start`` is printed), which is how a user cures a hung printer; the server
says on stderr when the host opened and closed it. A
``disconnect`` fault ends :func:`serve_pty` (its caller closes the master, so the host's next
read or write fails, as when the cable is pulled).

Example (a thread serving a device, the host in the same process)
------------------------------------------------------------------
>>> with PtyPrinter(MarlinDevice(MarlinConfig.from_query("advanced_ok=1")), speed=50) as printer:
...     stream_gcode(["G28", "G1 X10"], port=printer.path).completed
True
"""

from __future__ import annotations

import errno
import os
import select
import threading
import time

from .marlin import DeviceDisconnected, MarlinConfig, MarlinDevice

CHATTER_REAL_S = 0.05  # least real time between two periodic messages of one kind


def open_pty() -> tuple[int, str]:
    """A pseudo-terminal in raw mode: ``(master fd, slave path)``.

    Raw mode comes first: a fresh pty echoes and translates CR/LF, which would leak into the
    stream before the host even opened it. The slave side is closed again, so the master sees
    when a host opens and closes the device."""
    import tty

    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    os.close(slave)
    return master, path


def serve_pty(device: MarlinDevice, master: int, speed: float = 1.0, stop=None, poll_s: float = 0.002,
              on_host=None) -> str:
    """Serve ``device`` on the pty ``master`` until ``stop`` (a threading.Event) is set.

    Returns why it ended: ``"stopped"``, or ``"disconnected"`` after a ``disconnect`` fault.
    Bytes the device's RX buffer cannot take yet wait here; replies the pty cannot take yet wait
    too and go out in order (a reply is never lost because the host reads slowly). ``on_host``
    is called with True when a host opened the device (the board was reset), False when it
    closed it; a host that reopens the device must wait for the False to be sure of the reset."""
    os.set_blocking(master, False)
    device.chatter_floor_s = max(device.chatter_floor_s, CHATTER_REAL_S * speed)
    poller = select.poll()
    t0, sim0 = time.monotonic(), device.now
    host_open = False
    inbound = b""
    outbound = bytearray()
    while stop is None or not stop.is_set():
        poller.register(master, select.POLLIN | (select.POLLOUT if outbound else 0))
        # wake for the host's bytes, or when the device has something to do (a reply's latency,
        # a byte's time on the simulated wire), at the latest after poll_s
        due_s = (device.next_event() - device.now) / speed if device.connected else poll_s
        events = poller.poll(min(max(due_s, 0.0), poll_s) * 1000.0)
        flags = events[0][1] if events else 0
        if flags & select.POLLHUP:  # no host has the device open
            if host_open:
                host_open, inbound = False, b""
                outbound.clear()
                if on_host is not None:
                    on_host(False)
            time.sleep(poll_s)  # POLLHUP stays set: do not spin
        elif not host_open:
            host_open = True
            device.connect()  # opening the port resets the board, like DTR
            if on_host is not None:
                on_host(True)
        if host_open and flags & select.POLLIN:
            try:
                inbound += os.read(master, 4096)
            except OSError as error:
                if error.errno not in (errno.EIO, errno.EAGAIN):
                    raise
        try:
            device.run_until(sim0 + (time.monotonic() - t0) * speed)
            if inbound:
                inbound = inbound[device.write(inbound):]
        except DeviceDisconnected:
            return "disconnected"
        if host_open and not device.connected:
            return "disconnected"
        replies = device.take_output()
        if host_open:
            outbound += replies
        if outbound:
            try:
                del outbound[:os.write(master, outbound)]
            except OSError as error:
                if error.errno not in (errno.EIO, errno.EAGAIN):
                    raise
    return "stopped"


class PtyPrinter:
    """``device`` served on a fresh pty by a thread: a context manager whose ``path`` a host
    opens. ``ended`` says why serving stopped (``"disconnected"``: the master is then closed at
    once, so the host's port fails, as when a cable is pulled)."""

    def __init__(self, device: MarlinDevice, speed: float = 1.0) -> None:
        self.device, self.speed = device, speed
        self.master, self.path = open_pty()
        self.ended: str | None = None
        self.closed_by_host = threading.Event()  # set each time the host closed the device
        self._stop = threading.Event()
        self._closed = False
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._serve, name=f"mock printer {self.path}", daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        self.ended = serve_pty(self.device, self.master, self.speed, self._stop, on_host=self._on_host)
        if self.ended == "disconnected":
            self._close_master()

    def _on_host(self, opened: bool) -> None:
        if opened:
            self.closed_by_host.clear()
        else:
            self.closed_by_host.set()

    def _close_master(self) -> None:
        with self._lock:
            if not self._closed:
                self._closed = True
                os.close(self.master)

    def close(self, timeout_s: float = 10.0) -> None:
        """Stop serving (waiting at most ``timeout_s`` for the thread) and remove the pty."""
        self._stop.set()
        self._thread.join(timeout_s)
        self._close_master()

    def __enter__(self) -> "PtyPrinter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def main(argv: list[str] | None = None) -> int:
    """``python -m freeshell_fab.hardware_mocks.marlin --pty [--speed K] [--options QUERY] [--journal FILE]``."""
    import argparse
    import json
    import signal
    import sys

    parser = argparse.ArgumentParser(prog="python -m freeshell_fab.hardware_mocks.marlin",
                                     description="Serve the mock Marlin printer on a pseudo-terminal.")
    parser.add_argument("--pty", action="store_true", required=True, help="serve the mock on a pseudo-terminal")
    parser.add_argument("--speed", type=float, default=1.0, help="simulated seconds per real second")
    parser.add_argument("--options", default="", help="mock options as a URL query, e.g. advanced_ok=1&style=2.0")
    parser.add_argument("--journal", help="write each executed command here as it runs (JSON lines)")
    args = parser.parse_args(argv)
    try:
        device = MarlinDevice(MarlinConfig.from_query(args.options))
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    journal = open(args.journal, "w", buffering=1) if args.journal else None  # line-buffered: on disk per command
    if journal is not None:
        device.journal_sink = lambda n, text: journal.write(json.dumps([n, text]) + "\n")
    master, path = open_pty()
    print(path, flush=True)

    def end(signum, frame):
        raise SystemExit(0)

    # SIGINT too: a server started in the background by a script inherits it ignored, and would
    # then never stop on it
    for signum in (signal.SIGTERM, signal.SIGHUP, signal.SIGINT):
        signal.signal(signum, end)
    how = "stopped"

    def on_host(opened: bool) -> None:
        print("the host opened the device: board reset" if opened else "the host closed the device",
              file=sys.stderr, flush=True)

    try:
        how = serve_pty(device, master, speed=args.speed, on_host=on_host)
    except SystemExit:
        pass
    finally:
        os.close(master)
        if journal is not None:
            journal.close()
    fired = {kind: count for kind, count in device.faults.counts.items() if count}
    print(f"mock printer {how}: {len(device.journal)} commands executed, {len(device.unknown)} unknown, "
          f"faults {json.dumps(fired)}", file=sys.stderr)
    return 0
