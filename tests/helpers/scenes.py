"""Tiny glTF / GLB scenes for the scene-skipping tests, built with pygltflib.

:func:`build_scene` writes one triangle mesh per material (plus, on request, materials no mesh
uses and primitives with no material); :func:`mr_texture` writes a metallic-roughness PNG with
OpenImageIO whose G (roughness) and B (metallic) channels span given ranges.  PNG stores 8 bits,
so the ranges a reader finds are the ``round(v * 255) / 255`` that :func:`quantised` gives.
"""

from __future__ import annotations

import base64
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import OpenImageIO as oiio
import pygltflib


def quantised(value: float) -> float:
    """What an 8-bit texel of ``value`` reads back as."""
    return round(value * 255) / 255


def mr_texture(
    path: Path, roughness: tuple[float, float], metallic: tuple[float, float], size: int = 8
) -> Path:
    """An RGB8 PNG: G ramps over ``roughness``, B over ``metallic`` (R, occlusion, is 1)."""
    ramp = np.linspace(0.0, 1.0, size * size).reshape(size, size)
    image = np.empty((size, size, 3), np.float32)
    image[..., 0] = 1.0
    image[..., 1] = roughness[0] + (roughness[1] - roughness[0]) * ramp
    image[..., 2] = metallic[0] + (metallic[1] - metallic[0]) * ramp.T
    out = oiio.ImageOutput.create(str(path))
    assert out is not None, oiio.geterror()
    assert out.open(str(path), oiio.ImageSpec(size, size, 3, oiio.UINT8)), out.geterror()
    assert out.write_image(image), out.geterror()
    out.close()
    return path


@dataclass
class Mat:
    """One material: factors, an optional metallic-roughness texture and extensions."""

    name: str
    roughness: float = 1.0
    metallic: float = 1.0
    texture: Path | None = None
    extensions: dict[str, Any] = field(default_factory=dict)
    used: bool = True  # referenced by a mesh primitive


def build_scene(path: Path, materials: Sequence[Mat], *, default_primitive: bool = False) -> Path:
    """Write a ``.gltf`` (textures beside it, buffer as a data URI) or a ``.glb`` (all embedded)."""
    binary = path.suffix.lower() == ".glb"
    positions = struct.pack("<9f", 0, 0, 0, 1, 0, 0, 0, 1, 0)
    blob = bytearray(positions)
    views = [pygltflib.BufferView(buffer=0, byteOffset=0, byteLength=len(positions), target=34962)]
    gltf = pygltflib.GLTF2(
        asset=pygltflib.Asset(version="2.0", generator="satbake tests"),
        accessors=[
            pygltflib.Accessor(
                bufferView=0,
                componentType=pygltflib.FLOAT,
                count=3,
                type=pygltflib.VEC3,
                min=[0.0, 0.0, 0.0],
                max=[1.0, 1.0, 0.0],
            )
        ],
    )
    images: list[pygltflib.Image] = []
    textures: list[pygltflib.Texture] = []
    mats: list[pygltflib.Material] = []
    meshes: list[pygltflib.Mesh] = []
    for index, mat in enumerate(materials):
        pbr = pygltflib.PbrMetallicRoughness(
            metallicFactor=mat.metallic, roughnessFactor=mat.roughness
        )
        if mat.texture is not None:
            data = mat.texture.read_bytes()
            if binary:
                while len(blob) % 4:
                    blob.append(0)
                views.append(
                    pygltflib.BufferView(buffer=0, byteOffset=len(blob), byteLength=len(data))
                )
                blob.extend(data)
                images.append(pygltflib.Image(bufferView=len(views) - 1, mimeType="image/png"))
            else:
                target = path.parent / f"{path.stem}_mr{index}.png"
                target.write_bytes(data)
                images.append(pygltflib.Image(uri=target.name))
            textures.append(pygltflib.Texture(source=len(images) - 1))
            pbr.metallicRoughnessTexture = pygltflib.TextureInfo(index=len(textures) - 1)
        mats.append(
            pygltflib.Material(name=mat.name, pbrMetallicRoughness=pbr, extensions=mat.extensions)
        )
        if mat.used:
            primitive = pygltflib.Primitive(
                attributes=pygltflib.Attributes(POSITION=0), material=index
            )
            meshes.append(pygltflib.Mesh(name=mat.name, primitives=[primitive]))
    if default_primitive:
        primitive = pygltflib.Primitive(attributes=pygltflib.Attributes(POSITION=0))
        meshes.append(pygltflib.Mesh(name="no material", primitives=[primitive]))
    gltf.images, gltf.textures, gltf.materials, gltf.meshes = images, textures, mats, meshes
    gltf.nodes = [pygltflib.Node(mesh=i) for i in range(len(meshes))]
    gltf.scenes = [pygltflib.Scene(nodes=list(range(len(meshes))))]
    gltf.scene = 0
    gltf.bufferViews = views
    if binary:
        gltf.buffers = [pygltflib.Buffer(byteLength=len(blob))]
        gltf.set_binary_blob(bytes(blob))
        gltf.save_binary(str(path))
    else:
        uri = "data:application/octet-stream;base64," + base64.b64encode(bytes(blob)).decode()
        gltf.buffers = [pygltflib.Buffer(byteLength=len(blob), uri=uri)]
        gltf.save_json(str(path))
    return path
