"""A PrusaSlicer project of the plate: one object, parts ``tiles`` and ``connectors``, fine band layers.

PrusaSlicer drops every object of a 3MF onto the bed (checked with PrusaSlicer 2.5: the
``connectors`` object of a two-object plate prints at z 0-0.48 instead of 0.96-1.44), and it keeps
3MF components as separate objects. So this file holds ONE object whose mesh is the tiles' triangles
followed by the connectors' triangles; ``Metadata/Slic3r_PE_model.config`` splits it into two parts
by triangle range, and ``Metadata/Prusa_Slicer_layer_config_ranges.xml`` gives the connector band
the fine layer height (PrusaSlicer then prints 0.06 mm layers from 0.96 to 1.44, coarse elsewhere).

Example
-------
>>> profile = resolve_profile("mk4-pla")
>>> save_prusa_project(build_plate(load_layout("layout.json"), profile), profile, "plate.prusa.3mf")
>>> Path("plate.prusa.3mf").stat().st_size > 0
True
"""

from __future__ import annotations

import os
import zipfile

import numpy as np

from freeshell_fab.fileio import atomic_path

_CONTENT_TYPES = """<?xml version="1.0" encoding="UTF-8"?>
<Types xmlns="http://schemas.openxmlformats.org/package/2006/content-types">
 <Default Extension="rels" ContentType="application/vnd.openxmlformats-package.relationships+xml"/>
 <Default Extension="model" ContentType="application/vnd.ms-package.3dmanufacturing-3dmodel+xml"/>
</Types>
"""
_RELS = """<?xml version="1.0" encoding="UTF-8"?>
<Relationships xmlns="http://schemas.openxmlformats.org/package/2006/relationships">
 <Relationship Target="/3D/3dmodel.model" Id="rel0" Type="http://schemas.microsoft.com/3dmanufacturing/2013/01/3dmodel"/>
</Relationships>
"""


def save_prusa_project(plate, profile, path: str | os.PathLike) -> None:
    """Write ``plate`` as a PrusaSlicer 3MF project (see the module docstring), atomically.

    ``profile``: its ``process.connector_layer_height_mm`` is the band's layer height (mm).
    Example: ``save_prusa_project(plate, resolve_profile("mk4-pla"), "plate.prusa.3mf")``."""
    parts = [(name, solid.to_mesh64()) for name, solid in (("tiles", plate.tiles), ("connectors", plate.connectors)) if not solid.is_empty()]
    vertices, triangles, ranges, offset = [], [], [], 0
    for name, mesh in parts:
        v = np.asarray(mesh.vert_properties)[:, :3]
        t = np.asarray(mesh.tri_verts, dtype=np.int64)
        first = sum(len(x) for x in triangles)
        ranges.append((name, first, first + len(t) - 1))
        vertices.append(v)
        triangles.append(t + offset)
        offset += len(v)
    V, T = np.concatenate(vertices), np.concatenate(triangles)
    vertex_xml = "".join(f'<vertex x="{x:.6f}" y="{y:.6f}" z="{z:.6f}"/>' for x, y, z in V)
    triangle_xml = "".join(f'<triangle v1="{a}" v2="{b}" v3="{c}"/>' for a, b, c in T)
    model = (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        '<model unit="millimeter" xml:lang="en-US" xmlns="http://schemas.microsoft.com/3dmanufacturing/core/2015/02" '
        'xmlns:slic3rpe="http://schemas.slic3r.org/3mf/2017/06">\n'
        ' <metadata name="slic3rpe:Version3mf">1</metadata>\n'
        f' <resources><object id="1" type="model"><mesh><vertices>{vertex_xml}</vertices>'
        f'<triangles>{triangle_xml}</triangles></mesh></object></resources>\n'
        ' <build><item objectid="1" transform="1 0 0 0 1 0 0 0 1 0 0 0" printable="1"/></build>\n'
        "</model>\n"
    )
    volumes = "".join(
        f'  <volume firstid="{first}" lastid="{last}">\n'
        f'   <metadata type="volume" key="name" value="{name}"/>\n'
        '   <metadata type="volume" key="volume_type" value="ModelPart"/>\n'
        "  </volume>\n"
        for name, first, last in ranges
    )
    config = (
        '<?xml version="1.0" encoding="UTF-8"?>\n<config>\n <object id="1" instances_count="1">\n'
        '  <metadata type="object" key="name" value="freeshell plate"/>\n'
        f"{volumes} </object>\n</config>\n"
    )
    z0, z1 = plate.connector_band_mm
    layer_ranges = (
        '<?xml version="1.0" encoding="utf-8"?>\n<objects>\n <object id="1">\n'
        f'  <range min_z="{z0:g}" max_z="{z1:g}">\n'
        '   <option opt_key="extruder">0</option>\n'
        f'   <option opt_key="layer_height">{profile.process.connector_layer_height_mm:g}</option>\n'
        "  </range>\n </object>\n</objects>\n"
    )
    with atomic_path(path) as tmp:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as archive:
            archive.writestr("[Content_Types].xml", _CONTENT_TYPES)
            archive.writestr("_rels/.rels", _RELS)
            archive.writestr("3D/3dmodel.model", model)
            archive.writestr("Metadata/Slic3r_PE_model.config", config)
            archive.writestr("Metadata/Prusa_Slicer_layer_config_ranges.xml", layer_ranges)
