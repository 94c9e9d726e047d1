"""The package version (a module of its own: any layer may read it without importing the
public API, which imports every layer)."""

__version__ = "0.1.0"
