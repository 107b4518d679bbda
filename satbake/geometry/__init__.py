"""Geometry of the maps a bake reads and writes: directions <-> texels, solid angles.

Owns the probe projections (equirect, angular, mirror ball, cube layouts: :mod:`.projections`),
the dual-paraboloid faces about +Y (:mod:`.paraboloid`) and the GL cube faces (:mod:`.cube`),
each stated once in ``docs/conventions.md``, and the reads by direction a renderer makes of
them (:mod:`.sampling`: the runtime shader's seam blend, GL's seamless cube filtering).  Pure
maths on arrays: no files, no probes.

May import: ``satbake.errors``, ``satbake.settings``, ``satbake.native``.
"""
