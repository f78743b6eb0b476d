"""The package version (read by setup.cfg)."""

__version__ = "0.2.0"
