"""OctoPrint over its REST API: upload a G-code file, start it, follow it, cancel it.

Requests (OctoPrint 1.x, header ``X-Api-Key``):

- ``GET /api/version`` reachable and the key accepted; ``GET /api/job`` ``state`` is
  ``Operational`` when idle; ``GET /api/printerprofiles`` the current profile's ``volume``
  (width, depth, height in mm).
- ``POST /api/files/local`` multipart ``file`` with ``select=true`` and ``print=true``. OctoPrint
  stores the file even when it cannot start it (printer busy or offline) and answers 201 with
  ``effectivePrint: false``; that is a failure here. 409: the file is being printed.
- ``GET /api/job`` while it runs: ``state`` (``Printing``, ``Paused`` ...),
  ``progress.completion`` (%), ``progress.printTimeLeft`` (s), ``error``.
- when the state is back to ``Operational``: ``GET /api/files/local/NAME`` ``prints.last.success``
  tells a finished job from a cancelled or failed one (``prints.success + prints.failure``
  counts the ends, so a stale record from an earlier print is not mistaken for this one).
- ``POST /api/job {"command": "cancel"}`` cancels.

Example
-------
Making the client connects to nothing; ``printer.check(BedSize(250, 210, 220))`` asks the server
(the tests run it against a real OctoPrint). The key travels in a header, never in the label:

>>> from freeshell_fab.network.destination import parse_destination
>>> printer = OctoPrint(parse_destination("octoprint+https://octopi.local:8443", api_key="0123456789ABCDEF"))
>>> printer.label, printer.http.port, printer.http.tls, printer.http.headers
('octoprint+https://octopi.local:8443', 8443, True, {'X-Api-Key': '0123456789ABCDEF'})
"""

from __future__ import annotations

import time
from urllib.parse import quote

from freeshell_fab.errors import PrinterError
from freeshell_fab.network.destination import Destination
from freeshell_fab.network.http import UPLOAD_TIMEOUT_S, HttpClient, error_text
from freeshell_fab.network.remote import START_GRACE_S, RemotePrinter
from freeshell_fab.printers import BedSize, PrintFile, SendStatus

#: states of a printer that is not connected or in error: nothing can be printed
_DOWN = ("Offline", "Error", "Closed", "Offline after error", "Opening serial connection",
         "Detecting serial connection", "Connecting", "Unknown")


class OctoPrint(RemotePrinter):
    """One OctoPrint server."""

    suffixes = (".gcode", ".gco", ".g")

    def __init__(self, destination: Destination):
        self.label = destination.label
        key = destination.secret.get_secret_value() if destination.secret else ""
        self.http = HttpClient(self.label, destination.host, destination.port, destination.tls, {"X-Api-Key": key})
        self.remote_name: str | None = None
        self._ends_before = 0
        self._started_at = 0.0
        self._seen_running = False

    def check(self, bed: BedSize | None) -> str:
        version = self._get("/api/version")
        job = self._get("/api/job")
        state = job.get("state", "Unknown")
        if state in _DOWN or state.startswith(("Offline", "Error")):
            cause = f": {job['error']}" if job.get("error") else ""
            raise PrinterError(f"{self.label}: printer error: OctoPrint is not connected to a working printer "
                               f"(state {state}{cause}); connect it in OctoPrint's Connection panel")
        if state != "Operational":
            name = (job.get("job") or {}).get("file", {}).get("name") or "a job"
            done = (job.get("progress") or {}).get("completion")
            raise PrinterError(f"{self.label}: printer busy: {state} {name}"
                               + (f" ({done:.0f} % done)" if done is not None else ""))
        found = f"OctoPrint {version.get('server', '?')}, {state}"
        volume = self._volume()
        if volume is not None:
            found += f", bed {volume[0]:g} x {volume[1]:g} x {volume[2]:g} mm"
            if bed is not None and (volume[0] < bed.x_mm - 0.5 or volume[1] < bed.y_mm - 0.5):
                raise PrinterError(f"{self.label}: its printer profile's bed is {volume[0]:g} x {volume[1]:g} mm, "
                                   f"smaller than the {bed.x_mm:g} x {bed.y_mm:g} mm the G-code was made for; "
                                   "choose the matching --profile or fix the OctoPrint printer profile")
        return found

    def start(self, plate: PrintFile, data: bytes) -> str:
        name = plate.path.name
        self._ends_before = self._ends(name)
        status, body = self.http.request("POST", "/api/files/local", form={"select": "true", "print": "true"},
                                         file=(name, data), timeout_s=UPLOAD_TIMEOUT_S)
        if status == 409:
            raise PrinterError(f"{self.label}: printer busy: {error_text(body)} (HTTP 409)")
        if status not in (200, 201):
            raise PrinterError(f"{self.label}: upload of {name} refused: {error_text(body)} (HTTP {status})")
        stored = ((body or {}).get("files") or {}).get("local", {}).get("name", name)
        if not body.get("effectivePrint", False):
            raise PrinterError(f"{self.label}: printer busy: {stored} was uploaded but OctoPrint did not start it "
                               "(the printer is printing or not operational)")
        self.remote_name = stored
        self._started_at = time.monotonic()
        return stored

    def poll(self) -> SendStatus:
        job = self._get("/api/job")
        progress = job.get("progress") or {}
        status = SendStatus(state=job.get("state", "Unknown"), percent=float(progress.get("completion") or 0.0),
                              eta_s=progress.get("printTimeLeft"))
        if job.get("error"):
            status.state += f": {job['error']}"
        return status

    def outcome(self, status: SendStatus) -> str | None:
        state = status.state
        if state.startswith(_DOWN):
            return f"printer error: {state} while printing {self.remote_name}"
        if not state.startswith("Operational"):
            self._seen_running = True
            return None
        if self._ends(self.remote_name) == self._ends_before:  # not ended yet: just starting
            if self._seen_running or time.monotonic() - self._started_at > START_GRACE_S:
                return f"the print of {self.remote_name} stopped without a record of its end"
            return None
        last = self._get(f"/api/files/local/{quote(self.remote_name)}").get("prints", {}).get("last", {})
        return "completed" if last.get("success") else "cancelled"

    def cancel(self) -> None:
        self.http.request("POST", "/api/job", json_body={"command": "cancel"})

    def _ends(self, name: str) -> int:
        """How many prints of file ``name`` have ended (successes + failures), 0 if no such file."""
        status, body = self.http.request("GET", f"/api/files/local/{quote(name)}")
        if status == 404:
            return 0
        prints = (body or {}).get("prints") or {}
        return int(prints.get("success", 0)) + int(prints.get("failure", 0))

    def _volume(self) -> tuple[float, float, float] | None:
        profiles = (self._get("/api/printerprofiles").get("profiles") or {}).values()
        current = next((p for p in profiles if p.get("current")), None)
        volume = (current or {}).get("volume")
        if not volume:
            return None
        return float(volume["width"]), float(volume["depth"]), float(volume["height"])

    def _get(self, path: str) -> dict:
        status, body = self.http.request("GET", path)
        if status != 200 or not isinstance(body, dict):
            raise PrinterError(f"{self.label}: GET {path} answered HTTP {status}: {error_text(body)}")
        return body
