"""The package version, spelled once (pyproject.toml reads the same figure; a test checks)."""

__version__ = "0.1.0"
