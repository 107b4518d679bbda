"""Checking a bake: float64 brute-force ground truth over the source, and ``satbake verify``.

Owns :mod:`.groundtruth` (the oracle every chain and irradiance level is measured against) and
:mod:`.verify` (a bake's files against it).

May import: ``satbake.pipeline`` and everything below it.
"""
