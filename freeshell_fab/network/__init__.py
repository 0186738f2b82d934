"""Network printers: OctoPrint, Moonraker (Klipper), Bambu Lab LAN mode and PrusaLink, one or a fleet.

The data flow ends here for printers reached over the network: a plate file (``.gcode``, or a
Bambu ``.gcode.3mf``) is uploaded, started and followed to its end. ``--port`` URLs are parsed by
:mod:`~freeshell_fab.network.destination`; each kind has its client module; :mod:`~freeshell_fab.network.fleet`
sends plates to the next idle printer and is their :class:`~freeshell_fab.printers.Printer`.
The MQTT client (Bambu) is the ``network`` extra.

Example
-------
>>> is_network_port("octoprint://octopi.local"), is_network_port("/dev/ttyACM0"), is_network_port("mock://")
(True, False, False)
>>> parse_destination("moonraker://voron.local", env={})
Destination(kind='moonraker', host='voron.local', port=7125, tls=False, options={}, secret=None, password=None)
>>> fleet = Fleet.from_options(["octoprint://octopi.local"], api_key="0123456789ABCDEF", env={})
>>> fleet.label, fleet.send_args()   # no credential in either
('octoprint://octopi.local', ['--port', 'octoprint://octopi.local'])

``fleet.print_plates([PrintFile(Path("plate.gcode"))], progress, SessionLog())`` then uploads and
follows the plate (the tests run it against real OctoPrint, Moonraker and mock Bambu servers).
"""

from freeshell_fab.network.destination import Destination, is_network_port, parse_destination
from freeshell_fab.network.fleet import Fleet, load_fleet
from freeshell_fab.printers import BedSize, PlateResult, PrintFile, SendStatus, SessionLog

__all__ = ["BedSize", "Destination", "Fleet", "PlateResult", "PrintFile", "SendStatus", "SessionLog",
           "is_network_port", "load_fleet", "parse_destination"]
