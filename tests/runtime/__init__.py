"""Tests of ``satbake.runtime``."""
