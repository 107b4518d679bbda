"""Shared helpers of the test suite; test modules import these, never each other.

``paths`` (the checkout, the shared and example probes), ``images`` (synthetic face images),
``probes`` (analytic radiance sampled into probe files and in-memory probes), ``array_probes``
(equirect probes from arrays), ``cube_chains`` (synthetic cube-map chains), ``readers`` (the
independent npm and RGBE readers of output files), ``scenes`` (tiny glTF scenes),
``runtime_eval`` (the float64 shader evaluator), ``bakes`` and ``render`` (the runtime-shader
tests' bakes and GL harness), ``golden_outputs`` (the golden hashes of the shared probes' bakes),
``faults`` (fault injection through the worker hook), ``hardening`` (the issue #14 hardening
tests' small CLI bakes and probe files).
"""
