"""Atomic output files: a final name only ever holds a complete file.

Writers create a temporary file next to the target, and rename it over the target only once
everything was written. On any error the temporary file is removed, so a failed stage never
leaves a half-written file under a final name. What the operating system refuses (a folder that
cannot be created or written, a read-only file, a full disk, a folder where the file should go)
becomes an :class:`~freeshell_fab.errors.OutputError` naming the output path and the reason, which
the CLI prints as one line, ``error: <path>: <reason>``, with exit code 2.

Example
-------
>>> with atomic_output("plate.gcode") as f:
...     f.write("G28\\n")
4
>>> write_text_atomic("notes.txt", "G28\\n")
>>> write_text_atomic("/proc/x/plate.gcode", "G28\\n")
Traceback (most recent call last):
freeshell_fab.errors.OutputError: /proc/x/plate.gcode: cannot create folder /proc/x: no such file or directory
"""

from __future__ import annotations

import errno
import os
import stat
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Iterator

from freeshell_fab.errors import OutputError

#: errors of a write cut short by the file system, whatever else the block was doing
_WRITE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS}


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def os_reason(error: OSError) -> str:
    """The OS's reason in lower case ('no space left on device'), as the one-line errors spell it."""
    text = error.strerror or str(error)
    return text[:1].lower() + text[1:]


def make_folder(path: str | os.PathLike, what: str | os.PathLike | None = None) -> Path:
    """Create folder ``path`` (and its parents) if needed; OutputError naming ``what`` (default
    ``path``) when the OS refuses or a file stands where a folder should be."""
    folder = Path(path)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise OutputError(f"{what or folder}: {_blocking_file(folder)} is a file, not a folder") from None
    except OSError as error:
        failed = Path(error.filename) if error.filename else folder
        where = "" if what is None or Path(what) == failed else f"cannot create folder {failed}: "
        raise OutputError(f"{what or folder}: {where}{os_reason(error)}") from None
    return folder


def _blocking_file(folder: Path) -> Path:
    """The first ancestor of ``folder`` (or itself) that exists and is not a folder."""
    for candidate in [*reversed(folder.parents), folder]:
        if candidate.exists() and not candidate.is_dir():
            return candidate
    return folder


def check_writable(path: str | os.PathLike) -> None:
    """OutputError when ``path`` cannot take a file: it is a folder, or a file marked read-only.

    A read-only file is refused even where the OS would let the rename replace it (as root, or in
    a writable folder): its owner marked it so that nothing overwrites it."""
    target = Path(path)
    if target.is_dir():
        raise OutputError(f"{target}: is a folder; give a file name")
    if target.exists() and (not os.access(target, os.W_OK) or not target.stat().st_mode & 0o222):
        raise OutputError(f"{target}: the file is read-only")


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it to ``path`` when the block succeeds.

    For writers that want a file name (trimesh exports, zip archives). Raises OutputError for an
    output the OS refuses (see the module docstring); other errors of the block pass unchanged."""
    target = Path(path)
    check_writable(target)
    make_folder(target.parent, target)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part", dir=target.parent)
    except OSError as error:
        raise OutputError(f"{target}: {os_reason(error)}") from None
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.chmod(tmp_path, stat.S_IMODE(0o666 & ~_umask()))  # mkstemp makes 0600; outputs get the usual mode
        os.replace(tmp_path, target)
    except OSError as error:
        if error.errno in _WRITE_ERRNOS or error.filename in (str(tmp_path), str(target)):
            raise OutputError(f"{target}: {os_reason(error)}") from None
        raise
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def open_live_text(path: str | os.PathLike) -> IO[str]:
    """Open ``path`` for a text log written as it happens (line buffered, so a session that is
    killed still leaves what it wrote). The checks of :func:`atomic_path` come first (OutputError
    for a read-only file, a folder in the way, a folder that cannot be made); a write the file
    system refuses later is for the caller to handle (:func:`os_reason` words its cause)."""
    target = Path(path)
    check_writable(target)
    make_folder(target.parent, target)
    try:
        return open(target, "w", encoding="utf-8", newline="\n", buffering=1)
    except OSError as error:
        raise OutputError(f"{target}: {os_reason(error)}") from None


@contextmanager
def atomic_output(path: str | os.PathLike, mode: str = "w", encoding: str | None = "utf-8") -> Iterator[IO]:
    """Open a temporary file beside ``path`` for writing; it becomes ``path`` on success."""
    with atomic_path(path) as tmp:
        kwargs = {} if "b" in mode else {"encoding": encoding, "newline": "\n"}
        with open(tmp, mode, **kwargs) as handle:
            yield handle


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_output(path, "w") as handle:
        handle.write(text)


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_output(path, "wb", encoding=None) as handle:
        handle.write(data)
