"""Tests of ``satbake.sat``."""
