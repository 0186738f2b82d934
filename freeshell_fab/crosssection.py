"""Polygons to ``manifold3d.CrossSection`` under a named fill rule, on manifold3d 3.x and 4.x.

manifold3d 3.x takes the fill rule as a constructor argument (``FillRule.Positive`` ...);
4.0 dropped ``FillRule`` and offers one named constructor per rule (``CrossSection.non_zero``,
``even_odd``; the plain constructor is the positive rule). This is the one place that knows.

Example::

    >>> import numpy as np
    >>> square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    >>> round(cross_section([square, square + 0.5], "non_zero").area(), 2)
    1.75
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np

FillRule = Literal["positive", "non_zero", "even_odd"]

_V3_RULES = {"positive": "Positive", "non_zero": "NonZero", "even_odd": "EvenOdd"}


def cross_section(contours: Sequence[np.ndarray], fill_rule: FillRule = "positive"):
    """The region the closed ``contours`` (each (n, 2), mm) enclose under ``fill_rule``.

    ``positive``: filled where the winding number is > 0 (counter-clockwise contours add area);
    ``non_zero``: filled where it is not 0 (either direction adds); ``even_odd``: odd windings.
    Returns a ``manifold3d.CrossSection``; an empty list gives the empty section.
    """
    import manifold3d

    if fill_rule not in _V3_RULES:
        raise ValueError(f"fill_rule {fill_rule!r}: must be one of {', '.join(_V3_RULES)}")
    paths = [np.ascontiguousarray(c, dtype=np.float64).reshape(-1, 2) for c in contours]
    if not paths:
        return manifold3d.CrossSection()
    legacy = getattr(manifold3d, "FillRule", None)
    if legacy is not None:  # manifold3d 3.x
        return manifold3d.CrossSection(paths, getattr(legacy, _V3_RULES[fill_rule]))
    if fill_rule == "positive":
        return manifold3d.CrossSection(paths)
    return getattr(manifold3d.CrossSection, fill_rule)(paths)


def round_offset(section, delta_mm: float, segments: int):
    """``section`` grown by ``delta_mm`` (shrunk if negative) with round joins of ``segments``
    segments per full turn. manifold3d 3.x names that count ``circular_segments``, 4.x ``quality``."""
    import manifold3d

    join = manifold3d.JoinType.Round
    if getattr(manifold3d, "CircularQuality", None) is None:  # manifold3d 3.x
        return section.offset(delta_mm, join, circular_segments=int(segments))
    return section.offset(delta_mm, join, quality=int(segments))
