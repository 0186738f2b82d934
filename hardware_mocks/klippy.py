"""A simulated Klipper host (Klippy) on a Unix socket, for a real Moonraker to talk to.

Moonraker speaks to Klippy in JSON messages ended by ``0x03`` on ``klippy_uds_address``:
requests ``{"id", "method", "params"}`` answered by ``{"id", "result"}`` or ``{"id", "error"}``,
and subscriptions, after which Klippy sends ``{"method": <response_template's>, "params":
{"eventtime", "status"}}`` whenever an object changes. This fake answers what Moonraker needs
to start, take uploads and run a print: ``info`` (state ``ready``), ``list_endpoints``,
``objects/list``, ``objects/query`` and ``objects/subscribe`` (``webhooks``, ``print_stats``,
``virtual_sdcard``, ``toolhead``, ``configfile``, ``pause_resume``, ``display_status``),
``gcode/subscribe_output``, ``register_remote_method``, ``gcode/script`` (``SDCARD_PRINT_FILE
FILENAME=...`` starts a print of that file from the virtual SD card folder, which is Moonraker's
gcodes root) and ``pause_resume/cancel``.

A print is simulated: ``print_stats.state`` goes printing -> complete over ``print_seconds``
(``virtual_sdcard.progress`` 0 -> 1, ``print_stats.info`` layers from the file's
``;LAYER_CHANGE`` lines), or error at ``fail_at`` percent, or cancelled. No G-code is executed.

Example
-------
>>> klippy = FakeKlippy(socket_path, gcodes_dir, print_seconds=2.0).start()
>>> klippy.stop()
"""

from __future__ import annotations

import asyncio
import json
import re
import threading
import time
from pathlib import Path
from typing import Any

ENDPOINTS = ["info", "list_endpoints", "objects/list", "objects/query", "objects/subscribe", "gcode/script",
             "gcode/help", "gcode/subscribe_output", "register_remote_method", "emergency_stop",
             "pause_resume/cancel", "pause_resume/pause", "pause_resume/resume"]


