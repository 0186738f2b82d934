"""Moonraker (the API server in front of Klipper): upload a G-code file, start it, follow it.

Requests (Moonraker's HTTP API; answers are ``{"result": ...}`` or ``{"error": {"message": ...}}``;
optional header ``X-Api-Key``):

- ``GET /server/info`` ``klippy_state`` is ``ready`` when Klipper runs;
- ``GET /printer/objects/query?print_stats&virtual_sdcard&toolhead``: ``print_stats.state``
  (standby, printing, paused, complete, cancelled, error), ``print_stats.message``,
  ``print_stats.filename``, ``print_stats.print_duration`` (s), ``print_stats.info``
  (``current_layer``, ``total_layer``), ``virtual_sdcard.progress`` (0..1),
  ``toolhead.axis_maximum`` (mm, the bed);
- ``POST /server/files/upload`` multipart ``file``, ``root=gcodes``, ``print=true``,
  ``checksum`` (SHA-256: Moonraker answers 422 when the bytes it stored differ); the answer's
  ``print_started`` says whether Klipper took the job;
- ``POST /printer/print/cancel``.

Example
-------
Making the client connects to nothing; ``printer.check(BedSize(250, 210, 220))`` asks the server
(the tests run it against a real Moonraker):

>>> from freeshell_fab.network.destination import parse_destination
>>> printer = Moonraker(parse_destination("moonraker://voron.local", env={}))   # no key: [authorization] off
>>> printer.label, printer.http.port, printer.http.headers, printer.suffixes
('moonraker://voron.local', 7125, {}, ('.gcode', '.gco', '.g'))
"""

from __future__ import annotations

import hashlib
import time

from freeshell_fab.errors import PrinterError
from freeshell_fab.network.destination import Destination
from freeshell_fab.network.http import UPLOAD_TIMEOUT_S, HttpClient, error_text
from freeshell_fab.network.remote import START_GRACE_S, RemotePrinter
from freeshell_fab.printers import BedSize, PrintFile, SendStatus

_QUERY = "/printer/objects/query?print_stats&virtual_sdcard&toolhead"


class Moonraker(RemotePrinter):
    """One Moonraker server."""

    suffixes = (".gcode", ".gco", ".g")

    def __init__(self, destination: Destination):
        self.label = destination.label
        headers = {"X-Api-Key": destination.secret.get_secret_value()} if destination.secret else {}
        self.http = HttpClient(self.label, destination.host, destination.port, destination.tls, headers)
        self.remote_name: str | None = None
        self._started_at = 0.0
        self._seen_running = False
        self._last_stats: dict = {}  # print_stats of the last poll

    def check(self, bed: BedSize | None) -> str:
        info = self._get("/server/info")
        if info.get("klippy_state") != "ready":
            raise PrinterError(f"{self.label}: printer error: Klipper is {info.get('klippy_state', 'unknown')} "
                               "(Moonraker answers, Klipper does not: check the printer and klippy.log)")
        status = self._get(_QUERY).get("status", {})
        stats = status.get("print_stats", {})
        state = stats.get("state", "unknown")
        if state in ("printing", "paused"):
            done = 100.0 * float(status.get("virtual_sdcard", {}).get("progress") or 0.0)
            raise PrinterError(f"{self.label}: printer busy: {state} {stats.get('filename') or 'a job'} ({done:.0f} % done)")
        found = f"Klipper ready, {state}"
        if state == "error":  # the last print ended in an error; Klipper itself is ready for the next
            found += f" (the last print stopped: {stats.get('message') or 'error'})"
        maximum = status.get("toolhead", {}).get("axis_maximum")
        if maximum:
            found += f", bed {maximum[0]:g} x {maximum[1]:g} x {maximum[2]:g} mm"
            if bed is not None and (maximum[0] < bed.x_mm - 0.5 or maximum[1] < bed.y_mm - 0.5):
                raise PrinterError(f"{self.label}: Klipper's axes end at {maximum[0]:g} x {maximum[1]:g} mm, short of the "
                                   f"{bed.x_mm:g} x {bed.y_mm:g} mm bed the G-code was made for; choose the matching --profile")
        return found

    def start(self, plate: PrintFile, data: bytes) -> str:
        name = plate.path.name
        status, body = self.http.request(
            "POST", "/server/files/upload", file=(name, data), timeout_s=UPLOAD_TIMEOUT_S,
            form={"root": "gcodes", "print": "true", "checksum": hashlib.sha256(data).hexdigest()})
        if status == 422:
            raise PrinterError(f"{self.label}: the upload of {name} arrived damaged (checksum mismatch, HTTP 422)")
        if status not in (200, 201):
            raise PrinterError(f"{self.label}: upload of {name} refused: {error_text(body)} (HTTP {status})")
        result = body.get("result", body) if isinstance(body, dict) else {}
        if not result.get("print_started"):
            queued = " (queued in Moonraker's job queue instead)" if result.get("print_queued") else ""
            raise PrinterError(f"{self.label}: printer busy: {name} was uploaded but Klipper did not start it{queued}")
        self.remote_name = (result.get("item") or {}).get("path", name)
        self._started_at = time.monotonic()
        return self.remote_name

    def poll(self) -> SendStatus:
        status = self._get(_QUERY).get("status", {})
        stats = status.get("print_stats", {})
        progress = float(status.get("virtual_sdcard", {}).get("progress") or 0.0)
        elapsed = float(stats.get("print_duration") or 0.0)
        eta = elapsed / progress - elapsed if 0.0 < progress < 1.0 else (0.0 if progress >= 1.0 else None)
        info = stats.get("info") or {}
        state = stats.get("state", "unknown")
        self._last_stats = stats
        return SendStatus(state=state, percent=100.0 * progress, eta_s=eta,
                            layer=info.get("current_layer"), layers=info.get("total_layer"))

    def outcome(self, status: SendStatus) -> str | None:
        stats = self._last_stats
        ours = stats.get("filename") == self.remote_name
        if status.state in ("printing", "paused"):
            self._seen_running = self._seen_running or ours
            return None
        if ours and status.state == "complete":
            return "completed"
        if ours and status.state == "cancelled":
            return "cancelled"
        if ours and status.state == "error":
            return f"printer error: {stats.get('message') or 'Klipper stopped the print'}"
        if self._seen_running or time.monotonic() - self._started_at > START_GRACE_S:
            return f"the print of {self.remote_name} stopped (state {status.state})"
        return None

    def cancel(self) -> None:
        self.http.request("POST", "/printer/print/cancel")

    def _get(self, path: str) -> dict:
        status, body = self.http.request("GET", path)
        if status != 200 or not isinstance(body, dict):
            raise PrinterError(f"{self.label}: GET {path.split('?')[0]} answered HTTP {status}: {error_text(body)}")
        return body.get("result", body)
