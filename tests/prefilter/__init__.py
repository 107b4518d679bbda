"""Tests of ``satbake.prefilter``."""
