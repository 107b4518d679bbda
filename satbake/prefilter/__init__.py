"""Prefiltering: lobes, spherical harmonics, bright lights, roughness chains, irradiance, BRDF LUT.

Arrays in, arrays and typed results out, no files: the pipeline hands the results to
``satbake.formats``.  Owns the roughness -> lobe laws and their SAT mixtures (:mod:`.lobes`), SH
(:mod:`.sh`), the environment decomposition and irradiance (:mod:`.diffuse`), roughness chains
(:mod:`.chain`) and the split-sum BRDF LUT (:mod:`.brdf_lut`).

May import: the foundation, ``satbake.geometry``, ``satbake.source`` (the faces type) and
``satbake.sat``.
"""
