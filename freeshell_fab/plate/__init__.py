"""The flat plate: rigid bevelled tiles, thermoshrinkable connectors in slots, snap interlocks.

Stage 3 of mesh -> layout -> plate -> toolpaths -> G-code -> printer. ``build_plate`` makes the
printable solids (manifold3d) in printer bed coordinates and checks them; ``save_plate`` writes
them as 3MF (objects ``tiles`` and ``connectors``) or STL; ``save_prusa_project`` as a PrusaSlicer
project (one object, two parts, fine layers in the connector band); ``fold_tiles`` is the folded
preview. A layout split into parts (:mod:`.split`) gives several plates: ``build_plates`` packs
the parts on bed-sized plates (:mod:`.packing`), ``save_plates`` writes them into one 3MF.

Example
-------
>>> from freeshell_fab.plate import build_plate, save_plate
>>> plate = build_plate(load_layout("layout.json"), resolve_profile("x1-pla"))
>>> save_plate(plate, "plate.3mf")
>>> plate.metrics.tile_volume_mm3 > 0
True
"""

from freeshell_fab.plate.build import build_plate, build_plates, fold_tiles, folded_checks, save_plate, save_plates
from freeshell_fab.plate.model import Plate, PlateMetrics
from freeshell_fab.plate.prusa import save_prusa_project

__all__ = ["Plate", "PlateMetrics", "build_plate", "build_plates", "fold_tiles", "folded_checks", "save_plate", "save_plates",
           "save_prusa_project"]
