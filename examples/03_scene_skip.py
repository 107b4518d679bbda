"""Bake only what a glTF scene needs: its materials decide the roughness levels and diffuse.

Writes a tiny GLB whose two materials are metals of roughness 0.2 and 0.5, analyses it
(``satbake.pipeline.scene.analyse_scene``, what ``satbake bake --scene`` does) and bakes the bundled
probe with and without the scene.  Self-checking: the scene keeps the levels 0.2 (used), 0.4 and
0.6 (the neighbours of 0.5), skips the others and the diffuse outputs (every material is a pure
metal), and the manifest says why for each.

Run: .venv/bin/python examples/03_scene_skip.py [OUT_DIR]
"""

from __future__ import annotations

import struct
import sys
import tempfile
import time
from pathlib import Path

import pygltflib

import satbake
from satbake.pipeline.scene import analyse_scene

HERE = Path(__file__).resolve().parent


def write_scene(path: Path) -> Path:
    """One triangle per material; metallic-roughness factors only (no textures)."""
    blob = struct.pack("<9f", 0, 0, 0, 1, 0, 0, 0, 1, 0)
    materials = [("chrome", 0.2), ("brushed steel", 0.5)]
    gltf = pygltflib.GLTF2(
        asset=pygltflib.Asset(version="2.0"),
        buffers=[pygltflib.Buffer(byteLength=len(blob))],
        bufferViews=[pygltflib.BufferView(buffer=0, byteOffset=0, byteLength=len(blob))],
        accessors=[
            pygltflib.Accessor(
                bufferView=0,
                componentType=pygltflib.FLOAT,
                count=3,
                type=pygltflib.VEC3,
                min=[0, 0, 0],
                max=[1, 1, 0],
            )
        ],
        materials=[
            pygltflib.Material(
                name=name,
                pbrMetallicRoughness=pygltflib.PbrMetallicRoughness(
                    metallicFactor=1.0, roughnessFactor=roughness
                ),
            )
            for name, roughness in materials
        ],
        meshes=[
            pygltflib.Mesh(
                primitives=[
                    pygltflib.Primitive(attributes=pygltflib.Attributes(POSITION=0), material=i)
                ]
            )
            for i in range(len(materials))
        ],
    )
    gltf.set_binary_blob(blob)
    gltf.save_binary(str(path))
    return path


def main() -> None:
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(tempfile.mkdtemp())
    out.mkdir(parents=True, exist_ok=True)
    scene = analyse_scene(write_scene(out / "metals.glb"))
    print(f"scene: {', '.join(m.describe() for m in scene.materials)}")
    settings = satbake.Settings(
        face_size=16,
        backend="cpu",
        outputs=("chain", "irradiance", "sh"),
        chain_layouts=("dual-paraboloid",),
    )
    probe = HERE / "probes" / "courtyard.exr"
    start = time.perf_counter()
    full = satbake.bake(probe, out / "full", settings=settings)
    t_full = time.perf_counter() - start
    start = time.perf_counter()
    lean = satbake.bake(probe, out / "scene", settings=settings, needs=scene)
    t_lean = time.perf_counter() - start
    levels = [level["roughness"] for level in lean["prefilter"]["chain"]]
    print(f"without the scene: {len(full['files'])} file parts, {t_full:.2f} s")
    print(f"with the scene:    {len(lean['files'])} file parts, {t_lean:.2f} s, levels {levels}")
    for entry in lean["skipped"]:
        print(f"  skipped {entry['what']:<28} {entry['why']}")
    assert levels == [0.2, 0.4, 0.6], levels
    assert not [f for f in lean["files"] if f["role"] in ("irradiance", "sh")]
    skipped = {entry["what"] for entry in lean["skipped"]}
    assert {"irradiance", "sh", "chain level roughness 0", "chain level roughness 1"} <= skipped
    print(f"orders the kept levels read: {lean['scene']['orders_read_by_chain']}")


if __name__ == "__main__":
    main()
