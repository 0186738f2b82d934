"""Printer link: stream G-code to a Marlin printer over any pyserial port (``mock://`` by default).

Example
-------
>>> from freeshell_fab.printer import stream_gcode
>>> _ = Path("home.gcode").write_text("G28\\nG1 X10 Y10 F3000\\n")
>>> report = stream_gcode("home.gcode", port="mock://", baud=115200)   # a real printer: port="/dev/ttyACM0"
>>> report.completed, report.lines_acked, report.firmware
(True, 2, 'Marlin 2.1.2 (freeshell mock)')
"""

from freeshell_fab.printer.control import StreamControl
from freeshell_fab.printer.framing import GcodeJob, checksum, frame, load_job
from freeshell_fab.printer.report import StreamReport, StreamStatus
from freeshell_fab.printer.stream import stream_gcode

__all__ = ["GcodeJob", "StreamControl", "StreamReport", "StreamStatus", "checksum", "frame", "load_job", "stream_gcode"]
