"""Tests of ``satbake.service``."""
