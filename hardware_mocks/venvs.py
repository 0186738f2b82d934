"""Virtual environments for the real servers and firmware the tests run (OctoPrint, Moonraker,
PrusaLink, Klipper's host), apart from ours.

Each one pins its own versions of libraries the project also uses (pydantic, tornado ...), so it
gets its own environment under ``$FREESHELL_CACHE`` (default ``~/.cache/freeshell-fab``), made once
with ``python -m venv`` and ``pip install PACKAGE==VERSION`` (a few minutes) and reused after.
The servers' start and stop code shares the process helpers below (a free port, ending a server,
serving one until Ctrl-C).

Example
-------
>>> tool_bin("octoprint", "1.11.8") / "octoprint"
PosixPath('/root/.cache/freeshell-fab/octoprint-1.11.8/bin/octoprint')
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable


def cache_dir() -> Path:
    """``$FREESHELL_CACHE`` or ``~/.cache/freeshell-fab``."""
    return Path(os.environ.get("FREESHELL_CACHE", Path.home() / ".cache" / "freeshell-fab"))


def tool_bin(package: str, version: str) -> Path:
    """The ``bin`` folder of an environment holding ``package==version``; made when missing."""
    return environment_bin(f"{package}-{version}", [f"{package}=={version}"])


def environment_bin(name: str, requirements: list[str]) -> Path:
    """The ``bin`` folder of the environment ``name`` under :func:`cache_dir` holding the pinned
    ``requirements`` (pip requirement strings); made when missing."""
    venv = cache_dir() / name
    complete = venv / ".installed"
    if not complete.exists():
        # --clear: an install killed half-way is started over, never used (complete marks a whole one)
        subprocess.run([sys.executable, "-m", "venv", "--clear", str(venv)], check=True)
        subprocess.run([str(venv / "bin" / "python"), "-m", "pip", "install", "--quiet", *requirements], check=True)
        complete.touch()
    return venv / "bin"


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on (now)."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def spawn_logged(command: list[str], folder: Path, env: dict | None = None) -> subprocess.Popen:
    """Start a server process with its output in ``folder/serve.out`` (and no stdin)."""
    with open(folder / "serve.out", "wb") as log:
        return subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env)


def await_ready(server, ready: Callable[[float], bool], not_yet: tuple[type[BaseException], ...], timeout_s: float,
                poll_s: float, failure: str, folder: Path):
    """Return ``server`` once ``ready(seconds_left)`` is true (an exception of ``not_yet`` means
    not yet), while its ``process`` runs, within ``timeout_s``. Otherwise, or on Ctrl-C, stop it;
    then RuntimeError: ``failure`` and the end of ``folder/serve.out``."""
    try:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and server.process.poll() is None:
            try:
                if ready(deadline - time.monotonic()):
                    return server
            except not_yet:
                pass
            time.sleep(poll_s)
    except BaseException:  # Ctrl-C while waiting: no server left behind
        server.stop()
        raise
    server.stop()
    tail = (folder / "serve.out").read_text(errors="replace")[-2000:]
    raise RuntimeError(f"{failure}:\n{tail}")


def end_process(process: subprocess.Popen, grace_s: float = 20.0) -> None:
    """Terminate a server process and wait for it; killed if it is still there after ``grace_s``."""
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def serve_until_interrupted(server) -> None:
    """Wait on a started server's ``process`` until it ends; Ctrl-C calls ``server.stop()``
    (the ``python -m freeshell_fab.hardware_mocks.*`` entry points for manual use)."""
    try:
        server.process.wait()
    except KeyboardInterrupt:
        server.stop()
