"""Prusa's own PrusaLink server, driving the mock Marlin in Prusa mode, inside a network namespace.

Not a mock: it runs the ``prusalink`` package from PyPI (version :data:`PRUSALINK_VERSION`, the
server Prusa ships for an MK3S on a Raspberry Pi) in its own virtual environment
(:mod:`.venvs`; it pins pydantic 1.x). Its printer is the mock Marlin with
``prusa=1`` (:mod:`.prusa`) served on a pseudo-terminal (:mod:`.pty_server`)
by a thread of the process that starts it, so the mock's journal is at hand.

PrusaLink announces itself over mDNS (zeroconf) on every interface it finds. It therefore only
ever runs inside a network namespace made for it, whose only interface is loopback:
:func:`netns_argv` wraps a command in ``unshare --net`` and brings ``lo`` up, and
:func:`start_prusalink` refuses to start where any other interface is there (:func:`loopback_only`). The
client that talks to the server runs in the same namespace: a test runs a driver script there
(``tests/prusalink_driver.py``); ``python -m freeshell_fab.hardware_mocks.prusalink -- COMMAND`` runs
a command of yours there, beside the server.

The server's configuration (:func:`write_config`): ``prusalink.ini`` with its data folder under
the project's cache (PrusaLink refuses storage under ``/tmp``), HTTP on 127.0.0.1, the pty as its
serial port and no camera detection; ``prusa_printer_settings.ini`` for an MK3S with the local
service on: user ``maker``, the HTTP digest of the password (realm ``Administrator``) and the API
key; no Prusa Connect token. PrusaLink waits 8 s after opening the port before it talks to the
printer, so a start takes 10-20 s.

Example
-------
$ python -m freeshell_fab.hardware_mocks.prusalink --api-key KEY --password PASSWORD -- curl -s -H "X-Api-Key: KEY" \\
      http://127.0.0.1:8080/api/v1/status
{"storage": [...], "printer": {"state": "IDLE", ...}}
"""

from __future__ import annotations

import argparse
import hashlib
import http.client
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path

from .marlin import MarlinConfig, MarlinDevice
from .pty_server import PtyPrinter
from .venvs import await_ready, cache_dir, end_process, free_port, spawn_logged, tool_bin

PRUSALINK_VERSION = "0.8.1"
START_TIMEOUT_S = 120.0
USERNAME = "maker"
REALM = "Administrator"  # the Python server's digest realm (the firmware's is "Printer API")
#: Debian packages PrusaLink's dependencies need: python-prctl builds against libcap, PyTurboJPEG
#: loads libturbojpeg at import
DEBIAN_PACKAGES = ("libcap-dev", "libturbojpeg0")

INI = """[daemon]
data_dir = {data}

[http]
address = 127.0.0.1
port = {port}

[printer]
port = {tty}
settings = ./prusa_printer_settings.ini
directory = ./PrusaLink gcodes

[cameras]
auto_detect = False
"""

SETTINGS = """[printer]
type = MK3S
name = freeshell-mock

[service::local]
enable = 1
username = {user}
digest = {digest}
api_key = {key}

[service::connect]
token =
"""


def prusalink_executable() -> Path:
    """The ``prusalink`` command of its own environment (made on first use)."""
    return tool_bin("prusalink", PRUSALINK_VERSION) / "prusalink"


def netns_argv(argv: list[str]) -> list[str]:
    """``argv`` run in a new network namespace whose only interface, loopback, is up."""
    return ["unshare", "--net", "--", "sh", "-c", 'ip link set lo up && exec "$@"', "netns", *argv]


def netns_refused() -> str | None:
    """Why this machine cannot make a network namespace here (None when it can)."""
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return "unshare or ip (util-linux, iproute2) is not installed"
    probe = subprocess.run(netns_argv(["true"]), capture_output=True, text=True)
    if probe.returncode != 0:
        return f"unshare --net is not permitted here ({(probe.stderr.strip().splitlines() or ['no reason'])[-1]})"
    return None


def loopback_only() -> bool:
    """True when this process's network namespace has no interface but loopback (inside
    :func:`netns_argv`): nothing announced there can leave the machine."""
    return [name for _, name in socket.if_nameindex()] == ["lo"]


def digest(password: str, user: str = USERNAME) -> str:
    """The HTTP digest PrusaLink stores for the user: md5(``user:Administrator:password``)."""
    return hashlib.md5(f"{user}:{REALM}:{password}".encode()).hexdigest()


