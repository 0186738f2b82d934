"""Rich progress bars, drawn on stderr so ``--json`` output on stdout stays clean: one per stage
(:func:`stage_progress`) and the one of ``send`` (:func:`send_bar`, every kind of printer).

Example
-------
Off a terminal (here: a console on the example's stdout) a stage prints one line when it ends,
with its last status:

>>> import sys
>>> with stage_progress("Slicing", Console(file=sys.stdout)) as report:
...     for layer in range(1, 19):
...         report(layer / 18, f"layer {layer}/18")
Slicing      done  layer 18/18
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from typing import TYPE_CHECKING, Callable, Iterator

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from freeshell_fab.progress import ProgressCallback

if TYPE_CHECKING:
    from freeshell_fab.printers import SendStatus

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


def clock_text(seconds: float | None) -> str:
    """``H:MM:SS`` (``--:--`` when unknown).

    >>> clock_text(3725.4), clock_text(None)
    ('1:02:05', '--:--')
    """
    if seconds is None:
        return "--:--"
    seconds = int(seconds)
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


def temperatures_text(temps: dict) -> str:
    """``nozzle 205/210°C  bed 60/60°C`` from ``{"T": (current, target), "B": ...}`` (C)."""
    parts = []
    for name, label in (("T", "nozzle"), ("B", "bed")):
        if name in temps:
            current, target = temps[name]
            parts.append(f"{label} {current:.0f}/{target:.0f}°C" if target is not None else f"{label} {current:.0f}°C")
    return "  ".join(parts)


@contextmanager
def send_bar(console: Console | None = None) -> Iterator[Callable[["SendStatus"], None]]:
    """The bar of ``send``; yields the callback that draws a :class:`~freeshell_fab.printers.SendStatus`:
    percent, lines (a serial stream) or the printer's state (a network printer), layer, time
    left, temperatures. It appears only once the printer answered (a failed open or check
    prints just the error) and stops whatever happens."""
    columns = (
        TextColumn("[bold]Printing"), BarColumn(), TextColumn("{task.percentage:>5.1f}%"),
        TextColumn("{task.fields[what]}"), TextColumn("{task.fields[layer]}"),
        TextColumn("ETA {task.fields[eta]}"), TextColumn("{task.fields[temps]}"),
    )
    bar = Progress(*columns, console=console or stderr_console, transient=False)
    task = bar.add_task("send", total=100.0, what="", layer="", eta="--:--", temps="")

    def show(status: "SendStatus") -> None:
        if not bar.live.is_started:
            bar.start()
        what = status.state if status.lines_total is None else f"{status.lines_done}/{status.lines_total} lines"
        bar.update(task, completed=status.percent, what=what,
                   layer=f"layer {status.layer}/{status.layers}" if status.layers else "",
                   eta=clock_text(status.eta_s), temps=temperatures_text(status.temperatures))

    try:
        yield show
    finally:
        if bar.live.is_started:  # stopping a bar never drawn prints an empty line before the error
            bar.stop()
