"""Printer link: stream G-code to a Marlin printer over any pyserial port (``mock://`` by default).

Example
-------
>>> from freeshell_fab.printer import stream_gcode
>>> report = stream_gcode("plate.gcode", port="/dev/ttyACM0", baud=115200)
"""

from freeshell_fab.printer.control import StreamControl
from freeshell_fab.printer.framing import GcodeJob, checksum, frame, load_job
from freeshell_fab.printer.report import StreamReport, StreamStatus
from freeshell_fab.printer.stream import stream_gcode

__all__ = ["GcodeJob", "StreamControl", "StreamReport", "StreamStatus", "checksum", "frame", "load_job", "stream_gcode"]
