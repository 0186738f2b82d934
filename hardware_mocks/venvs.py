"""Virtual environments for the real servers the tests run (OctoPrint, Moonraker), apart from ours.

Each server pins its own versions of libraries the project also uses (pydantic, tornado ...), so it
gets its own environment under ``$FREESHELL_CACHE`` (default ``~/.cache/freeshell-fab``), made once
with ``python -m venv`` and ``pip install PACKAGE==VERSION`` (a few minutes) and reused after.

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
from pathlib import Path


def cache_dir() -> Path:
    """``$FREESHELL_CACHE`` or ``~/.cache/freeshell-fab``."""
    return Path(os.environ.get("FREESHELL_CACHE", Path.home() / ".cache" / "freeshell-fab"))


def tool_bin(package: str, version: str) -> Path:
    """The ``bin`` folder of an environment holding ``package==version``; made when missing."""
    venv = cache_dir() / f"{package}-{version}"
    complete = venv / ".installed"
    if not complete.exists():
        # --clear: an install killed half-way is started over, never used (complete marks a whole one)
        subprocess.run([sys.executable, "-m", "venv", "--clear", str(venv)], check=True)
        subprocess.run([str(venv / "bin" / "python"), "-m", "pip", "install", "--quiet", f"{package}=={version}"],
                       check=True)
        complete.touch()
    return venv / "bin"


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on (now)."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def serve_until_interrupted(server) -> None:
    """Wait on a started server's ``process`` until it ends; Ctrl-C calls ``server.stop()``
    (the ``python -m hardware_mocks.*`` entry points for manual use)."""
    try:
        server.process.wait()
    except KeyboardInterrupt:
        server.stop()
