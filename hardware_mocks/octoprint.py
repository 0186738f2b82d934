"""A real OctoPrint server with its virtual printer, on 127.0.0.1, for tests and manual use.

Not a mock: it runs the ``octoprint`` package from PyPI (version :data:`OCTOPRINT_VERSION`) in
its own virtual environment, because OctoPrint pins its own versions of libraries the project
also uses (pydantic, among others) and must not change the project's tested set. The environment
is made once, under ``$FREESHELL_CACHE`` (default ``~/.cache/freeshell-fab``, see
:mod:`.venvs`); later starts reuse it.

:func:`start_octoprint` writes a fresh base folder (first-run wizard off, online checks off, the
virtual printer enabled and auto-connected, a user whose API key is ``api_key``, a printer profile
with the given bed) and starts ``octoprint serve`` on a free port; :meth:`OctoPrintServer.stop`
ends it. Start-up takes 20-30 s on a loaded 2-core machine.

Example
-------
$ python -m freeshell_fab.hardware_mocks.octoprint --api-key SECRET --bed 250x210x220
octoprint://127.0.0.1:43127 (api key from --api-key), base folder /tmp/octoprint-xyz; Ctrl-C stops it
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import subprocess
import tempfile
import time
import urllib.request
from dataclasses import dataclass
from pathlib import Path

from .venvs import await_ready, end_process, free_port, serve_until_interrupted, spawn_logged, tool_bin

OCTOPRINT_VERSION = "1.11.8"
START_TIMEOUT_S = 180.0
OFFLINE_PLUGINS = ("achievements", "announcements", "tracking", "backup", "discovery", "errortracking",
                   "pluginmanager", "softwareupdate", "health_check", "file_check", "firmware_check")


def octoprint_executable() -> Path:
    """The ``octoprint`` command of its own environment (made on first use, see :mod:`.venvs`)."""
    return tool_bin("octoprint", OCTOPRINT_VERSION) / "octoprint"


def write_basedir(basedir: Path, api_key: str, bed_mm: tuple[float, float, float]) -> None:
    """Config for a headless OctoPrint: no wizard, no online checks, the virtual printer
    connected at start, user ``freeshell`` with ``api_key``, the default printer profile's
    volume ``bed_mm`` (width, depth, height)."""
    basedir.mkdir(parents=True, exist_ok=True)
    config = {
        "server": {"firstRun": False, "onlineCheck": {"enabled": False},
                   "pluginBlacklist": {"enabled": False}, "seenWizards": {"corewizard": 4}},
        "plugins": {
            # the plugins that reach the internet (update checks, news, telemetry, error
            # reports, plugin repository, zeroconf) are off: the server talks to 127.0.0.1 only
            "_disabled": list(OFFLINE_PLUGINS),
            "virtual_printer": {"enabled": True, "throttle": 0.0, "waitInterval": 0.5},
        },
        "serial": {"port": "VIRTUAL", "baudrate": 0, "autoconnect": True},
        "printerProfiles": {"default": "_default"},
    }
    users = {"freeshell": {"active": True, "apikey": api_key, "password": "no-login",
                           "groups": ["admins", "users"], "permissions": [], "settings": {}}}
    width, depth, height = bed_mm
    profile = {  # every key OctoPrint requires, or it falls back to its 200 mm default
        "id": "_default", "name": "Default", "model": "Virtual printer", "color": "default",
        "volume": {"width": width, "depth": depth, "height": height, "formFactor": "rectangular",
                   "origin": "lowerleft", "custom_box": False},
        "heatedBed": True, "heatedChamber": False,
        "extruder": {"count": 1, "offsets": [[0.0, 0.0]], "nozzleDiameter": 0.4, "sharedNozzle": False,
                     "defaultExtrusionLength": 5},
        "axes": {axis: {"speed": speed, "inverted": False}
                 for axis, speed in (("x", 6000), ("y", 6000), ("z", 200), ("e", 300))},
    }
    # YAML is a superset of JSON: no YAML writer needed on our side
    (basedir / "config.yaml").write_text(json.dumps(config), encoding="utf-8")
    (basedir / "users.yaml").write_text(json.dumps(users), encoding="utf-8")
    (basedir / "printerProfiles").mkdir(exist_ok=True)
    (basedir / "printerProfiles" / "_default.profile").write_text(json.dumps(profile), encoding="utf-8")


@dataclass
class OctoPrintServer:
    """A running OctoPrint: its address, API key, base folder and process."""

    port: int
    api_key: str
    basedir: Path
    process: subprocess.Popen

    @property
    def url(self) -> str:
        """The destination for ``--port``."""
        return f"octoprint://127.0.0.1:{self.port}"

    def api(self, method: str, path: str, body: dict | None = None, timeout: float = 10.0) -> dict:
        """One JSON request to the server's REST API with the API key (for tests)."""
        data = json.dumps(body).encode() if body is not None else None
        request = urllib.request.Request(f"http://127.0.0.1:{self.port}{path}", data=data, method=method,
                                         headers={"X-Api-Key": self.api_key, "Content-Type": "application/json"})
        with urllib.request.urlopen(request, timeout=timeout) as reply:
            text = reply.read()
        return json.loads(text) if text else {}

    def wait_operational(self, timeout_s: float = 60.0) -> None:
        """Until the virtual printer is connected and idle."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                if self.api("GET", "/api/job").get("state") == "Operational":
                    return
            except (OSError, http.client.HTTPException):
                pass
            time.sleep(0.5)
        raise TimeoutError(f"OctoPrint on port {self.port}: the virtual printer did not become operational")

    def stop(self) -> None:
        """End the server (and wait for it)."""
        end_process(self.process)


def start_octoprint(api_key: str, bed_mm: tuple[float, float, float] = (250.0, 210.0, 220.0),
                    basedir: Path | None = None, port: int | None = None) -> OctoPrintServer:
    """Start OctoPrint on 127.0.0.1 with a fresh base folder; returns once the virtual printer is
    operational (or raises RuntimeError with the end of the server's log)."""
    exe = octoprint_executable()
    basedir = basedir or Path(tempfile.mkdtemp(prefix="octoprint-"))
    write_basedir(basedir, api_key, bed_mm)
    port = port or free_port()
    command = [str(exe), "serve", "--basedir", str(basedir), "--host", "127.0.0.1", "--port", str(port)]
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        command.append("--iknowwhatimdoing")  # OctoPrint refuses to run as root without it
    server = OctoPrintServer(port=port, api_key=api_key, basedir=basedir, process=spawn_logged(command, basedir))

    def ready(seconds_left: float) -> bool:
        server.api("GET", "/api/version", timeout=2.0)
        server.wait_operational(max(seconds_left, 1.0))
        return True

    return await_ready(server, ready, (OSError, http.client.HTTPException, TimeoutError),  # URLError is an OSError
                       START_TIMEOUT_S, 0.5, f"OctoPrint did not start on port {port}", basedir)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Serve a real OctoPrint with its virtual printer on 127.0.0.1.")
    parser.add_argument("--api-key", required=True, help="the API key the server accepts")
    parser.add_argument("--bed", default="250x210x220", help="printer profile volume WxDxH in mm")
    parser.add_argument("--port", type=int, default=None)
    args = parser.parse_args(argv)
    bed = tuple(float(v) for v in args.bed.split("x"))
    server = start_octoprint(args.api_key, bed, port=args.port)
    print(f"{server.url} (api key from --api-key), base folder {server.basedir}; Ctrl-C stops it", flush=True)
    serve_until_interrupted(server)


if __name__ == "__main__":
    main()
