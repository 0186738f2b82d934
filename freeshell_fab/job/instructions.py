"""What the user does by hand: heat the plate into its shell, or print the file offline.

Example
-------
>>> heating = heating_instructions(load_layout("layout.json"), resolve_profile("x1-pla"))
>>> heating.bath_temperature_c, heating.design_temperature_c, len(heating.cut_linkages)
(79.0, 75.0, 15)
"""

from __future__ import annotations

import shlex
from pathlib import Path
from typing import TYPE_CHECKING

from freeshell_fab.job.model import CutLinkage, HeatingInstructions, OfflinePrint

if TYPE_CHECKING:
    from freeshell_fab.layout import Layout
    from freeshell_fab.profiles import Profile


def heating_instructions(layout: "Layout", profile: "Profile") -> HeatingInstructions:
    """What to do with the printed plate: bath temperature (degrees C, the profile's heat
    temperature), time (min), cut edges.

    The paper heats the plate in water for more than one minute (at 75 C in its experiments, 85 C
    for the showcased shells); the cut linkages have interlocks that do not close by themselves
    and are snapped together by hand before the PLA hardens again.

    Example
    -------
    >>> heating_instructions(load_layout("layout.json"), resolve_profile("x1-pla")).cut_linkages[0]
    CutLinkage(tiles=(15, 75), vertices=(31, 63))
    """
    faces, verts, kept = layout.linkage_arrays()
    inside = layout.part_array()[faces[:, 0]] == layout.part_array()[faces[:, 1]]  # joins between parts come later
    cut = [CutLinkage(tiles=(int(f), int(g)), vertices=(int(i), int(j)))
           for (f, g), (i, j) in zip(faces[~kept & inside], verts[~kept & inside])]
    temp, design = profile.heat_temperature_c(), profile.process.bath_temperature_c
    tolerance = profile.process.bath_tolerance_c
    split = layout.split
    what = f"each of the {len(split.parts)} parts" if split is not None else "the plate"
    material = profile.material
    why = (f": the gaps are designed for the {profile.shrink_rate():.3f} shrink of {design:g} C, and at "
           f"{temp - tolerance:g}-{temp + tolerance:g} C {material.name} shrinks {material.shrink_rate_near(temp - tolerance):.3f}-"
           f"{material.shrink_rate_near(temp + tolerance):.3f}, the margin that lets every connector close" if temp > design else "")
    steps = [
        f"Heat water to {temp:g} C and keep it within +-{tolerance:g} C (a sous-vide stick, or a pot with a "
        f"thermometer){why}.",
        f"Put {what} in, fully submerged, and leave it for at least 1 minute, until the tiles "
        "have stopped moving and every connector has pulled its two tiles edge to edge "
        "(the paper heats for more than 1 minute at 75 C; its showcase shells went into 85 C water).",
    ]
    snap_order = []
    if split is not None:
        from freeshell_fab.flatten.parts_svg import snap_steps

        snap_order = snap_steps(layout)
        steps.append(f"While the parts are still soft, snap them together at their {len(split.joins)} numbered "
                     "joins (number k on one part onto number k on the other), in the order listed below; "
                     "reheat a part for a few seconds if it has hardened.")
    if cut:
        steps.append(f"While it is still soft, snap the {len(cut)} cut edges listed below together "
                     "by hand (their interlocks do not close by themselves), then hold the shell "
                     "until it cools.")
    else:
        steps.append("Take the shell out and let it cool; there are no cut edges to join.")
    hottest = max(profile.material.shrink_rate)
    steps.append(f"If a gap stays open, reheat it in a hotter bath: {profile.material.name} shrinks more "
                 f"when hotter (its rate is measured up to {hottest:g} C).")
    return HeatingInstructions(bath_temperature_c=temp, design_temperature_c=design, minimum_minutes=1.0, steps=steps,
                               cut_linkages=cut, snap_order=snap_order)


