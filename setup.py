"""The package layout and the one compiled module; the rest is in pyproject.toml.

The repository keeps the mock printer (``hardware_mocks/``) and the shipped profiles (``profiles/``)
at its top level; installed, they are the sub-packages ``freeshell_fab.hardware_mocks`` and
``freeshell_fab.shipped_profiles``, so nothing of a generic name lands in site-packages. Here, not
in pyproject's ``packages.find``, because a find cannot map folders and a hand-written list would
miss the next sub-package.

The compiled module, the flattening energy's loops (issue 19), is optional: where no C compiler is
found the install goes on and flattening runs the numpy form of the same energy
(freeshell_fab/flatten/fused.py). setup.py, not pyproject's ext-modules table, because setuptools
still calls that table experimental and likely to change.
"""

from setuptools import Extension, find_packages, setup

MAPPED = {"freeshell_fab.hardware_mocks": "hardware_mocks", "freeshell_fab.shipped_profiles": "profiles"}
# the profile kinds' folders hold only TOML files; listed as packages because setuptools takes every
# folder below a package for one (freeshell_fab.profiles.loader.KINDS names the same four)
PROFILE_FOLDERS = [
    f"freeshell_fab.shipped_profiles.{kind}" for kind in ("printers", "materials", "processes", "presets")
]

setup(
    packages=[*find_packages(include=["freeshell_fab", "freeshell_fab.*"]), *MAPPED, *PROFILE_FOLDERS],
    package_dir=MAPPED,
    package_data={folder: ["*.toml"] for folder in PROFILE_FOLDERS},
    ext_modules=[Extension("freeshell_fab.flatten._fused", ["freeshell_fab/flatten/_fused.c"], optional=True)],
)
