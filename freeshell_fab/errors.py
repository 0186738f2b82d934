"""User-facing errors.

Every stage raises a subclass of :class:`FreeshellError` for bad input or a failed job. The CLI
prints its message as one line (``error: <message>``) and exits with ``exit_code``; no traceback.
The message names the file, the field or the line it is about.

Example
-------
>>> error = MeshError("mask.obj: 3 non-manifold edges (first at vertices 4-9)")
>>> f"error: {error}", error.exit_code
('error: mask.obj: 3 non-manifold edges (first at vertices 4-9)', 2)
"""


class FreeshellError(Exception):
    """Base class: a one-line message for the user and the CLI exit code."""

    exit_code = 2


class MeshError(FreeshellError):
    """The input mesh cannot be read or is unusable as a FreeShell target."""


class ProfileError(FreeshellError):
    """A profile file or value is invalid, unknown, or out of its allowed range."""


class LayoutError(FreeshellError):
    """A layout file is invalid, or flattening cannot meet the material's limits."""


class PlateError(FreeshellError):
    """The flat plate cannot be built or does not fit the printer."""


class SliceError(FreeshellError):
    """Toolpaths or G-code cannot be produced, or a G-code file is invalid."""


class OutputError(FreeshellError):
    """An output file or folder cannot be written: the message names the path and the OS's reason."""


class PrinterError(FreeshellError):
    """The printer link failed; the message says where the job stopped and how to resume."""

    exit_code = 1


class DestinationError(FreeshellError):
    """A printer destination is malformed: a ``--port`` URL, a ``--fleet`` file, a missing
    credential, a link option out of range (``--baud``, ``--window``, ``--resume-from-line``), or
    a file the destination cannot print (bad input: exit 2)."""


class PrintStopped(PrinterError):
    """A print that stopped part-way, typed: which plate (1-based, None for a lone file), which
    file line the printer had not yet acknowledged (None: resend the plate whole or it never
    started), the command that finishes the job (``resume``, once the job knows it), the
    :class:`~freeshell_fab.printers.PlateResult` of every plate, and the serial streamer's
    :class:`~freeshell_fab.printer.report.StreamReport` of the stopped plate (``report``).

    >>> stop = PrintStopped("link lost at line 300 of plate.gcode (N291)", line=300)
    >>> stop.line, stop.plate, stop.resume
    (300, None, None)
    """

    def __init__(self, message: str, *, plate: int | None = None, line: int | None = None,
                 resume: str | None = None, results: "list | None" = None, report: "object | None" = None):
        super().__init__(message)
        self.plate, self.line, self.resume = plate, line, resume
        self.results = list(results or [])
        self.report = report
