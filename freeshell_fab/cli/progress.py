"""Rich progress bars for the stages, drawn on stderr so ``--json`` output on stdout stays clean.

Example
-------
>>> with stage_progress("Flattening") as report:
...     layout = flatten_mesh(prepared, profile, progress=report)
"""

from __future__ import annotations

from contextlib import contextmanager
from typing import Iterator

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from freeshell_fab.progress import ProgressCallback

stderr_console = Console(stderr=True)


@contextmanager
def stage_progress(description: str, console: Console | None = None) -> Iterator[ProgressCallback]:
    """A progress bar for one stage; yields the callback the stage reports to.

    On a terminal: a live rich bar, cleared if the stage fails. Elsewhere (logs, pipes, CI): one
    plain line when the stage finishes, nothing when it fails. Either way a failure leaves only
    its one-line error on stderr."""
    console = console or stderr_console
    if not console.is_terminal:
        last = {"status": ""}

        def remember(fraction: float, message: str = "") -> None:
            last["status"] = message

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
