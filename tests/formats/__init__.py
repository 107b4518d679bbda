"""Tests of ``satbake.formats``."""
