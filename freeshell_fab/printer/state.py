"""The modal state a G-code prefix leaves the printer in, to restore it on resume or after a pause.

Example
-------
>>> state = modal_state(["M104 S210", "M140 S60", "G91", "G1 X5 F3000", "M83"])
>>> state.relative, state.relative_e, state.feedrate_mm_min, state.hotend_c
(True, True, 3000.0, 210.0)
>>> resume_prelude(state)
['M140 S60', 'M104 S210', 'M190 S60', 'M109 S210', 'G91', 'M83', 'G1 F3000']
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Iterable

_CODE = re.compile(r"^\s*([GMgm])0*(\d+)(?![\d.])")
_WORD = re.compile(r"([A-Za-z])\s*([-+]?(?:\d+\.?\d*|\.\d+))")


@dataclass
class ModalState:
    """Positioning modes, feedrate (mm/min), last absolute E (mm), temperature targets (C), fan."""

    relative: bool = False
    relative_e: bool = False
    feedrate_mm_min: float | None = None
    e_mm: float = 0.0
    hotend_c: float | None = None
    bed_c: float | None = None
    fan: float | None = None


def modal_state(commands: Iterable[str]) -> ModalState:
    """Replay the mode-setting commands of ``commands`` (one pass, no motion simulated)."""
    state = ModalState()
    for command in commands:
        m = _CODE.match(command)
        if not m:
            continue
        code = m.group(1).upper() + m.group(2)
        if code in ("G0", "G1", "G92", "M104", "M109", "M140", "M190", "M106"):
            words = {k.upper(): float(v) for k, v in _WORD.findall(command[m.end():])}
        if code in ("G0", "G1"):
            if "F" in words:
                state.feedrate_mm_min = words["F"]
            if "E" in words:
                state.e_mm = state.e_mm + words["E"] if state.relative_e else words["E"]
        elif code == "G90":
            state.relative = state.relative_e = False
        elif code == "G91":
            state.relative = state.relative_e = True
        elif code == "M82":
            state.relative_e = False
        elif code == "M83":
            state.relative_e = True
        elif code == "G92" and "E" in words:
            state.e_mm = words["E"]
        elif code in ("M104", "M109") and "S" in words:
            state.hotend_c = words["S"]
        elif code in ("M140", "M190") and "S" in words:
            state.bed_c = words["S"]
        elif code == "M106":
            state.fan = words.get("S", 255.0)
        elif code == "M107":
            state.fan = 0.0
    return state


def resume_prelude(state: ModalState) -> list[str]:
    """Commands that put a freshly reset printer back into ``state`` before a resumed job:
    heat both heaters at once and wait, restore positioning and extrusion modes, E and feedrate.
    Homing is left to the user: it can collide with the part on the bed."""
    out = []
    if state.bed_c:
        out.append(f"M140 S{state.bed_c:g}")
    if state.hotend_c:
        out.append(f"M104 S{state.hotend_c:g}")
    if state.bed_c:
        out.append(f"M190 S{state.bed_c:g}")
    if state.hotend_c:
        out.append(f"M109 S{state.hotend_c:g}")
    out.append("G91" if state.relative else "G90")
    out.append("M83" if state.relative_e else "M82")
    if not state.relative_e and state.e_mm:
        out.append(f"G92 E{state.e_mm:.5f}")
    if state.fan is not None:
        out.append(f"M106 S{state.fan:g}" if state.fan else "M107")
    if state.feedrate_mm_min:
        out.append(f"G1 F{state.feedrate_mm_min:g}")
    return out
