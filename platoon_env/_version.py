"""The package version (one home: pyproject.toml reads it, run records cite it)."""

__version__ = "0.1.0"