def write_config(folder: Path, tty: str, port: int, api_key: str, password: str) -> Path:
    """Write ``prusalink.ini`` and ``prusa_printer_settings.ini`` into ``folder``; returns the first."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "prusa_printer_settings.ini").write_text(
        SETTINGS.format(user=USERNAME, digest=digest(password), key=api_key), encoding="utf-8")
    ini = folder / "prusalink.ini"
    ini.write_text(INI.format(data=folder, port=port, tty=tty), encoding="utf-8")
    return ini


@dataclass
class PrusaLinkServer:
    """A running PrusaLink and the mock printer behind it."""

    port: int
    api_key: str
    password: str
    folder: Path
    process: subprocess.Popen
    printer: PtyPrinter

    @property
    def url(self) -> str:
        return f"prusalink://127.0.0.1:{self.port}"

    @property
    def device(self) -> MarlinDevice:
        return self.printer.device

    @property
    def gcodes_dir(self) -> Path:
        """Where PrusaLink keeps uploaded files (its storage ``local``)."""
        return self.folder / "PrusaLink gcodes"

    def get(self, path: str, timeout: float = 10.0) -> tuple[int, dict]:
        """One GET with the API key: (status, JSON body or {})."""
        request = urllib.request.Request(f"http://127.0.0.1:{self.port}{path}",
                                         headers={"X-Api-Key": self.api_key, "Accept": "application/json"})
        try:
            with urllib.request.urlopen(request, timeout=timeout) as reply:
                status, text = reply.status, reply.read()
        except urllib.error.HTTPError as error:
            status, text = error.code, error.read()
        return status, (json.loads(text) if text else {})

    def state(self) -> str | None:
        """``printer.state`` of ``/api/v1/status`` (None while the printer side is not up: 503)."""
        status, body = self.get("/api/v1/status")
        return body.get("printer", {}).get("state") if status == 200 else None

    def stop(self) -> None:
        """End PrusaLink and the mock printer; the data folder stays (its log: ``serve.out``)."""
        end_process(self.process)
        self.printer.close()

    def remove_data(self) -> None:
        """Remove the data folder (uploads, settings, log) of a stopped server."""
        shutil.rmtree(self.folder, ignore_errors=True)


def start_prusalink(api_key: str, password: str, speed: float = 100.0, options: str = "",
                    port: int | None = None) -> PrusaLinkServer:
    """Start the mock printer (``prusa=1`` plus ``options``, at ``speed`` simulated s per s) and
    PrusaLink on 127.0.0.1; returns once PrusaLink reports its printer IDLE with its serial number
    read (RuntimeError with the end of its log otherwise). Only where loopback is the only
    interface (RuntimeError elsewhere)."""
    if not loopback_only():
        raise RuntimeError("PrusaLink announces itself over mDNS: start it inside its own network namespace "
                           "(netns_argv of freeshell_fab.hardware_mocks.prusalink, or python -m that module)")
    exe = prusalink_executable()
    query = "&".join(filter(None, ["prusa=1", options]))
    printer = PtyPrinter(MarlinDevice(MarlinConfig.from_query(query)), speed=speed)
    root = cache_dir() / "prusalink-data"
    root.mkdir(parents=True, exist_ok=True)
    folder = Path(tempfile.mkdtemp(prefix="server-", dir=root))  # not under /tmp: PrusaLink refuses it
    port = port or free_port()
    ini = write_config(folder, printer.path, port, api_key, password)
    process = spawn_logged([str(exe), "-f", "-i", "-c", str(ini)], folder, env={**os.environ, "HOME": str(folder)})
    server = PrusaLinkServer(port=port, api_key=api_key, password=password, folder=folder, process=process,
                             printer=printer)

    def ready(_: float) -> bool:  # IDLE, and the printer's details read (the serial number comes last)
        return server.state() == "IDLE" and server.get("/api/v1/info")[1].get("serial") is not None

    return await_ready(server, ready, (OSError, http.client.HTTPException, ValueError), START_TIMEOUT_S, 0.5,
                       f"PrusaLink did not start on port {port}", folder)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m freeshell_fab.hardware_mocks.prusalink",
        description="Serve Prusa's PrusaLink with the mock printer inside a network namespace of its own; "
                    "run COMMAND there beside it, or serve until Ctrl-C.")
    parser.add_argument("--api-key", required=True)
    parser.add_argument("--password", required=True, help="the password of user maker (HTTP digest)")
    parser.add_argument("--speed", type=float, default=100.0, help="simulated seconds per real second")
    parser.add_argument("--options", default="", help="more mock printer options, e.g. busy=1")
    parser.add_argument("--port", type=int, default=8080)
    parser.add_argument("command", nargs="*", help="a command to run in the namespace (after --)")
    args = parser.parse_args(argv)
    if not loopback_only():
        prusalink_executable()  # made out here: the namespace has no network to install from
        refused = netns_refused()
        if refused:
            print(f"error: {refused}", file=sys.stderr)
            return 2
        raw = sys.argv[1:] if argv is None else argv
        command = [sys.executable, "-m", "freeshell_fab.hardware_mocks.prusalink", *raw]
        return subprocess.run(netns_argv(command)).returncode
    server = start_prusalink(args.api_key, args.password, args.speed, args.options, args.port)
    try:
        print(f"{server.url} (user {USERNAME}); data folder {server.folder}; printer {server.printer.path}; "
              f"other commands reach it with: nsenter --net=/proc/{os.getpid()}/ns/net COMMAND", flush=True)
        if args.command:
            return subprocess.run(args.command).returncode
        try:
            server.process.wait()
        except KeyboardInterrupt:
            pass
        return 0
    finally:
        server.stop()
        server.remove_data()


if __name__ == "__main__":
    raise SystemExit(main())
