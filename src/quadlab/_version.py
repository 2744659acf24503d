"""The package version (one place: the namespace and the generated C read it)."""

__version__ = "0.1.0"
