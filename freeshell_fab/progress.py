"""Progress reporting without a UI dependency in the stages, and durations as people read them.

A stage takes ``progress: ProgressCallback | None`` and calls it with the fraction done (0..1)
and a short status; the CLI turns the calls into a rich progress bar
(:func:`freeshell_fab.cli.progress.stage_progress`).

Example
-------
>>> def flatten(V, F, progress: ProgressCallback | None = None):
...     report = progress or no_progress
...     for it in range(10):
...         report(it / 10, f"outer iteration {it}")
"""

from __future__ import annotations

from contextlib import AbstractContextManager
from typing import Callable

ProgressCallback = Callable[[float, str], None]

#: ``factory(stage_title)`` -> a context manager yielding the stage's :data:`ProgressCallback`
#: (the CLI passes its rich ``stage_progress``)
ProgressFactory = Callable[[str], AbstractContextManager[ProgressCallback]]


def no_progress(fraction: float, message: str = "") -> None:
    """The default callback: report nothing."""


def duration_text(seconds: float) -> str:
    """A duration in seconds as people read it: ``42.0 s``, ``17 min``, ``2 h 05 min``.

    >>> duration_text(7500)
    '2 h 05 min'
    """
    seconds = float(seconds)
    if seconds < 60:
        return f"{seconds:.1f} s"
    minutes = int(round(seconds / 60))
    hours, minutes = divmod(minutes, 60)
    return f"{hours} h {minutes:02d} min" if hours else f"{minutes} min"
