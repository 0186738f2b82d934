"""A real Moonraker server on 127.0.0.1, with a simulated Klipper behind it, for tests and manual use.

Moonraker is the ``moonraker`` package from PyPI (version :data:`MOONRAKER_VERSION`) in its own
virtual environment (:mod:`.venvs`). It runs without Klipper and takes uploads, but
starting and following a print needs Klippy, so :class:`~.klippy.FakeKlippy` stands
in for it on Moonraker's ``klippy_uds_address``. Everything the client sees (HTTP endpoints,
authorization with Moonraker's own API key, the upload with its checksum check, starting the
print, the status proxied from Klippy, cancel) is Moonraker's own code; only Klipper is simulated.
The announcement feeds (which fetch from the internet) are off.

The API key is Moonraker's, made at its first start; :func:`start_moonraker` reads it over
Moonraker's Unix socket (JSON-RPC ``access.get_api_key``; local socket clients are trusted).

Example
-------
$ python -m freeshell_fab.hardware_mocks.moonraker --print-seconds 10
moonraker://127.0.0.1:40125 (api key 3f...); data folder /tmp/moonraker-xyz; Ctrl-C stops it
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import socket
import subprocess
import tempfile
import urllib.request
from dataclasses import dataclass
from pathlib import Path

from .klippy import FakeKlippy
from .venvs import await_ready, end_process, free_port, serve_until_interrupted, spawn_logged, tool_bin

MOONRAKER_VERSION = "0.11.0"
START_TIMEOUT_S = 90.0

CONFIG = """[server]
host: 127.0.0.1
port: {port}
klippy_uds_address: {klippy}

[authorization]
cors_domains:
trusted_clients:

[announcements]
enable_moonlight: False

[file_manager]
enable_object_processing: False
"""


@dataclass
class MoonrakerServer:
    """A running Moonraker and the simulated Klipper behind it."""

    port: int
    api_key: str
    datadir: Path
    process: subprocess.Popen
    klippy: FakeKlippy

    @property
    def url(self) -> str:
        return f"moonraker://127.0.0.1:{self.port}"

    @property
    def gcodes_dir(self) -> Path:
        return self.datadir / "gcodes"

    def get(self, path: str) -> dict:
        """One GET with the API key; the ``result`` of the answer."""
        request = urllib.request.Request(f"http://127.0.0.1:{self.port}{path}", headers={"X-Api-Key": self.api_key})
        with urllib.request.urlopen(request, timeout=10) as reply:
            return json.loads(reply.read())["result"]

    def stop(self) -> None:
        end_process(self.process)
        self.klippy.stop()


def start_moonraker(print_seconds: float = 2.0, klippy_state: str = "ready",
                    axis_maximum: tuple[float, float, float] = (250.0, 210.0, 220.0)) -> MoonrakerServer:
    """Start the simulated Klipper and a real Moonraker in a fresh data folder on a free port;
    returns once Moonraker answers with Klippy connected (RuntimeError with its log otherwise)."""
    moonraker = tool_bin("moonraker", MOONRAKER_VERSION) / "moonraker"
    datadir = Path(tempfile.mkdtemp(prefix="moonraker-"))
    for folder in ("config", "gcodes", "comms", "logs", "tmp"):
        (datadir / folder).mkdir()
    port = free_port()
    socket_path = datadir / "comms" / "klippy.sock"
    (datadir / "config" / "moonraker.conf").write_text(CONFIG.format(port=port, klippy=socket_path))
    klippy = FakeKlippy(socket_path, datadir / "gcodes", print_seconds=print_seconds, state=klippy_state,
                        axis_maximum=axis_maximum).start()
    # its own TMPDIR: Moonraker names an upload's temporary file after the whole-second monotonic
    # clock, shared by every process, so two servers uploading in the same second clashed (HTTP 500)
    process = spawn_logged([str(moonraker), "-d", str(datadir), "-n"], datadir, env={**os.environ, "TMPDIR": str(datadir / "tmp")})
    server = MoonrakerServer(port=port, api_key="", datadir=datadir, process=process, klippy=klippy)

    def ready(_: float) -> bool:
        server.api_key = _api_key(datadir / "comms" / "moonraker.sock")
        return server.get("/server/info").get("klippy_state") == klippy_state

    return await_ready(server, ready, (OSError, http.client.HTTPException, KeyError, ValueError), START_TIMEOUT_S, 0.3,
                       f"Moonraker did not start on port {port}", datadir)


def _api_key(uds: Path) -> str:
    """Moonraker's API key, asked over its Unix socket (messages end with 0x03)."""
    with socket.socket(socket.AF_UNIX) as connection:
        connection.settimeout(5)
        connection.connect(str(uds))
        connection.sendall(json.dumps({"jsonrpc": "2.0", "method": "access.get_api_key", "id": 1}).encode() + b"\x03")
        answer = b""
        while not answer.endswith(b"\x03"):
            chunk = connection.recv(65536)
            if not chunk:
                raise OSError("Moonraker closed its socket")
            answer += chunk
    return json.loads(answer[:-1])["result"]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Serve a real Moonraker with a simulated Klipper on 127.0.0.1.")
    parser.add_argument("--print-seconds", type=float, default=10.0, help="how long a print takes")
    args = parser.parse_args(argv)
    server = start_moonraker(print_seconds=args.print_seconds)
    print(f"{server.url} (api key {server.api_key}); data folder {server.datadir}; Ctrl-C stops it", flush=True)
    serve_until_interrupted(server)


if __name__ == "__main__":
    main()
