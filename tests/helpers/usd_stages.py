"""Tiny USD stages and dome textures for tests/pipeline/test_usd_scene.py, written with pxr.

:func:`marker_exr` writes a small equirect EXR that is dark but for one bright texel column
block, so a test can see where a dome's rotation puts it; :func:`stage` starts a stage whose
helpers add dome lights, geometry and materials (UsdPreviewSurface and MaterialX).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import OpenImageIO as oiio
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade


def marker_exr(path: Path, u: float = 0.5, width: int = 32, value: float = 50.0) -> Path:
    """A 2:1 float EXR of radiance 0.1 with a bright 2 x 2 block at column ``u`` on the horizon."""
    height = width // 2
    image = np.full((height, width, 3), 0.1, np.float32)
    x = int(u * width)
    image[height // 2 - 1 : height // 2 + 1, max(0, x - 1) : x + 1] = value
    path.parent.mkdir(parents=True, exist_ok=True)
    out = oiio.ImageOutput.create(str(path))
    assert out is not None, oiio.geterror()
    assert out.open(str(path), oiio.ImageSpec(width, height, 3, oiio.FLOAT)), out.geterror()
    assert out.write_image(image), out.geterror()
    out.close()
    return path


def grey_png(path: Path, lo: float, hi: float, size: int = 8) -> Path:
    """An 8-bit single-channel ramp from ``lo`` to ``hi`` (a roughness / metallic texture)."""
    ramp = np.linspace(lo, hi, size * size, dtype=np.float32).reshape(size, size, 1)
    path.parent.mkdir(parents=True, exist_ok=True)
    out = oiio.ImageOutput.create(str(path))
    assert out is not None and out.open(str(path), oiio.ImageSpec(size, size, 1, oiio.UINT8))
    assert out.write_image(ramp), out.geterror()
    out.close()
    return path


def stage(path: Path, up_axis: str = "Y") -> Usd.Stage:
    path.parent.mkdir(parents=True, exist_ok=True)
    st = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(st, up_axis)
    return st


def dome(
    st: Usd.Stage,
    where: str,
    texture: str,
    rotate_y: float = 0.0,
    fmt: str | None = "latlong",
    one: bool = False,
) -> UsdLux.DomeLight:
    light = (UsdLux.DomeLight_1 if one else UsdLux.DomeLight).Define(st, where)
    light.CreateTextureFileAttr(Sdf.AssetPath(texture))
    if fmt is not None:
        light.CreateTextureFormatAttr(fmt)
    if rotate_y:
        UsdGeom.Xformable(light.GetPrim()).AddRotateYOp().Set(rotate_y)
    light.CreateIntensityAttr(2.0)
    light.CreateExposureAttr(1.0)
    light.CreateColorAttr(Gf.Vec3f(1.0, 0.5, 0.25))
    return light


def mesh(st: Usd.Stage, where: str, material: UsdShade.Material | None = None) -> UsdGeom.Mesh:
    m = UsdGeom.Mesh.Define(st, where)
    m.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (0, 1, 0)])
    m.CreateFaceVertexCountsAttr([3])
    m.CreateFaceVertexIndicesAttr([0, 1, 2])
    if material is not None:
        UsdShade.MaterialBindingAPI.Apply(m.GetPrim()).Bind(material)
    return m


def preview(
    st: Usd.Stage,
    where: str,
    roughness: float | str = 0.5,
    metallic: float = 0.0,
    channel: str = "r",
) -> UsdShade.Material:
    """A UsdPreviewSurface; ``roughness`` a number or a texture file (its ``channel``)."""
    mat = UsdShade.Material.Define(st, where)
    shader = UsdShade.Shader.Define(st, f"{where}/Surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    if isinstance(roughness, str):
        tex = UsdShade.Shader.Define(st, f"{where}/Roughness")
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(roughness)
        tex.CreateOutput(channel, Sdf.ValueTypeNames.Float)
        shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).ConnectToSource(
            tex.ConnectableAPI(), channel
        )
    else:
        shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(roughness)
    shader.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(metallic)
    mat.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    return mat


def mtlx(
    st: Usd.Stage,
    where: str,
    roughness: float | str = 0.2,
    metalness: float = 0.0,
    node: str = "ND_standard_surface_surfaceshader",
) -> UsdShade.Material:
    """A MaterialX surface (``mtlx`` render context); ``roughness`` a number or an image file."""
    mat = UsdShade.Material.Define(st, where)
    shader = UsdShade.Shader.Define(st, f"{where}/Surface")
    shader.CreateIdAttr(node)
    metal_name = "base_metalness" if "open_pbr" in node else "metalness"
    if isinstance(roughness, str):
        image = UsdShade.Shader.Define(st, f"{where}/Roughness")
        image.CreateIdAttr("ND_image_float")
        image.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(roughness)
        image.CreateOutput("out", Sdf.ValueTypeNames.Float)
        shader.CreateInput("specular_roughness", Sdf.ValueTypeNames.Float).ConnectToSource(
            image.ConnectableAPI(), "out"
        )
    else:
        shader.CreateInput("specular_roughness", Sdf.ValueTypeNames.Float).Set(roughness)
    shader.CreateInput(metal_name, Sdf.ValueTypeNames.Float).Set(metalness)
    mat.CreateSurfaceOutput("mtlx").ConnectToSource(shader.ConnectableAPI(), "out")
    return mat
