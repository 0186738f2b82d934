"""Offline job files: plain ``.gcode`` or the Bambu ``.gcode.3mf`` archive an X1 prints from SD.

The archive is a 3MF zip holding ``Metadata/plate_1.gcode``, ``Metadata/plate_1.gcode.md5``
(upper-case hex MD5 of the G-code bytes), ``Metadata/slice_info.config`` (printer model, nozzle,
predicted seconds, weight, filament), ``Metadata/plate_1.png`` (a top-view thumbnail drawn here
from the plate footprint, PNG written with zlib and struct), ``[Content_Types].xml``,
``_rels/.rels`` and ``3D/3dmodel.model``. Files are written atomically.

A layout split over several plates (:func:`save_gcode_plates`) gives, as Bambu Studio writes a
multi-plate archive, ``Metadata/plate_<k>.gcode`` (with its ``.md5`` and ``plate_<k>.png``) for
every plate k, one ``<plate>`` per plate in ``slice_info.config`` (``index`` k, its prediction,
weight and filament) and ``Metadata/model_settings.config`` naming each plate's G-code and
thumbnail; for a Marlin printer, one file per plate: ``plate.gcode`` -> ``plate1.gcode``,
``plate2.gcode``, ...

Example
-------
>>> profile = resolve_profile("x1-pla")
>>> program = write_gcode(slice_plate(build_plate(load_layout("layout.json"), profile), profile), profile)
>>> save_gcode(program, "plate.gcode.3mf", profile)
>>> sorted(zipfile.ZipFile("plate.gcode.3mf").namelist())[:3]
['3D/3dmodel.model', 'Metadata/plate_1.gcode', 'Metadata/plate_1.gcode.md5']
"""

from __future__ import annotations

import hashlib
import os
import struct
import zipfile
import zlib
from xml.sax.saxutils import quoteattr

import numpy as np

from freeshell_fab import __version__
from freeshell_fab.errors import SliceError
from freeshell_fab.fileio import atomic_path, write_text_atomic
from freeshell_fab.slicer.paths import scanline_fill

THUMBNAIL_PX = 256
_BACKGROUND = (32, 32, 36)
_TILE = (236, 160, 48)
_CONNECTOR = (64, 160, 255)

CONTENT_TYPES = """<?xml version="1.0" encoding="UTF-8"?>
<Types xmlns="http://schemas.openxmlformats.org/package/2006/content-types">
 <Default Extension="rels" ContentType="application/vnd.openxmlformats-package.relationships+xml"/>
 <Default Extension="model" ContentType="application/vnd.ms-package.3dmanufacturing-3dmodel+xml"/>
 <Default Extension="png" ContentType="image/png"/>
 <Default Extension="gcode" ContentType="text/x.gcode"/>
</Types>
"""

RELS = """<?xml version="1.0" encoding="UTF-8"?>
<Relationships xmlns="http://schemas.openxmlformats.org/package/2006/relationships">
 <Relationship Target="/3D/3dmodel.model" Id="rel-1" Type="http://schemas.microsoft.com/3dmanufacturing/2013/01/3dmodel"/>
 <Relationship Target="/Metadata/plate_1.png" Id="rel-2" Type="http://schemas.openxmlformats.org/package/2006/relationships/metadata/thumbnail"/>
</Relationships>
"""

MODEL = f"""<?xml version="1.0" encoding="UTF-8"?>
<model unit="millimeter" xml:lang="en-US" xmlns="http://schemas.microsoft.com/3dmanufacturing/core/2015/02" xmlns:BambuStudio="http://schemas.bambulab.com/package/2021">
 <metadata name="Application">freeshell-fab {__version__}</metadata>
 <metadata name="BambuStudio:3mfVersion">1</metadata>
 <resources/>
 <build/>
</model>
"""


def png_bytes(rgb: np.ndarray) -> bytes:
    """Encode an (h, w, 3) uint8 image as PNG (8-bit RGB, no filtering).

    >>> png_bytes(np.zeros((2, 2, 3), np.uint8))[:8] == b"\\x89PNG\\r\\n\\x1a\\n"
    True
    """
    h, w, _ = rgb.shape
    raw = np.concatenate([np.zeros((h, 1), np.uint8), rgb.reshape(h, w * 3)], axis=1).tobytes()

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b""))


