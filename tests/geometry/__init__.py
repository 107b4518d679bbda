"""Tests of ``satbake.geometry``."""