def offline_instructions(profile: "Profile", gcode: Path, port: str, reason: str, later: list[Path] = (),
                         plates: int = 1) -> OfflinePrint:
    """How to print the G-code file when the job did not stream it.

    ``gcode`` is the G-code file's path; ``reason`` is ``can_stream`` (the printer takes files
    only, e.g. a Bambu X1) or ``dry_run``; ``later``: the next plates' files of a split layout,
    printed one after the other; ``plates``: how many plates there are (several in one
    ``.gcode.3mf`` archive when ``later`` is empty).

    Example
    -------
    >>> offline_instructions(resolve_profile("x1-pla"), Path("job/plate.gcode.3mf"), "mock://", "can_stream").instructions[0]
    "Copy plate.gcode.3mf to the printer's microSD card (FAT32), e.g. with a card reader."
    """
    gcode_name = gcode.name
    if later:
        return _plate_files(profile, [gcode, *later], port, reason)
    if reason == "dry_run":
        return OfflinePrint(
            file=gcode_name,
            reason="a dry run (--dry-run) sends nothing",
            instructions=[
                "Send it when ready: " + shlex.join(["freeshell-fab", "send", str(gcode), "--port", port]),
                f"or copy {gcode_name} to the printer's SD card and print it from the printer's menu.",
            ],
        )
    if profile.printer.flavor == "bambu" and plates > 1:
        return OfflinePrint(
            file=gcode_name,
            reason=f"{profile.printer.name} does not take a serial stream",
            instructions=[
                f"Copy {gcode_name} to the printer's microSD card (FAT32), e.g. with a card reader; it holds "
                f"{plates} plates (Metadata/plate_1.gcode to plate_{plates}.gcode).",
                f"On the printer's touchscreen open Files (SD card), choose {gcode_name}, pick plate 1 and start "
                f"it; when it is done, take the part off, clear the bed and print plate 2, and so on to plate {plates}.",
                f"Or open {gcode_name} in Bambu Studio (File > Open): each plate has its own tab; press "
                "'Print plate' on each in turn to send it over LAN or the cloud.",
                f"Load {profile.material.name} first: the G-code heats the nozzle to "
                f"{profile.material.nozzle_temp_c:g} C and the bed to {profile.material.bed_temp_c:g} C.",
            ],
        )
    if profile.printer.flavor == "bambu":
        return OfflinePrint(
            file=gcode_name,
            reason=f"{profile.printer.name} does not take a serial stream",
            instructions=[
                f"Copy {gcode_name} to the printer's microSD card (FAT32), e.g. with a card reader.",
                "Insert the card into the printer; on its touchscreen open Files (SD card), choose "
                f"{gcode_name} and start the print.",
                f"Or open {gcode_name} in Bambu Studio (File > Open), check the preview, and press "
                "'Print plate' to send it to the printer over LAN or the cloud.",
                "Or send it over the LAN yourself: " + shlex.join(["freeshell-fab", "send", str(gcode), "--port",
                                                                   "bambu://PRINTER_IP?serial=SERIAL", "--access-code", "CODE"]),
                f"Load {profile.material.name} first: the G-code heats the nozzle to "
                f"{profile.material.nozzle_temp_c:g} C and the bed to {profile.material.bed_temp_c:g} C.",
            ],
        )
    return OfflinePrint(
        file=gcode_name,
        reason=f"{profile.printer.name} does not take a serial stream",
        instructions=[
            f"Copy {gcode_name} to the printer's SD card or USB stick.",
            f"On the printer, choose {gcode_name} from the card and start the print.",
        ],
    )


def _plate_files(profile: "Profile", files: list[Path], port: str, reason: str) -> OfflinePrint:
    """How to print a split layout's plates, one G-code file each, one after the other."""
    names = ", ".join(f.name for f in files)
    if reason == "dry_run":
        steps = [f"Send the {len(files)} plates when ready, one at a time, clearing the bed in between:"]
        steps += [f"plate {k}: " + shlex.join(["freeshell-fab", "send", str(f), "--port", port]) for k, f in enumerate(files, 1)]
        steps.append(f"or copy {names} to the printer's SD card and print them one after the other.")
        return OfflinePrint(file=files[0].name, reason="a dry run (--dry-run) sends nothing", instructions=steps)
    return OfflinePrint(
        file=files[0].name,
        reason=f"{profile.printer.name} does not take a serial stream",
        instructions=[
            f"Copy {names} to the printer's SD card or USB stick.",
            f"On the printer, print {files[0].name} first; take the part off, clear the bed, then print the "
            "next file, and so on.",
        ],
    )