def _paint(image: np.ndarray, region, colour: tuple[int, int, int]) -> None:
    """Fill the pixels whose centres lie in ``region`` (already in pixel units, y up)."""
    if region is None or region.is_empty():
        return
    size = image.shape[0]
    for line in scanline_fill(region, 1.0, 0.0):
        (x0, y), (x1, _) = line[np.argsort(line[:, 0])]
        row = size - 1 - int(np.floor(y))
        lo, hi = int(np.ceil(x0 - 0.5)), int(np.floor(x1 - 0.5))
        if 0 <= row < size and hi >= lo:
            image[row, max(lo, 0): min(hi, size - 1) + 1] = colour


def thumbnail(program, size: int = THUMBNAIL_PX) -> np.ndarray:
    """A top view (size x size RGB, uint8) of the plate: tiles orange, connectors blue."""
    image = np.empty((size, size, 3), np.uint8)
    image[:] = _BACKGROUND
    xmin, ymin, xmax, ymax = program.stats.bbox_mm
    scale = 0.92 * size / max(xmax - xmin, ymax - ymin, 1e-6)
    cx, cy = (xmin + xmax) / 2, (ymin + ymax) / 2

    def to_pixels(region):
        if region is None:
            return None
        return region.translate((-cx, -cy)).scale((scale, scale)).translate((size / 2, size / 2))

    _paint(image, to_pixels(program.footprint), _TILE)
    _paint(image, to_pixels(program.connector_footprint), _CONNECTOR)
    return image


def slice_info_plates(programs, profile) -> str:
    """``Metadata/slice_info.config`` of a multi-plate archive: one ``<plate>`` per program, ``index`` 1, 2, ..."""
    plates = "".join(_plate_info(program, profile, index) for index, program in enumerate(programs, 1))
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n<config>\n  <header>\n'
        '    <header_item key="X-BBL-Client-Type" value="slicer"/>\n'
        f'    <header_item key="X-BBL-Client-Version" value={quoteattr("freeshell-fab " + __version__)}/>\n'
        f"  </header>\n{plates}</config>\n"
    )


def _plate_info(program, profile, index: int) -> str:
    """One ``<plate>`` of ``slice_info.config``."""
    printer, material = profile.printer, profile.material
    used_m = program.stats.filament_mm / 1000.0
    items = {
        "index": str(index),
        "printer_model_id": printer.bambu_model_id or "",
        "nozzle_diameters": f"{printer.nozzle_diameter_mm:g}",
        "timelapse_type": "0",
        "prediction": f"{program.stats.estimated_seconds:.0f}",
        "weight": f"{program.stats.filament_g:.2f}",
        "outside": "false",
        "support_used": "false",
        "label_object_enabled": "false",
    }
    meta = "\n".join(f'    <metadata key="{k}" value={quoteattr(v)}/>' for k, v in items.items())
    name = "freeshell-plate" if index == 1 else f"freeshell-plate-{index}"
    return (
        f'  <plate>\n{meta}\n'
        f'    <object identify_id="{index}" name="{name}" skipped="false"/>\n'
        f'    <filament id="1" type="PLA" color="#FFFFFF" used_m="{used_m:.2f}" used_g="{program.stats.filament_g:.2f}"'
        f" vendor={quoteattr(material.vendor)} name={quoteattr(material.name)}/>\n"
        "  </plate>\n"
    )


def model_settings(count: int) -> str:
    """``Metadata/model_settings.config`` of a multi-plate archive: each plate's id, G-code and thumbnail."""
    plates = "".join(
        "  <plate>\n"
        f'    <metadata key="plater_id" value="{k}"/>\n'
        f'    <metadata key="plater_name" value="plate {k}"/>\n'
        '    <metadata key="locked" value="false"/>\n'
        f'    <metadata key="gcode_file" value="Metadata/plate_{k}.gcode"/>\n'
        f'    <metadata key="thumbnail_file" value="Metadata/plate_{k}.png"/>\n'
        "  </plate>\n"
        for k in range(1, count + 1)
    )
    return f'<?xml version="1.0" encoding="UTF-8"?>\n<config>\n{plates}</config>\n'


