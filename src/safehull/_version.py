"""The package's version, in one place (the package face, results and reports read it)."""

__version__ = "0.2.0"
