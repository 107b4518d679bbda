"""Tests of ``satbake.check``."""
