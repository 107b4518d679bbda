"""The reference real-time shader engines import: its parameters and its emission.

Owns :func:`.spec.runtime_spec` (a bake's manifest -> the shader's roughness grid, lobe
components and table layout) and :mod:`.shader` (GLSL, and HLSL / MSL through SPIR-V).  The
float64 evaluator the render tests compare the shader with lives in ``tests/helpers``.

May import: the foundation, ``satbake.geometry``, ``satbake.sat``, ``satbake.prefilter``.
"""
