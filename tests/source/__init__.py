"""Tests of ``satbake.source``."""
