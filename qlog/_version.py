"""The package version (one place; the root package and every writer that stamps a file read it here)."""

__version__ = "0.1.0"
