"""Files out: OpenEXR, KTX2, DDS and previews, and the one atomic write every writer uses.

Owns every byte layout a bake writes (:mod:`.exr`, :mod:`.ktx2`, :mod:`.dds` behind
:mod:`.cube_maps`, :mod:`.previews`) and how files and folders are published whole
(:mod:`.atomic`).  Arrays in, files out; no bake logic.

May import: the foundation and ``satbake.geometry``.
"""
