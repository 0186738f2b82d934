"""What a streaming session reports: :class:`StreamReport` at the end, :class:`StreamStatus` while
it runs (to the ``progress`` callback)."""

from __future__ import annotations

from dataclasses import dataclass, field

from pydantic import BaseModel


class StreamReport(BaseModel):
    """What happened on the link (times in the printer's clock: simulated for ``mock://``).

    ``resends``: times lines were sent again after the printer refused or lost them;
    ``probes``: times an overdue answer made the streamer ask the printer where it was;
    ``timeouts``: waits that ran out (a few in a row end the job); ``resyncs``: times the line
    counter was set again with M110 (a resend loop, or a counter that jumped past the lines
    sent); ``unknown_commands``: lines the printer did not understand (line noise turns the rest
    of a refused line into one, see the README)."""

    port: str
    lines_total: int
    lines_sent: int = 0
    lines_acked: int = 0
    resends: int = 0
    probes: int = 0
    timeouts: int = 0
    resyncs: int = 0
    errors: int = 0
    unknown_commands: int = 0
    warnings: list[str] = []
    seconds: float = 0.0
    completed: bool = False
    stopped_at_line: int | None = None
    resume_hint: str | None = None
    firmware: str | None = None
    capabilities: dict[str, bool] = {}
    flow_control: str = "ping-pong"
    resend_sends_ok: bool | None = None
    temperatures: dict[str, tuple[float, float | None]] = {}


@dataclass
class StreamStatus:
    """Progress of a running job, passed to the ``progress`` callback."""

    state: str
    lines_done: int
    lines_total: int
    layer: int
    layers: int
    z_mm: float
    elapsed_s: float
    eta_s: float | None
    temperatures: dict = field(default_factory=dict)

    @property
    def percent(self) -> float:
        """Lines done as a percentage of the job (0..100)."""
        return 100.0 * self.lines_done / self.lines_total if self.lines_total else 100.0
