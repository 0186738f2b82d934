"""Discrete flattening: a curved thin-shell mesh to a 2D layout of rigid tiles (paper sections 4-5).

``flatten`` and ``flatten_mesh`` load on first use (PEP 562), so a module that needs only a
piece of the package (``freeshell_fab.flatten.targets`` for a message, ``.svg`` for a drawing)
does not import scipy.optimize with it (0.5 s of start-up).

Example
-------
>>> from freeshell_fab.flatten import flatten
>>> from freeshell_fab.mesh import remesh
>>> V, F = remesh(*make_example("hemisphere"), faces=152)   # 165 faces
>>> layout = flatten(V, F, shrink_rate=0.14, cutting_rate=0.1)
>>> layout.metrics["connected"], layout.metrics["overlapping_pairs"]
(True, 0)
"""

__all__ = ["flatten", "flatten_mesh"]


def __getattr__(name: str):
    if name == "flatten":
        from freeshell_fab.flatten.core import flatten

        return flatten
    if name == "flatten_mesh":  # the flattening with a profile, then its closing design
        from freeshell_fab.flatten.closing import flatten_mesh

        return flatten_mesh
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
