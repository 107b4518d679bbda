"""Offset summed-area tables of orders 1-3: definition, encodings, filters, where they are built.

Owns the table maths and its float64 reference (:mod:`.tables`: encodings, the CPU reference
table, decoding and the order-n filters) and the backends that build the tables
(:mod:`.backends`: ``cpu``, ``gl`` on moderngl/EGL, ``cl`` on pyopencl) behind one registry.
Arrays in, tables out: no files.

May import: the foundation (``errors``, ``settings``, ``config``, ``native``, ``_kernels``).
"""
