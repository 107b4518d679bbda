"""EXR round trips (satbake.formats.exr): multi-part files, uint32 limbs, attributes, OIIO."""

from __future__ import annotations

import numpy as np

from satbake.formats import exr as writers


def test_multipart_exr_round_trips_floats_limbs_and_attributes(tmp_path, rng):
    faces = rng.random((2, 8, 8, 3)).astype(np.float32)
    limbs = rng.integers(0, 2**32, (8, 8, 3, 4), dtype=np.uint64).astype(np.uint32)
    path = tmp_path / "t.exr"
    writers.write_exr(
        path,
        [
            ("front", faces[0], {"face": "front", "offset": [1.5, 2.0]}),
            ("back", limbs, {"bits": 128}),
        ],
    )
    back = writers.read_exr_parts(path)
    assert set(back) == {"front", "back"}
    assert np.array_equal(back["front"][0], faces[0])
    assert back["front"][1] == {"face": "front", "offset": "[1.5, 2.0]"}
    assert back["back"][0].dtype == np.uint32 and np.array_equal(back["back"][0], limbs)


def test_written_exr_is_readable_by_openimageio(tmp_path, rng):
    """An independent reader (OIIO) sees the same pixels and part names."""
    import OpenImageIO as oiio

    data = rng.random((6, 5, 3)).astype(np.float32)
    path = tmp_path / "f.exr"
    writers.write_exr(path, [("front", data, {}), ("back", data * 2, {})])
    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, oiio.geterror()
    try:
        assert np.array_equal(inp.read_image(0, 0, 0, 3, oiio.FLOAT), data)
        assert inp.seek_subimage(1, 0) and inp.spec().getattribute("name") == "back"
        assert np.array_equal(inp.read_image(1, 0, 0, 3, oiio.FLOAT), data * 2)
    finally:
        inp.close()
