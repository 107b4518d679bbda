"""Light probes in: reading, colour, and resampling into a bake's faces.

Owns :func:`.probe.load_probe` (OpenImageIO reading, OpenColorIO conversion to the working
space, the probe's projection), :mod:`.colour` (chromaticity matrices) and :mod:`.faces` (the
probe resampled into padded dual-paraboloid or cube faces; exact footprints for equirect sources
in :mod:`.resample`).  Arrays out: no output files.

May import: the foundation (``errors``, ``settings``, ``config``, ``native``) and
``satbake.geometry``.
"""
