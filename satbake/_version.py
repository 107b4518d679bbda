"""The package version: one line, read by the build (pyproject's version regex) and by the code."""

__version__ = "0.1.0"
