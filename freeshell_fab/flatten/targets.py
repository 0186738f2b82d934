"""Target gaps from the material's shrink rate (paper section 6.2, "Gap between Adjacent Tiles").

The paper's gap for equilateral tiles of edge E and shrink rate r is a = E r / (sqrt(3) (1 - r)):
the connector (centroid to centroid, E / sqrt(3) + a long flat) then needs exactly r. Real
linkages are not equilateral and fold, and the acceptance measure is the chord
1 - |c_f - c_g|_3D / |c_f - c_g|_2D, so each linkage gets its own gap: the one at which a
shear-free pair (gap perpendicular to the edge) needs exactly the design rate in chord form,
and never less than the bevel clearance t tan(phi / 2) + clearance.

Example
-------
>>> from freeshell_fab.flatten.tiles import build_tile_graph
>>> round(float(paper_gap_mm(12.0, 0.14)), 4)
1.1278
>>> graph = build_tile_graph(*make_example("hemisphere"))
>>> linkage_gaps_mm(graph, design_rate=0.112, tile_thickness_mm=2.4).shape, bevel_flat_mm(graph, 2.4).shape
((2657,), (2657,))
>>> joinable_groups(graph, 0.14, 2.4)[0]      # 1: the plate can be one piece within the rate
1
"""

from __future__ import annotations

import numpy as np

from freeshell_fab.flatten.metrics import bevel_gap_mm
from freeshell_fab.flatten.tiles import TileGraph


def paper_gap_mm(mean_edge_mm: float, shrink_rate: float) -> float:
    """a = E r / (sqrt(3) (1 - r)) in mm, for mean edge E (mm) and shrink rate r (0..1)."""
    return mean_edge_mm * shrink_rate / (np.sqrt(3.0) * (1.0 - shrink_rate))


def linkage_gaps_mm(graph: TileGraph, design_rate: float, tile_thickness_mm: float, target_gap_mm: float | None = None) -> np.ndarray:
    """Per-linkage target gap (L,) mm.

    With ``target_gap_mm`` None: the gap at which the linkage needs ``design_rate`` in chord form,
    flat length b = chord / (1 - r) = sqrt((across + a)^2 + along^2). With a given
    ``target_gap_mm``: that gap everywhere. Either way at least :func:`bevel_gap_mm`.
    """
    if target_gap_mm is None:
        flat = graph.chord_mm / (1.0 - design_rate)
        gap = np.sqrt(np.maximum(flat**2 - graph.along_mm**2, 0.0)) - graph.across_mm
    else:
        gap = np.full(graph.n_links, float(target_gap_mm))
    return np.maximum(gap, bevel_gap_mm(graph, tile_thickness_mm))


def bevel_flat_mm(graph: TileGraph, tile_thickness_mm: float) -> np.ndarray:
    """Smallest flat centroid distance (L,) mm at which a shear-free pair keeps the bevel
    clearance: sqrt((across + bevel gap)^2 + along^2), with :func:`bevel_gap_mm`."""
    return np.sqrt((graph.across_mm + bevel_gap_mm(graph, tile_thickness_mm)) ** 2 + graph.along_mm**2)


def joinable_groups(graph: TileGraph, shrink_rate: float, tile_thickness_mm: float) -> tuple[int, np.ndarray]:
    """Groups of tiles that connectors within ``shrink_rate`` can join at all: (count, label (m,)).

    A linkage can be held only if its shear-free pair at the bevel clearance (:func:`bevel_flat_mm`)
    needs at most the rate; the tiles joined by such linkages form the groups. More than one group
    means no layout can be both in one piece and within the rate: some fold is too tight for tiles
    this thick at this size (make the shell larger, the tiles thinner, or use a material that
    shrinks more).

    >>> from freeshell_fab.flatten.tiles import build_tile_graph
    >>> joinable_groups(build_tile_graph(*make_example("hemisphere")), 0.14, 2.4)[0]
    1
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    holdable = 1.0 - graph.chord_mm / bevel_flat_mm(graph, tile_thickness_mm) <= shrink_rate
    pairs = graph.link_faces[holdable]
    adjacency = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(graph.n_tiles, graph.n_tiles))
    count, labels = connected_components(adjacency, directed=False)
    return int(count), labels


def unjoinable_advice(groups: int, tile_thickness_mm: float) -> str:
    """What to tell a user whose layout has ``groups`` > 1 :func:`joinable_groups`: no gap fixes
    it, and what does. One clause, for the flatten, plate and print messages.

    >>> unjoinable_advice(4, 2.4)
    'no layout can do better: the folds split the 2.4 mm tiles into 4 groups no connector ...'
    """
    return (f"no layout can do better: the folds split the {tile_thickness_mm:g} mm tiles into {groups} groups no "
            f"connector within the rate can join; remesh to another --edge, make the shell larger (--size), the tiles "
            f"thinner (--set process.tile_thickness_mm=...) or use a material that shrinks more")
