"""A small mock of Moonraker's HTTP endpoints with a simulated Klipper, on 127.0.0.1.

The real ``moonraker`` package runs without Klipper (uploads work, ``print_started`` is false),
but printing and status need Klippy behind it, so the tests use this mock of the endpoints the
client calls: ``GET /server/info``, ``GET /printer/objects/query`` (``print_stats``,
``virtual_sdcard``, ``toolhead``), ``POST /server/files/upload`` (multipart, ``print``,
``checksum``), ``POST /printer/print/cancel``; answers wrapped in ``{"result": ...}`` as
Moonraker's are, 401 without the API key when one is set. Not covered: Moonraker's own
authorization (one-shot tokens, trusted clients), websockets, the job queue, file metadata,
Klipper's real timing.

Example
-------
$ python -m hardware_mocks.moonraker --print-seconds 5
moonraker://127.0.0.1:40125; Ctrl-C stops it
"""

from __future__ import annotations

import argparse
import hashlib
import json
import tempfile
import threading
import time
from dataclasses import dataclass, field
from email.parser import BytesParser
from email.policy import HTTP
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import urlsplit


@dataclass
class MockMoonraker:
    """The mock server; ``uploads`` lists the file names received, ``gcodes_dir`` holds them."""

    api_key: str | None = None
    print_seconds: float = 2.0
    klippy_state: str = "ready"
    busy: bool = False
    fail_at: float | None = None
    axis_maximum: tuple[float, float, float] = (250.0, 210.0, 220.0)
    port: int = 0
    gcodes_dir: Path = field(default_factory=lambda: Path(tempfile.mkdtemp(prefix="moonraker-gcodes-")))
    uploads: list[str] = field(default_factory=list)

    @property
    def url(self) -> str:
        return f"moonraker://127.0.0.1:{self.port}"

    def start(self) -> "MockMoonraker":
        self._lock = threading.Lock()
        self._cancel = threading.Event()
        self.stats = {"state": "printing" if self.busy else "standby", "filename": "other.gcode" if self.busy else "",
                      "print_duration": 0.0, "message": "", "info": {"current_layer": None, "total_layer": None}}
        self.progress = 0.37 if self.busy else 0.0
        self._server = ThreadingHTTPServer(("127.0.0.1", self.port), self._handler())
        self.port = self._server.server_address[1]
        threading.Thread(target=self._server.serve_forever, daemon=True, name="moonraker").start()
        return self

    def stop(self) -> None:
        self._cancel.set()
        self._server.shutdown()
        self._server.server_close()

    def __enter__(self) -> "MockMoonraker":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _status(self) -> dict:
        with self._lock:
            return {"print_stats": json.loads(json.dumps(self.stats)), "virtual_sdcard": {"progress": self.progress},
                    "toolhead": {"axis_maximum": [*self.axis_maximum, 0.0]}}

    def _print(self, name: str, layers: int) -> None:
        started = time.monotonic()
        while not self._cancel.wait(0.1):
            fraction = min(1.0, (time.monotonic() - started) / self.print_seconds)
            with self._lock:
                if self.fail_at is not None and 100 * fraction >= self.fail_at:
                    self.stats.update(state="error", message="MCU 'mcu' shutdown: Timer too close")
                    return
                self.progress = fraction
                self.stats.update(print_duration=time.monotonic() - started,
                                  info={"current_layer": int(layers * fraction), "total_layer": layers})
                if fraction >= 1.0:
                    self.stats["state"] = "complete"
                    return
        with self._lock:
            self.stats["state"] = "cancelled"

    def _handler(self):
        mock = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):  # quiet
                pass

            def reply(self, status: int, body: dict) -> None:
                data = json.dumps(body).encode()
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def authorized(self) -> bool:
                if mock.api_key is not None and self.headers.get("X-Api-Key") != mock.api_key:
                    self.reply(401, {"error": {"code": 401, "message": "Unauthorized"}})
                    return False
                return True

            def do_GET(self):
                if not self.authorized():
                    return
                path = urlsplit(self.path).path
                if path == "/server/info":
                    self.reply(200, {"result": {"klippy_connected": mock.klippy_state != "disconnected",
                                                "klippy_state": mock.klippy_state}})
                elif path == "/printer/objects/query":
                    self.reply(200, {"result": {"eventtime": time.monotonic(), "status": mock._status()}})
                else:
                    self.reply(404, {"error": {"code": 404, "message": f"Not Found: {path}"}})

            def do_POST(self):
                if not self.authorized():
                    return
                path = urlsplit(self.path).path
                length = int(self.headers.get("Content-Length", 0))
                body = self.rfile.read(length)
                if path == "/printer/print/cancel":
                    mock._cancel.set()
                    self.reply(200, {"result": "ok"})
                elif path == "/server/files/upload":
                    self.upload(body)
                else:
                    self.reply(404, {"error": {"code": 404, "message": f"Not Found: {path}"}})

            def upload(self, body: bytes) -> None:
                message = BytesParser(policy=HTTP).parsebytes(
                    f"Content-Type: {self.headers['Content-Type']}\r\n\r\n".encode() + body)
                fields, name, data = {}, None, b""
                for part in message.iter_parts():
                    key = part.get_param("name", header="content-disposition")
                    if key == "file":
                        name, data = Path(part.get_filename()).name, part.get_payload(decode=True)
                    else:
                        fields[key] = part.get_payload(decode=True).decode()
                if name is None:
                    self.reply(400, {"error": {"code": 400, "message": "No file uploaded"}})
                    return
                if "checksum" in fields and fields["checksum"] != hashlib.sha256(data).hexdigest():
                    self.reply(422, {"error": {"code": 422, "message": "File checksum mismatch"}})
                    return
                (mock.gcodes_dir / name).write_bytes(data)
                mock.uploads.append(name)
                started = False
                with mock._lock:
                    can_start = mock.klippy_state == "ready" and mock.stats["state"] not in ("printing", "paused")
                    if fields.get("print") == "true" and can_start:
                        layers = data.count(b";LAYER_CHANGE")
                        mock.stats.update(state="printing", filename=name, message="", print_duration=0.0)
                        mock.progress = 0.0
                        mock._cancel.clear()
                        threading.Thread(target=mock._print, args=(name, layers), daemon=True).start()
                        started = True
                self.reply(201, {"result": {"item": {"path": name, "root": "gcodes", "size": len(data)},
                                            "print_started": started, "print_queued": False, "action": "create_file"}})

        return Handler


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Serve a mock Moonraker with a simulated Klipper on 127.0.0.1.")
    parser.add_argument("--port", type=int, default=0)
    parser.add_argument("--api-key", default=None)
    parser.add_argument("--print-seconds", type=float, default=10.0)
    args = parser.parse_args(argv)
    mock = MockMoonraker(api_key=args.api_key, print_seconds=args.print_seconds, port=args.port).start()
    print(f"{mock.url}; Ctrl-C stops it", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        mock.stop()


if __name__ == "__main__":
    main()
