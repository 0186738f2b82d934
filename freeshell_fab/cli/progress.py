"""Rich progress bars for the stages, drawn on stderr so ``--json`` output on stdout stays clean.

Example
-------
>>> with stage_progress("Flattening") as report:
...     layout = flatten_mesh(prepared, profile, progress=report)
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from typing import Iterator

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from freeshell_fab.progress import ProgressCallback

stderr_console = Console(stderr=True)
#: seconds between status lines of a long stage when stderr is not a terminal
HEARTBEAT_S = 10.0


@contextmanager
def stage_progress(description: str, console: Console | None = None) -> Iterator[ProgressCallback]:
    """A progress bar for one stage; yields the callback the stage reports to.

    On a terminal: a live rich bar, cleared if the stage fails. Elsewhere (logs, pipes, CI): one
    plain line when the stage finishes, nothing when it fails, and for a long stage a line with
    its status every ``HEARTBEAT_S`` seconds, so a log shows what it is doing. Either way a
    failure leaves only its one-line error on stderr."""
    console = console or stderr_console
    if not console.is_terminal:
        started = time.perf_counter()
        last = {"status": "", "shown": started}

        def remember(fraction: float, message: str = "") -> None:
            last["status"] = message
            now = time.perf_counter()
            if now - last["shown"] >= HEARTBEAT_S:
                last["shown"] = now
                console.print(f"[bold]{description:<12}[/bold] {100 * min(max(fraction, 0.0), 1.0):3.0f}%  {now - started:5.0f} s  {message}",
                              highlight=False, soft_wrap=True)

        yield remember
        console.print(f"[bold]{description:<12}[/bold] done  {last['status']}", highlight=False)
        return
    columns = (
        TextColumn("[bold]{task.description:<12}"),
        BarColumn(),
        TextColumn("{task.percentage:>3.0f}%"),
        TimeElapsedColumn(),
        TextColumn("{task.fields[status]}"),
    )
    with Progress(*columns, console=console, transient=False) as bar:
        task = bar.add_task(description, total=1.0, status="")

        def report(fraction: float, message: str = "") -> None:
            bar.update(task, completed=min(max(fraction, 0.0), 1.0), status=message)

        try:
            yield report
        except BaseException:
            bar.live.transient = True  # clear the half-drawn bar
            raise
        bar.update(task, completed=1.0)
