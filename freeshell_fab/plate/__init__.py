"""The flat plate: rigid bevelled tiles, thermoshrinkable connectors in slots, snap interlocks.

Stage 3 of mesh -> layout -> plate -> toolpaths -> G-code -> printer. ``build_plate`` makes the
printable solids (manifold3d) in printer bed coordinates and checks them; ``save_plate`` writes
them as 3MF (objects ``tiles`` and ``connectors``) or STL; ``save_prusa_project`` as a PrusaSlicer
project (one object, two parts, fine layers in the connector band); ``fold_tiles`` is the folded
preview.

Example
-------
>>> from freeshell_fab.plate import build_plate, save_plate
>>> plate = build_plate(layout, resolve_profile("x1-pla"))
>>> save_plate(plate, "plate.3mf")
"""

from freeshell_fab.plate.build import build_plate, fold_tiles, folded_checks, save_plate
from freeshell_fab.plate.model import Plate, PlateMetrics
from freeshell_fab.plate.prusa import save_prusa_project

__all__ = ["Plate", "PlateMetrics", "build_plate", "fold_tiles", "folded_checks", "save_plate", "save_prusa_project"]
