"""G-code job preparation and Marlin line framing.

A job is the list of commands of a G-code file with comments and blank lines stripped, each
remembering its physical line in the file (what the user sees and resumes from) and the layer it
belongs to (from ``;LAYER_CHANGE``, ``;LAYER:n`` and ``;Z:z`` comments). A command is sent as
``N<n> <command>*<checksum>\\n``, the checksum being the XOR of every byte before ``*``; the
framed bytes are kept so a resend repeats exactly what was sent.

Example
-------
>>> frame(1, "M105")
b'N1 M105*38\\n'
>>> job = load_job(["G28 ; home", "", ";LAYER_CHANGE", ";Z:0.2", "G1 X10 F600"])
>>> job.commands, job.file_lines.tolist(), job.layers.tolist()
(['G28', 'G1 X10 F600'], [1, 5], [0, 1])
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from functools import reduce
from operator import xor
from pathlib import Path
from typing import Iterable

import numpy as np

from freeshell_fab.errors import SliceError

MAX_LINE_BYTES = 96  # Marlin's MAX_CMD_SIZE: a longer framed line would be cut short
_LAYER = re.compile(r";\s*(?:LAYER_CHANGE|LAYER:\s*(-?\d+))", re.IGNORECASE)
_Z = re.compile(r";\s*Z:\s*([-+]?\d*\.?\d+)")
_NUMBERED = re.compile(r"^N-?\d+\s+(.*?)\s*(?:\*\d*)?$")


def checksum(payload: bytes) -> int:
    """Marlin's line checksum: the XOR of every byte of ``payload`` (0..255).

    >>> checksum(b"N0 M110 N0")
    125
    """
    return reduce(xor, payload, 0)


def frame(n: int, command: str) -> bytes:
    """The exact bytes of command ``command`` sent as line number ``n`` (ASCII, ``\\n``-terminated).

    >>> frame(-1, "M110 N-1")
    b'N-1 M110 N-1*125\\n'
    """
    payload = f"N{n} {command}".encode("ascii")
    return payload + b"*" + str(checksum(payload)).encode("ascii") + b"\n"


def strip_command(line: str) -> str:
    """The command of one G-code line: comment after ``;`` removed, whitespace trimmed, and an
    existing ``N<n> ... *<cs>`` frame removed (the streamer numbers lines itself)."""
    command = line.split(";", 1)[0].strip()
    if command[:1] in ("N", "n") and (command[1:2].isdigit() or command[1:2] == "-"):
        match = _NUMBERED.match(command)
        if match:
            command = match.group(1)
    return command


@dataclass(frozen=True)
class GcodeJob:
    """The commands to stream.

    ``commands[i]`` is command number ``i + 1`` (its line number ``N`` on the wire),
    ``file_lines[i]`` its 1-based line in the source, ``layers[i]`` its layer index (0 before the
    first layer marker) and ``z_mm[i]`` the last ``;Z:`` value seen (NaN if none).
    """

    commands: list[str]
    file_lines: np.ndarray
    layers: np.ndarray
    z_mm: np.ndarray
    source: str

    def __len__(self) -> int:
        return len(self.commands)

    @property
    def layer_count(self) -> int:
        """Number of layers (the highest layer index)."""
        return int(self.layers.max()) if len(self.layers) else 0

    def index_of_file_line(self, file_line: int) -> int:
        """0-based index of the first command at or after physical line ``file_line``."""
        return int(np.searchsorted(self.file_lines, file_line, side="left"))


def load_job(lines_or_path: str | os.PathLike | Iterable[str]) -> GcodeJob:
    """Read a G-code file (a path) or a sequence of lines into a :class:`GcodeJob`.

    Raises SliceError naming the file and line for an unreadable file, a non-ASCII command or a
    command too long for Marlin's 96-byte line buffer once framed."""
    if isinstance(lines_or_path, (str, os.PathLike)):
        path = Path(lines_or_path)
        source = str(path)
        try:
            with open(path, "r", encoding="utf-8", errors="replace") as handle:
                raw_lines = handle.read().splitlines()
        except OSError as error:
            raise SliceError(f"{path}: cannot read G-code ({error.strerror or error})") from None
    else:
        source = "<lines>"
        raw_lines = [line.rstrip("\r\n") for line in lines_or_path]
    commands: list[str] = []
    file_lines: list[int] = []
    layers: list[int] = []
    zs: list[float] = []
    layer, z = 0, float("nan")
    for number, line in enumerate(raw_lines, start=1):
        if ";" in line:
            comment = line[line.index(";"):]
            marker = _LAYER.match(comment)
            if marker:
                layer = int(marker.group(1)) + 1 if marker.group(1) is not None else layer + 1
            z_match = _Z.match(comment)
            if z_match:
                z = float(z_match.group(1))
        command = strip_command(line)
        if not command:
            continue
        if not command.isascii():
            raise SliceError(f"{source}:{number}: non-ASCII characters in command {command[:40]!r}")
        commands.append(command)
        file_lines.append(number)
        layers.append(layer)
        zs.append(z)
    if commands:
        longest = int(np.argmax([len(c) for c in commands]))
        if len(frame(len(commands), commands[longest])) > MAX_LINE_BYTES:
            raise SliceError(f"{source}:{file_lines[longest]}: command is longer than Marlin's "
                             f"{MAX_LINE_BYTES}-byte line buffer once framed")
    return GcodeJob(commands, np.asarray(file_lines, dtype=np.int64), np.asarray(layers, dtype=np.int64),
                    np.asarray(zs, dtype=np.float64), source)
