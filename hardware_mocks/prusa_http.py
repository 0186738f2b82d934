"""A small stand-in for the PrusaLink HTTP API of Prusa's printer firmware (MK4, MK3.9, MINI, XL).

The firmware serves PrusaLink itself (no Raspberry Pi); this server answers as it does where it
differs from Prusa's Python server (:mod:`.prusalink`): the storage is ``usb``, the
HTTP digest is the old form without ``qop`` (realm ``Printer API``, a nonce that goes stale after
a few uses), and the upload's errors are the firmware's: 409 (the file exists, the printer is busy),
415 (not a G-code file name), 422 (a bad file name), 507 (the USB drive is full), 400 (fewer bytes
than ``Content-Length``), 404 (no such storage, file or job), 401 (a wrong key or password), 503
(``unavailable``). A started job runs for ``print_s`` real seconds, then is FINISHED.

Threaded ``http.server`` on 127.0.0.1 for fast tests; ``requests`` records what came in (method,
path, headers), ``files`` what was stored.

Example
-------
>>> with FirmwareServer(api_key="k") as server:
...     server.state(), server.url.startswith("prusalink://127.0.0.1:")
('IDLE', True)
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from urllib.parse import unquote

REALM = "Printer API"
GCODE_SUFFIXES = (".gcode", ".bgcode", ".gco", ".g")
_BAD_NAME = re.compile(r'[\\:*?"<>|]|^\.|\.\.')


def _md5(text: str) -> str:
    return hashlib.md5(text.encode()).hexdigest()


class FirmwareServer:
    """The firmware-style PrusaLink server; a context manager that serves on a free port.

    ``api_key`` and/or ``password`` (user ``maker``) are accepted; ``free_bytes`` bounds the USB
    drive; ``nonce_uses`` is how many requests a nonce answers before it is stale; ``delay_s``
    holds every answer (for timeouts); ``list_lag_s`` hides a fresh upload from a start for that
    long; ``unavailable`` answers 503 to everything."""

    def __init__(self, api_key: str | None = None, password: str | None = None, free_bytes: int = 10**9,
                 print_s: float = 0.5, nonce_uses: int = 5, delay_s: float = 0.0, list_lag_s: float = 0.0,
                 unavailable: bool = False):
        self.api_key, self.password = api_key, password
        self.free_bytes, self.print_s, self.nonce_uses = free_bytes, print_s, nonce_uses
        self.delay_s, self.list_lag_s, self.unavailable = delay_s, list_lag_s, unavailable
        self.files: dict[str, bytes] = {}
        self._listed_at: dict[str, float] = {}
        self.requests: list[tuple[str, str, dict]] = []
        self.job_id = 0
        self.job: dict | None = None  # {"id", "name", "started", "paused_at", "paused_s", "end"}
        self._nonce, self._nonce_left = "", 0
        self._lock = threading.Lock()
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):  # quiet
                pass

            def _answer(self):
                server.handle(self)

            do_GET = do_PUT = do_POST = do_DELETE = _answer

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.port = self.httpd.server_address[1]
        self._thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)

    @property
    def url(self) -> str:
        return f"prusalink://127.0.0.1:{self.port}"

    def __enter__(self) -> "FirmwareServer":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()

    # -- the printer ------------------------------------------------------------------------
    def state(self) -> str:
        """IDLE, PRINTING, PAUSED, FINISHED or STOPPED (a job's end is seen when asked)."""
        job = self.job
        if job is None:
            return "IDLE"
        if job.get("end"):
            return job["end"]
        if job["paused_at"] is not None:
            return "PAUSED"
        if time.monotonic() - job["started"] - job["paused_s"] >= self.print_s:
            job["end"] = "FINISHED"
            return "FINISHED"
        return "PRINTING"

    def _start(self, name: str) -> None:
        self.job_id += 1
        self.job = {"id": self.job_id, "name": name, "started": time.monotonic(), "paused_at": None, "paused_s": 0.0}

    # -- HTTP -------------------------------------------------------------------------------
    def handle(self, request: BaseHTTPRequestHandler) -> None:
        headers = {k.lower(): v for k, v in request.headers.items()}
        self.requests.append((request.command, request.path, headers))
        length = int(headers.get("content-length") or 0)
        if self.delay_s:
            time.sleep(self.delay_s)
        with self._lock:
            status, body, extra = self._route(request, headers, length)
        data = json.dumps(body).encode() if body is not None else b""
        request.send_response(status)
        for key, value in extra.items():
            request.send_header(key, value)
        if data:
            request.send_header("Content-Type", "application/json")
        request.send_header("Content-Length", str(len(data)))
        request.end_headers()
        request.wfile.write(data)

    def _authorized(self, request, headers) -> tuple[bool, bool]:
        """(authorized, stale nonce)."""
        if "x-api-key" in headers:
            return headers["x-api-key"] == self.api_key and self.api_key is not None, False
        auth = headers.get("authorization", "")
        if not auth.startswith("Digest ") or self.password is None:
            return False, False
        fields = dict(re.findall(r'(\w+)="?([^",]*)"?', auth[7:]))
        if fields.get("nonce") != self._nonce or self._nonce_left <= 0:
            return False, True
        self._nonce_left -= 1
        ha1 = _md5(f"maker:{REALM}:{self.password}")
        ha2 = _md5(f"{request.command}:{fields.get('uri', '')}")
        expected = _md5(f"{ha1}:{self._nonce}:{ha2}")
        good = fields.get("username") == "maker" and fields.get("response") == expected and "qop" not in fields
        return good, False

    def _route(self, request, headers, length):
        if self.unavailable:
            return 503, {"title": "Service Unavailable"}, {}
        ok, stale = self._authorized(request, headers)
        if not ok:
            if length:
                request.rfile.read(length)
            self._nonce, self._nonce_left = os.urandom(8).hex(), self.nonce_uses
            challenge = f'Digest realm="{REALM}", nonce="{self._nonce}", stale={"true" if stale else "false"}'
            return 401, None, {"WWW-Authenticate": challenge}
        method, path = request.command, unquote(request.path)
        if method == "GET" and path == "/api/version":
            return 200, {"api": "2.0.0", "server": "2.1.2", "original": "PrusaLink", "text": "PrusaLink",
                         "firmware": "6.1.3+8300"}, {}
        if method == "GET" and path == "/api/v1/info":
            return 200, {"nozzle_diameter": 0.4, "serial": "10589-3742441632000001", "hostname": "mk4"}, {}
        if method == "GET" and path == "/api/v1/storage":
            return 200, {"storage_list": [{"path": "/usb", "name": "usb", "type": "USB", "read_only": False,
                                           "available": True, "free_space": self.free_bytes}]}, {}
        if method == "GET" and path == "/api/v1/status":
            return 200, self._status(), {}
        m = re.fullmatch(r"/api/v1/files/([^/]+)/(.+)", path)
        if m:
            return self._file(request, method, headers, length, m.group(1), m.group(2))
        m = re.fullmatch(r"/api/v1/job/(\d+)(?:/(pause|resume))?", path)
        if m and ((method == "PUT" and m.group(2)) or (method == "DELETE" and not m.group(2))):
            return self._control(int(m.group(1)), m.group(2) or "stop")
        return 404, {"title": "Not Found"}, {}

    def _status(self) -> dict:
        state = self.state()
        status = {"printer": {"state": state, "temp_nozzle": 215.0, "target_nozzle": 215.0, "temp_bed": 60.0,
                              "target_bed": 60.0},
                  "storage": {"path": "/usb/", "name": "usb", "read_only": False}}
        if self.job is not None:
            done = min(1.0, (time.monotonic() - self.job["started"] - self.job["paused_s"]) / self.print_s)
            status["job"] = {"id": self.job["id"], "progress": 100.0 if state == "FINISHED" else round(100 * done, 1),
                             "time_remaining": max(0, round(self.print_s * (1 - done))), "time_printing": 1}
        return status

    def _file(self, request, method, headers, length, storage, name):
        if method == "PUT":
            data = request.rfile.read(length) if length else b""
            if storage != "usb":
                return 404, {"title": "Storage not found"}, {}
            if _BAD_NAME.search(name):
                return 422, {"title": "Unprocessable Entity", "message": "Invalid file name"}, {}
            if not name.lower().endswith(GCODE_SUFFIXES):
                return 415, {"title": "Unsupported Media Type"}, {}
            if "content-length" not in headers:
                return 411, {"title": "Length Required"}, {}
            if len(data) < length:
                return 400, {"title": "Bad Request", "message": "Incomplete upload"}, {}
            if length > self.free_bytes:
                return 507, {"title": "Insufficient Storage"}, {}
            to_print = headers.get("print-after-upload") in ("?1", "1", "true")
            if name in self.files and headers.get("overwrite") not in ("?1", "1", "true"):
                return 409, {"title": "Conflict", "message": "File already exists"}, {}
            if to_print and self.state() in ("PRINTING", "PAUSED"):
                return 409, {"title": "Conflict", "message": "Printer is busy"}, {}
            self.files[name] = data
            self.free_bytes -= len(data)
            self._listed_at[name] = time.monotonic() + self.list_lag_s
            if to_print:
                self._start(name)
            return 201, None, {}
        if method == "POST":
            if storage != "usb" or name not in self.files or time.monotonic() < self._listed_at[name]:
                return 404, {"title": "Not Found", "message": "File not found"}, {}
            if self.state() in ("PRINTING", "PAUSED"):
                return 409, {"title": "Conflict", "message": "Can't print right now"}, {}
            self._start(name)
            return 204, None, {}
        return 405, None, {}

    def _control(self, job_id: int, command: str):
        state = self.state()
        if self.job is None or job_id != self.job["id"]:
            return 404, {"title": "Not Found", "message": "No such job"}, {}
        job, now = self.job, time.monotonic()
        if command == "pause" and state == "PRINTING":
            job["paused_at"] = now
        elif command == "resume" and state == "PAUSED":
            job["paused_s"] += now - job["paused_at"]
            job["paused_at"] = None
        elif command == "stop" and state in ("PRINTING", "PAUSED"):
            job["end"] = "STOPPED"
        else:
            return 409, {"title": "Conflict", "message": f"Can't {command} in state {state}"}, {}
        return 204, None, {}
