"""The bake, probe -> files: one flow (:mod:`.flow`), its stages, the content cache and scenes.

:func:`.flow.bake` reads the probe, resamples it, builds the tables, runs the prefilter stages and
hands their typed results to the writers; it owns the bake's resources (the backend, the output
streams) and builds the manifest once at the end.  Also owns the content cache
(:mod:`.cache`), the engine-output stage (:mod:`.engine_stage`) and scene analysis
(:mod:`.scene`: what a glTF scene needs).

May import: every stage package (``geometry``, ``source``, ``sat``, ``prefilter``, ``formats``,
``runtime``) and the foundation.
"""