def check_gcode_output(path: str | os.PathLike, profile) -> None:
    """Raise SliceError unless ``path`` is a ``.gcode``, or a ``.gcode.3mf`` for a ``bambu``
    flavour printer. Commands call it before slicing, so a wrong name fails at once.

    >>> check_gcode_output("plate.gcode.3mf", resolve_profile("mk4-pla"))
    Traceback (most recent call last):
    freeshell_fab.errors.SliceError: plate.gcode.3mf: a .gcode.3mf archive is for Bambu printers; ...
    """
    name = os.fspath(path)
    lower = name.lower()
    if not (lower.endswith(".gcode") or lower.endswith(".gcode.3mf")):
        raise SliceError(f"{name}: unknown output type; use .gcode or .gcode.3mf")
    if lower.endswith(".gcode.3mf") and profile.printer.flavor != "bambu":
        raise SliceError(
            f"{name}: a .gcode.3mf archive is for Bambu printers; printer '{profile.printer.name}' "
            f"is {profile.printer.flavor}, write a .gcode file instead"
        )


def save_gcode(program, path: str | os.PathLike, profile) -> None:
    """Write ``program`` to ``path``: ``.gcode`` as text, ``.gcode.3mf`` as the Bambu archive (only
    for a ``bambu`` flavour printer). Raises SliceError for another extension or a flavour mismatch
    (:func:`check_gcode_output`).
    """
    check_gcode_output(path, profile)
    name = os.fspath(path)
    if name.lower().endswith(".gcode.3mf"):
        _write_archive(name, [program], profile)
    else:
        write_text_atomic(name, program.text)


def plate_gcode_names(path: str | os.PathLike, count: int) -> list[str]:
    """The files :func:`save_gcode_plates` writes for ``count`` plates: ``path`` itself for one
    plate or a ``.gcode.3mf``, else ``<stem>1.gcode``, ``<stem>2.gcode``, ...

    >>> plate_gcode_names("job/plate.gcode", 2)
    ['job/plate1.gcode', 'job/plate2.gcode']
    """
    name = os.fspath(path)
    if count == 1 or name.lower().endswith(".gcode.3mf"):
        return [name]
    stem = name[: -len(".gcode")] if name.lower().endswith(".gcode") else name
    return [f"{stem}{k}.gcode" for k in range(1, count + 1)]


def save_gcode_plates(programs: list, path: str | os.PathLike, profile) -> list[str]:
    """Write one program per plate (see the module docstring); one program is :func:`save_gcode`.
    Returns the files written (:func:`plate_gcode_names`). Raises SliceError like ``save_gcode``.

    >>> profile = resolve_profile("x1-pla")
    >>> program = write_gcode(slice_plate(build_plate(load_layout("layout.json"), profile), profile), profile)
    >>> save_gcode_plates([program, program], "plate.gcode.3mf", profile)   # two plates, one archive
    ['plate.gcode.3mf']
    """
    check_gcode_output(path, profile)
    names = plate_gcode_names(path, len(programs))
    if len(programs) == 1:
        save_gcode(programs[0], path, profile)
    elif len(names) == 1:
        _write_archive(names[0], programs, profile)
    else:
        for program, name in zip(programs, names):
            write_text_atomic(name, program.text)
    return names


def _write_archive(name: str, programs: list, profile) -> None:
    """The ``.gcode.3mf`` archive of one or several plates, atomically."""
    members = {"[Content_Types].xml": CONTENT_TYPES, "_rels/.rels": RELS, "3D/3dmodel.model": MODEL}
    for k, program in enumerate(programs, 1):
        gcode = program.text.encode("utf-8")
        members[f"Metadata/plate_{k}.gcode"] = gcode
        members[f"Metadata/plate_{k}.gcode.md5"] = hashlib.md5(gcode).hexdigest().upper()
    members["Metadata/slice_info.config"] = slice_info_plates(programs, profile)
    if len(programs) > 1:
        members["Metadata/model_settings.config"] = model_settings(len(programs))
    for k, program in enumerate(programs, 1):
        members[f"Metadata/plate_{k}.png"] = png_bytes(thumbnail(program))
    with atomic_path(name) as tmp:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as archive:
            for member, data in members.items():
                archive.writestr(member, data)
