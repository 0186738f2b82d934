"""The shipped profile TOML files, installed as the package ``freeshell_fab.shipped_profiles`` (see setup.py)."""
