"""Tests of ``satbake.pipeline``."""
