"""Discrete flattening: a curved thin-shell mesh to a 2D layout of rigid tiles (paper sections 4-5).

Example
-------
>>> from freeshell_fab.flatten import flatten
>>> layout = flatten(V, F, shrink_rate=0.14, cutting_rate=0.1)
"""

from freeshell_fab.flatten.core import flatten, flatten_mesh

__all__ = ["flatten", "flatten_mesh"]
