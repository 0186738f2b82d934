"""The job's typed record: ``job.json`` (:class:`JobReport`) and the job folder's file names.

Both the orchestration (:mod:`freeshell_fab.job.run`) and the page (:mod:`freeshell_fab.job.report`)
read these models; neither imports the other's internals.

Example
-------
>>> JobReport.model_validate_json(Path("mask-job/job.json").read_text()).status
'printed'
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, Field

from freeshell_fab import __version__
from freeshell_fab.fidelity.tolerances import ToleranceMetrics
from freeshell_fab.flatten.closing import ClosingDesign

JOB_FORMAT = "freeshell-job/1"

#: The job folder's files, by role. Earlier jobs' files under these names are removed at the start,
#: so the folder only ever describes one job.
JOB_FILES = {
    "target": "target.obj",
    "layout": "layout.json",
    "layout_svg": "layout.svg",
    "plate": "plate.3mf",
    "gcode": "plate.gcode",
    "gcode_3mf": "plate.gcode.3mf",
    "printer_log": "printer.log",
    "report": "report.html",
    "job": "job.json",
}

#: The per-plate G-code of a layout split over several plates (``plate1.gcode``, ...; a Bambu
#: printer gets one ``plate.gcode.3mf`` holding every plate instead).
PLATE_GCODE_PATTERN = "plate{}.gcode"

#: Stage titles, in order, as shown by the progress display.
STAGE_TITLES = {
    "mesh": "Mesh",
    "flatten": "Flattening",
    "predict": "Prediction",
    "plate": "Plate",
    "slice": "Slicing",
    "send": "Printing",
}


class StageReport(BaseModel):
    """One finished stage: its wall time (s, file writing included), its files and metrics."""

    name: Literal["mesh", "flatten", "predict", "plate", "slice", "send"]
    seconds: float
    files: list[str] = Field(default_factory=list)
    metrics: dict[str, Any] = Field(default_factory=dict)


class Check(BaseModel):
    """A check made before anything is sent to the printer; a failed ``error`` check stops the
    job, a failed ``warning`` check is reported and the job goes on."""

    name: Literal["fits_bed", "shrink", "can_stream", "destination", "closing"]
    passed: bool
    message: str
    severity: Literal["error", "warning"] = "error"


class ProfileSummary(BaseModel):
    """The resolved profile the job used (units in field names)."""

    name: str
    printer: str
    printer_flavor: str
    can_stream: bool
    material: str
    material_vendor: str
    bath_temperature_c: float
    material_shrink_rate: float = Field(description="the material's rate at the bath temperature")
    usable_shrink_rate: float = Field(description="less the process's safety margin: what flattening used")


class CutLinkage(BaseModel):
    """A cut (connector-less) linkage: tiles ``tiles`` meet along target edge ``vertices``."""

    tiles: tuple[int, int]
    vertices: tuple[int, int]


class HeatingInstructions(BaseModel):
    """How to turn the printed plate into the shell (the paper, sections 6-7): the bath to heat in
    (degrees C; the layout is designed to close from ``design_temperature_c`` up). ``cut_linkages``:
    the cut edges inside the parts; ``snap_order``: for a layout split into parts, how to snap
    them together at their numbered joins, step by step (empty for one piece)."""

    bath_temperature_c: float
    design_temperature_c: float | None = None
    minimum_minutes: float
    steps: list[str]
    cut_linkages: list[CutLinkage]
    snap_order: list[str] = Field(default_factory=list)


class PrinterSession(BaseModel):
    """What happened on the printer link: the streamer's StreamReport, or the network printers'
    plate results (``baud`` None)."""

    port: str
    baud: int | None
    status: Literal["completed", "failed"]
    summary: dict[str, Any] = Field(default_factory=dict)
    error: str | None = None
    resume_command: str | None = Field(default=None, description="how to continue a stopped job")
    log_file: str | None = None


class OfflinePrint(BaseModel):
    """The file to print when nothing is streamed (a printer that cannot stream, or --dry-run)."""

    file: str
    reason: str
    instructions: list[str]


class PlateFile(BaseModel):
    """One bed load to print, in order: plate ``plate`` (1..) is the G-code ``file`` in the job
    folder, or the ``member`` of a multi-plate ``.gcode.3mf`` (``Metadata/plate_<k>.gcode``, what
    a Bambu printer is told to print). ``parts``: the parts of a split layout it holds (1-based;
    empty for a layout in one piece); ``status``: ``ready``, ``printed`` (every line
    acknowledged) or ``failed``."""

    plate: int = Field(ge=1)
    file: str
    member: str | None = None
    parts: list[int] = Field(default_factory=list)
    tiles: int
    size_mm: tuple[float, float]
    estimated_seconds: float
    filament_g: float
    status: Literal["ready", "printed", "failed"] = "ready"


class JobError(BaseModel):
    """Where and why the job stopped."""

    stage: str
    kind: str
    message: str


class JobReport(BaseModel):
    """``job.json``: everything the job did, in order (format ``freeshell-job/1``)."""

    format: Literal["freeshell-job/1"] = JOB_FORMAT
    version: str = __version__
    started_utc: str
    mesh: str
    out_dir: str
    profile: ProfileSummary
    mesh_options: dict[str, Any]
    dry_run: bool
    status: Literal["running", "printed", "dry-run", "offline", "failed"] = "running"
    stages: list[StageReport] = Field(default_factory=list)
    files: dict[str, str] = Field(default_factory=dict, description="role -> file name in out_dir")
    plates: list[PlateFile] = Field(default_factory=list, description="the G-code of every plate, in printing order")
    checks: list[Check] = Field(default_factory=list)
    heating: HeatingInstructions | None = None
    closing: ClosingDesign | None = Field(default=None, description="what the flattening chose so that every connector closes")
    prediction: ToleranceMetrics | None = Field(default=None, description="the simulated prints of the layout")
    printer: PrinterSession | None = None
    offline: OfflinePrint | None = None
    error: JobError | None = None
    seconds: float = 0.0

    def stage(self, name: str) -> StageReport | None:
        """The report of stage ``name`` if it finished, else None."""
        return next((s for s in self.stages if s.name == name), None)
