"""Tests of ``satbake_cli``, the command line (``cli/satbake_cli``)."""
