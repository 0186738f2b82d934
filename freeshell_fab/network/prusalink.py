"""PrusaLink, the HTTP API of Prusa printers: upload a G-code file, start it, follow it, pause it.

The same API (v1) is served by the printer itself (MK4, MK3.9, MINI, XL, Core One firmware: storage
``usb``, HTTP digest without ``qop``, realm ``Printer API``) and by Prusa's Python PrusaLink for an
MK3S on a Raspberry Pi (storage ``local``, digest with ``qop=auth``, realm ``Administrator``).

==============================================  ===================================================
``GET /api/version``                            ``server``, ``text``, ``firmware``
``GET /api/v1/info``                            ``nozzle_diameter``, ``serial``, ``name``
``GET /api/v1/storage``                         ``storage_list``: the first ``available`` one that
                                                is not ``read_only`` takes uploads (its ``path``)
``PUT /api/v1/files/<storage>/<name>``          the raw file: ``Content-Length``, ``Content-Type:
                                                text/x.gcode``, ``Overwrite: ?1``, and
                                                ``Print-After-Upload: ?1`` to start it; 201
``POST /api/v1/files/<storage>/<name>``         start an uploaded file; 204 (404 for a moment
                                                right after its upload: retried)
``GET /api/v1/status``                          ``printer.state`` (IDLE, BUSY, PRINTING, PAUSED,
                                                FINISHED, STOPPED, ERROR, ATTENTION; the Python
                                                server adds READY), temperatures; ``job`` while
                                                there is one: ``id``, ``progress`` (%),
                                                ``time_remaining``, ``time_printing`` (s)
``PUT /api/v1/job/<id>/pause`` | ``/resume``    204; 409 in the wrong state, 404 for another id
``DELETE /api/v1/job/<id>``                     cancel the job; 204
==============================================  ===================================================

Authentication: the API key in ``X-Api-Key``, or the user (``maker``) and password by HTTP
digest (:class:`~freeshell_fab.network.http.DigestAuth`). Every failure is one
:class:`~freeshell_fab.errors.PrinterError` line that starts with the printer's label and ends
with the HTTP status (:func:`refusal`); neither the key nor the password is ever in it.

Example
-------
Usage (``key`` and ``data`` are yours)::

    printer = PrusaLink("prusalink://192.168.1.50", "192.168.1.50", 80, api_key=key)
    printer.check()                       # 'PrusaLink 2.1.2 (firmware 6.1.3), IDLE, storage usb'
    printer.upload("plate.gcode", data, print_after=True)   # '/usb/plate.gcode'
    printer.status().state                # 'PRINTING'

The one line of a refusal:

>>> print(refusal("prusalink://192.168.1.50", 507, None, "upload of plate.gcode"))
prusalink://192.168.1.50: upload of plate.gcode refused: the printer's storage is full; free space on its USB drive (HTTP 507)
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any
from urllib.parse import quote

from freeshell_fab.errors import PrinterError
from freeshell_fab.network.http import TIMEOUT_S, UPLOAD_TIMEOUT_S, DigestAuth, HttpClient, error_text
from freeshell_fab.network.remote import START_GRACE_S, RemotePrinter
from freeshell_fab.printers import BedSize, PrintFile, SendStatus

if TYPE_CHECKING:
    from freeshell_fab.network.destination import Destination

USERNAME = "maker"
#: states in which the printer takes a new job (FINISHED and STOPPED wait for the bed to be cleared
#: on the firmware; the Python server takes a new job about 11 s after them)
READY_STATES = ("IDLE", "READY", "FINISHED", "STOPPED")
#: states of a job that goes on (ATTENTION: it waits for the user at the printer, e.g. filament)
_RUNNING = ("PRINTING", "PAUSED", "BUSY", "ATTENTION")
#: how long a start retries a 404 right after the upload (the server's file list lags behind)
START_RETRY_S = 2.0
#: how long a start waits for a printer that has just FINISHED or STOPPED to take a new job
START_WAIT_S = 30.0
RETRY_PAUSE_S = 0.2


@dataclass
class PrusaStatus:
    """``GET /api/v1/status``: the printer's state, temperatures (C) and the job, when there is one
    (id, progress in %, seconds remaining and printing so far)."""

    state: str
    temp_nozzle: float | None = None
    target_nozzle: float | None = None
    temp_bed: float | None = None
    target_bed: float | None = None
    job_id: int | None = None
    progress: float | None = None
    time_remaining_s: float | None = None
    time_printing_s: float | None = None

    @classmethod
    def from_json(cls, body: dict) -> "PrusaStatus":
        printer, job = body.get("printer") or {}, body.get("job") or {}
        return cls(state=str(printer.get("state", "UNKNOWN")), temp_nozzle=printer.get("temp_nozzle"),
                   target_nozzle=printer.get("target_nozzle"), temp_bed=printer.get("temp_bed"),
                   target_bed=printer.get("target_bed"), job_id=job.get("id"), progress=job.get("progress"),
                   time_remaining_s=job.get("time_remaining"), time_printing_s=job.get("time_printing"))


def refusal(label: str, status: int, body: Any, what: str) -> PrinterError:
    """One line for an HTTP error status of PrusaLink; ``what`` names the request
    (``upload of plate.gcode``, ``start of plate.gcode``, ``pause of job 7``, ``GET /api/v1/status``)."""
    words = error_text(body) if body else ""
    said = f": {words}" if words else ""
    if status == 409:
        text = f"printer busy: {what} refused{said}"
    elif status == 415:
        text = f"{what} refused: the printer takes only G-code files (.gcode, .bgcode)"
    elif status == 422:
        text = f"{what} refused: the printer does not accept that file name{said}"
    elif status == 507:
        text = f"{what} refused: the printer's storage is full; free space on its USB drive"
    elif status == 400:
        text = f"{what} refused as malformed or incomplete{said}"
    elif status == 404:
        text = f"{what}: not found on the printer{said}"
    elif status == 503:
        text = ("PrusaLink answers but its printer is not connected yet; wait a moment, or check the "
                "printer and its USB cable")
    else:
        text = f"{what} answered HTTP {status}{said}"
    return PrinterError(f"{label}: {text} (HTTP {status})")


class PrusaLink:
    """One PrusaLink server (a printer's own, or the Python one), by API key or user and password.

    ``label`` names it in every message (a URL without credentials). The storage that takes
    uploads is read once from the server (:meth:`storage`)."""

    def __init__(self, label: str, host: str, port: int, tls: bool = False, api_key: str | None = None,
                 password: str | None = None, username: str = USERNAME, timeout_s: float = TIMEOUT_S):
        if not api_key and not password:
            raise ValueError("PrusaLink needs an API key or a password")
        self.label = label
        headers = {"Accept": "application/json"}
        digest = None
        if api_key:
            headers["X-Api-Key"] = api_key
        else:
            digest = DigestAuth(username, password)
        hint = "check --api-key" if api_key else f"check the password of user {username}"
        self.http = HttpClient(label, host, port, tls, headers, timeout_s=timeout_s, digest=digest, refused_hint=hint)
        self._storage: str | None = None

    # -- reading ----------------------------------------------------------------------------
    def version(self) -> dict:
        """``GET /api/version`` (``server``, ``text``, ``firmware`` ...)."""
        return self._get("/api/version")

    def info(self) -> dict:
        """``GET /api/v1/info`` (``nozzle_diameter``, ``serial`` ...)."""
        return self._get("/api/v1/info")

    def status(self) -> PrusaStatus:
        """``GET /api/v1/status`` as a :class:`PrusaStatus`."""
        return PrusaStatus.from_json(self._get("/api/v1/status"))

    def storage(self) -> str:
        """The name of the storage that takes uploads (``usb`` on the firmware, ``local`` on the
        Python server): the first available, writable one of ``GET /api/v1/storage``."""
        if self._storage is None:
            listing = self._get("/api/v1/storage").get("storage_list") or []
            usable = [s for s in listing if s.get("available", True) and not s.get("read_only", False)]
            if not usable:
                names = ", ".join(str(s.get("path", "?")) for s in listing) or "none"
                raise PrinterError(f"{self.label}: no storage takes uploads (storages: {names}); "
                                   "insert the printer's USB drive")
            self._storage = str(usable[0].get("path", "")).strip("/")
        return self._storage

    def check(self) -> str:
        """Raise PrinterError unless the printer is reachable, the credential accepted and it is
        ready for a job (:data:`READY_STATES`); returns what was found, one line."""
        version = self.version()
        state = self.status().state
        if state not in READY_STATES:
            raise PrinterError(f"{self.label}: printer busy: its state is {state}"
                               + ("; clear it on the printer's screen" if state in ("ERROR", "ATTENTION") else ""))
        firmware = f" (firmware {version['firmware']})" if version.get("firmware") else ""
        return f"PrusaLink {version.get('server', '?')}{firmware}, {state}, storage {self.storage()}"

    # -- jobs -------------------------------------------------------------------------------
    def upload(self, name: str, data: bytes, print_after: bool = False, overwrite: bool = True) -> str:
        """``PUT`` the file as ``name`` on :meth:`storage` (started at once with ``print_after``);
        returns its path on the printer, ``/<storage>/<name>``."""
        headers = {"Content-Type": "text/x.gcode", "Content-Length": str(len(data))}
        if overwrite:
            headers["Overwrite"] = "?1"
        if print_after:
            headers["Print-After-Upload"] = "?1"
        path = self._file_path(name)
        status, body = self.http.request("PUT", path, body=data, headers=headers, timeout_s=UPLOAD_TIMEOUT_S)
        if status not in (200, 201, 204):
            raise refusal(self.label, status, body, f"upload of {name}")
        return f"/{self.storage()}/{name}"

    def start(self, name: str, retry_s: float = START_RETRY_S, wait_s: float = START_WAIT_S) -> None:
        """Start the uploaded file ``name``: ``POST`` to its path. A 404 is retried for ``retry_s``
        (the upload's file may not be listed yet); a 409 for ``wait_s`` while the printer has just
        FINISHED or STOPPED its last job (it takes the next one a few seconds later)."""
        path, began = self._file_path(name), time.monotonic()
        while True:
            status, body = self.http.request("POST", path)
            if status in (200, 201, 204):
                return
            waited = time.monotonic() - began
            if not ((status == 404 and waited < retry_s)
                    or (status == 409 and waited < wait_s and self.status().state in ("FINISHED", "STOPPED"))):
                raise refusal(self.label, status, body, f"start of {name}")
            time.sleep(RETRY_PAUSE_S)

    def pause(self, job_id: int) -> None:
        """Pause job ``job_id`` (the ``job.id`` of :meth:`status`)."""
        self._job("PUT", f"/api/v1/job/{job_id}/pause", f"pause of job {job_id}")

    def resume(self, job_id: int) -> None:
        """Resume the paused job ``job_id``."""
        self._job("PUT", f"/api/v1/job/{job_id}/resume", f"resume of job {job_id}")

    def cancel(self, job_id: int) -> None:
        """Cancel (stop) job ``job_id``."""
        self._job("DELETE", f"/api/v1/job/{job_id}", f"cancel of job {job_id}")

    # -- plumbing ---------------------------------------------------------------------------
    def _file_path(self, name: str) -> str:
        return f"/api/v1/files/{quote(self.storage())}/{quote(name)}"

    def _job(self, method: str, path: str, what: str) -> None:
        status, body = self.http.request(method, path)
        if status not in (200, 204):
            raise refusal(self.label, status, body, what)

    def _get(self, path: str) -> dict:
        status, body = self.http.request("GET", path)
        if status != 200 or not isinstance(body, dict):
            raise refusal(self.label, status, body, f"GET {path}")
        return body


class PrusaLinkPrinter(RemotePrinter):
    """A ``prusalink://`` destination as a :class:`~freeshell_fab.network.remote.RemotePrinter`:
    check (:meth:`PrusaLink.check`), upload and start (one request with ``print_after=1``, else an
    upload then a start, which waits out a printer that has just finished), follow the job by its
    id to FINISHED (completed), STOPPED (cancelled) or ERROR, and cancel it."""

    suffixes = (".gcode", ".bgcode")

    def __init__(self, destination: "Destination"):
        self.label = destination.label
        key = destination.secret.get_secret_value() if destination.secret else None
        password = destination.password.get_secret_value() if destination.password else None
        self.client = PrusaLink(self.label, destination.host, destination.port, destination.tls, api_key=key,
                                password=password, username=destination.options["user"])
        self.print_after = destination.flag("print_after")
        self.remote_name: str | None = None
        self._earlier_job: int | None = None  # the job the printer reported before ours started
        self.job_id: int | None = None  # ours, once the printer reports it
        self._last: PrusaStatus | None = None
        self._started_at = 0.0

    def check(self, bed: BedSize | None) -> str:
        """Reachable, the credential accepted, ready for a job (PrusaLink does not report its bed)."""
        return self.client.check()

    def start(self, plate: PrintFile, data: bytes) -> str:
        name = plate.path.name
        self._earlier_job = self.client.status().job_id
        self.remote_name = self.client.upload(name, data, print_after=self.print_after)
        if not self.print_after:
            self.client.start(name)
        self._started_at = time.monotonic()
        return self.remote_name

    def poll(self) -> SendStatus:
        status = self._last = self.client.status()
        if status.job_id is not None and status.job_id != self._earlier_job and status.state in _RUNNING:
            self.job_id = status.job_id
        temperatures = {name: (current, target) for name, current, target in
                        (("T", status.temp_nozzle, status.target_nozzle), ("B", status.temp_bed, status.target_bed))
                        if current is not None}
        done = status.state == "FINISHED" and self.job_id is not None and status.progress is None
        return SendStatus(state=status.state, percent=100.0 if done else float(status.progress or 0.0),
                          eta_s=status.time_remaining_s, temperatures=temperatures)

    def outcome(self, status: SendStatus) -> str | None:
        # ours: the job seen running since the start, still reported or (the Python server, once
        # the job ended) no longer listed; fresh: a new job id ended before a poll saw it run
        last = self._last.job_id if self._last is not None else None
        ours = self.job_id is not None and last in (None, self.job_id)
        fresh = last not in (None, self._earlier_job)
        if status.state in _RUNNING:
            return None
        if (ours or fresh) and status.state == "FINISHED":
            return "completed"
        if (ours or fresh) and status.state == "STOPPED":
            return "cancelled"
        if status.state == "ERROR":
            return f"printer error: the printer is in ERROR while printing {self.remote_name}; see its screen"
        if self.job_id is not None or time.monotonic() - self._started_at > START_GRACE_S:
            return f"the print of {self.remote_name} stopped (state {status.state})"
        return None

    def cancel(self) -> None:
        job = self.job_id if self.job_id is not None else self.client.status().job_id
        if job is not None:
            self.client.cancel(job)