class FakeKlippy:
    """The fake Klippy; ``scripts`` records every G-code script Moonraker sent."""

    def __init__(self, socket_path: Path, gcodes_dir: Path, print_seconds: float = 2.0,
                 fail_at: float | None = None, state: str = "ready",
                 axis_maximum: tuple[float, float, float] = (250.0, 210.0, 220.0)):
        self.socket_path, self.gcodes_dir = Path(socket_path), Path(gcodes_dir)
        self.print_seconds, self.fail_at, self.state = print_seconds, fail_at, state
        self.scripts: list[str] = []
        self.objects: dict[str, dict[str, Any]] = {
            "webhooks": {"state": state, "state_message": f"Printer is {state}"},
            "print_stats": {"filename": "", "total_duration": 0.0, "print_duration": 0.0, "filament_used": 0.0,
                            "state": "standby", "message": "", "info": {"total_layer": None, "current_layer": None}},
            "virtual_sdcard": {"file_path": None, "progress": 0.0, "is_active": False, "file_position": 0,
                               "file_size": 0},
            "toolhead": {"axis_minimum": [0.0, 0.0, 0.0, 0.0], "axis_maximum": [*axis_maximum, 0.0],
                         "homed_axes": "", "position": [0.0, 0.0, 0.0, 0.0]},
            "configfile": {"config": {"virtual_sdcard": {"path": str(self.gcodes_dir)}}, "settings": {},
                           "warnings": []},
            "pause_resume": {"is_paused": False},
            "display_status": {"progress": 0.0, "message": None},
        }
        self._subscriptions: list[tuple[asyncio.StreamWriter, dict, dict]] = []
        self._job: asyncio.Task | None = None

    # --- lifecycle -----------------------------------------------------------------------------

    def start(self) -> "FakeKlippy":
        self._loop = asyncio.new_event_loop()
        ready = threading.Event()

        def serve() -> None:
            asyncio.set_event_loop(self._loop)
            self._server = self._loop.run_until_complete(
                asyncio.start_unix_server(self._client, path=str(self.socket_path)))
            ready.set()
            self._loop.run_forever()

        self._thread = threading.Thread(target=serve, daemon=True, name="fake-klippy")
        self._thread.start()
        ready.wait(10)
        return self

    def stop(self) -> None:
        async def close() -> None:
            if self._job is not None:
                self._job.cancel()
            self._server.close()
            for writer, _, _ in self._subscriptions:
                writer.close()

        asyncio.run_coroutine_threadsafe(close(), self._loop).result(10)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(10)
        self.socket_path.unlink(missing_ok=True)

    def start_print(self, name: str, data: bytes, seconds: float) -> None:
        """Print ``data`` as ``name`` for ``seconds``, as if started on the printer's own screen
        (someone else's job: Moonraker then sees the printer busy)."""
        (self.gcodes_dir / name).write_bytes(data)

        async def begin() -> None:
            self._script(f'SDCARD_PRINT_FILE FILENAME="{name}"', seconds)

        asyncio.run_coroutine_threadsafe(begin(), self._loop).result(10)

    def cancel_print(self) -> None:
        """Cancel the print that runs (from the printer's screen)."""
        self._loop.call_soon_threadsafe(lambda: self._job.cancel() if self._job is not None else None)

    # --- protocol -----------------------------------------------------------------------------

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            while True:
                data = await reader.readuntil(b"\x03")
                request = json.loads(data[:-1])
                try:
                    result = self._answer(request.get("method", ""), request.get("params") or {}, writer)
                    reply = {"id": request.get("id"), "result": result}
                except LookupError as error:
                    reply = {"id": request.get("id"), "error": {"error": "WebRequestError", "message": str(error)}}
                if request.get("id") is not None:
                    self._send(writer, reply)
        except (asyncio.IncompleteReadError, ConnectionError):
            writer.close()
            self._subscriptions = [s for s in self._subscriptions if s[0] is not writer]

    def _send(self, writer: asyncio.StreamWriter, message: dict) -> None:
        if not writer.is_closing():
            writer.write(json.dumps(message).encode() + b"\x03")

    def _answer(self, method: str, params: dict, writer: asyncio.StreamWriter) -> Any:
        if method == "info":
            return {"state": self.state, "state_message": f"Printer is {self.state}", "hostname": "fake-klippy",
                    "software_version": "v0.12.0-fake", "cpu_info": "simulated", "klipper_path": "/nonexistent",
                    "python_path": "/nonexistent", "log_file": "/nonexistent/klippy.log",
                    "config_file": "/nonexistent/printer.cfg"}
        if method == "list_endpoints":
            return {"endpoints": ENDPOINTS}
        if method == "objects/list":
            return {"objects": list(self.objects)}
        if method in ("objects/query", "objects/subscribe"):
            wanted = params.get("objects") or {}
            if method == "objects/subscribe":
                self._subscriptions.append((writer, wanted, params.get("response_template") or {}))
            return {"eventtime": time.monotonic(), "status": self._select(wanted)}
        if method in ("gcode/subscribe_output", "register_remote_method"):
            return {}
        if method == "gcode/script":
            return self._script(params.get("script", ""))
        if method == "pause_resume/cancel":
            if self._job is not None:
                self._job.cancel()
            return {}
        if method in ("emergency_stop", "gcode/help", "pause_resume/pause", "pause_resume/resume"):
            return {}
        raise LookupError(f"No registered endpoint '{method}'")

    def _select(self, wanted: dict) -> dict:
        return {name: (dict(self.objects[name]) if fields is None else
                       {k: self.objects[name][k] for k in fields if k in self.objects[name]})
                for name, fields in wanted.items() if name in self.objects}

    def _update(self, name: str, **changes: Any) -> None:
        """Change an object and tell the subscribers what changed."""
        self.objects[name].update(changes)
        for writer, wanted, template in self._subscriptions:
            if name in wanted:
                fields = wanted[name]
                diff = {k: v for k, v in changes.items() if fields is None or k in fields}
                if diff:
                    self._send(writer, {**template, "params": {"eventtime": time.monotonic(), "status": {name: diff}}})

    def _script(self, script: str, seconds: float | None = None) -> dict:
        self.scripts.append(script)
        match = re.match(r'SDCARD_PRINT_FILE FILENAME="?([^"]+)"?', script.strip())
        if match is None:
            return {}
        if self.objects["print_stats"]["state"] in ("printing", "paused"):
            raise LookupError("SD busy")
        path = self.gcodes_dir / match.group(1)
        if not path.is_file():
            raise LookupError(f"Unable to open file {match.group(1)}")
        self._job = self._loop.create_task(self._print(match.group(1), path.read_bytes().count(b";LAYER_CHANGE"),
                                                       seconds or self.print_seconds))
        return {}

    async def _print(self, name: str, layers: int, seconds: float) -> None:
        self._update("print_stats", state="printing", filename=name, message="", print_duration=0.0,
                     info={"total_layer": layers, "current_layer": 0})
        self._update("virtual_sdcard", progress=0.0, is_active=True, file_path=str(self.gcodes_dir / name))
        started = time.monotonic()
        try:
            while True:
                await asyncio.sleep(0.1)
                fraction = min(1.0, (time.monotonic() - started) / seconds)
                if self.fail_at is not None and 100 * fraction >= self.fail_at:
                    self._update("print_stats", state="error", message="Move out of range: 300.000 10.000 0.300 [0.000]")
                    break
                self._update("virtual_sdcard", progress=fraction)
                self._update("print_stats", print_duration=time.monotonic() - started,
                             info={"total_layer": layers, "current_layer": int(layers * fraction)})
                if fraction >= 1.0:
                    self._update("print_stats", state="complete")
                    break
        except asyncio.CancelledError:
            self._update("print_stats", state="cancelled")
        finally:
            self._update("virtual_sdcard", is_active=False)
            self._job = None
