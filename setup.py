"""The one compiled module, the flattening energy's loops (issue 19); the rest is in pyproject.toml.

Optional: where no C compiler is found the install goes on and flattening runs the numpy form of
the same energy (freeshell_fab/flatten/fused.py). setup.py, not pyproject's ext-modules table,
because setuptools still calls that table experimental and likely to change.
"""

from setuptools import Extension, setup


setup(ext_modules=[Extension("freeshell_fab.flatten._fused", ["freeshell_fab/flatten/_fused.c"], optional=True)])
