"""Issue #14 [hardening] item 8: scene texture reads confined, non-blocking, size-capped
(satbake.pipeline.scene).
"""

from __future__ import annotations

import json
import os
import subprocess
import time
from pathlib import Path

import numpy as np

from tests.helpers.hardening import FAST_BAKE, constant_probe, run_satbake

_TEX8_BAKE = [*FAST_BAKE, "--json"]


def _tex8_png(path: Path, g: float, b: float) -> Path:
    """An 8x8 RGB8 metallic-roughness PNG: G (roughness) = g, B (metallic) = b everywhere."""
    from tests.helpers.probes import write_image

    pixels = np.empty((8, 8, 3), np.float32)
    pixels[..., 0], pixels[..., 1], pixels[..., 2] = 1.0, g, b
    return write_image(path, pixels, "uint8")


def _tex8_huge_png(path: Path, size: int) -> Path:
    """A PNG of a few hundred bytes whose header declares size x size RGBA8."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        crc = struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
        return struct.pack(">I", len(data)) + kind + data + crc

    header = struct.pack(">IIBBBBB", size, size, 8, 6, 0, 0, 0)
    rows = zlib.compress(b"\0" * (1 + 4 * size) * 4)
    data = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", rows)
    path.write_bytes(data + chunk(b"IEND", b""))
    return path


def _tex8_scene(folder: Path, uri: str | None = None) -> Path:
    """folder/level.gltf: one metal (roughness 0.5, metallic 1) with a texture beside it
    (G 0.4, B 1: it reads as roughness 0.2, no diffuse); ``uri`` replaces the texture's URI."""
    from tests.helpers.scenes import Mat, build_scene

    folder.mkdir(parents=True, exist_ok=True)
    texture = _tex8_png(folder.parent / f"{folder.name}-src.png", 0.4, 1.0)
    path = build_scene(folder / "level.gltf", [Mat("metal", 0.5, 1.0, texture=texture)])
    if uri is not None:
        gltf = json.loads(path.read_text())
        gltf["images"][0]["uri"] = uri
        path.write_text(json.dumps(gltf))
    return path


def _tex8_bake(
    tmp: Path, scene: Path, *extra: str
) -> tuple[subprocess.CompletedProcess[str], float]:
    tmp.mkdir(parents=True, exist_ok=True)
    probe = constant_probe(tmp / "sky.exr", 0.5)
    args = ["bake", str(probe), "-o", str(tmp / "out"), "--scene", str(scene)]
    start = time.monotonic()
    run = run_satbake(*args, *_TEX8_BAKE, *extra)
    return run, time.monotonic() - start


def _tex8_refused(tmp: Path, scene: Path, uri: str, why: str, *extra: str) -> None:
    """The bake succeeds; one note names the texture and why; the material gets its full range."""
    run, seconds = _tex8_bake(tmp, scene, *extra)
    assert run.returncode == 0, run.stderr
    assert seconds < 60
    result = json.loads(run.stdout)
    assert result["results"][0]["ok"] and (tmp / "out" / "sky" / "manifest.json").is_file()
    info = result["scene"]
    assert info["roughness"] == [[0.0, 0.5]] and info["diffuse"] is True, info
    (note,) = [n for n in info["notes"] if "not read" in n]
    assert uri in note and why in note and "full range" in note, note
    lines = [line for line in run.stderr.splitlines() if "not read" in line]
    assert len(lines) == 1 and lines[0].startswith("satbake: note: ") and uri in lines[0], lines


def test_tex8_a_texture_beside_the_scene_is_still_read(tmp_path):
    """#14.8: a texture inside the scene's folder (a subfolder too) is read as before."""
    scene = _tex8_scene(tmp_path / "scene")
    run, _ = _tex8_bake(tmp_path, scene)
    assert run.returncode == 0, run.stderr
    info = json.loads(run.stdout)["scene"]
    assert info["roughness"] == [[round(0.5 * round(0.4 * 255) / 255, 6)] * 2], info
    assert info["diffuse"] is False and info["notes"] == [], info
    assert "note" not in run.stderr
    (tmp_path / "scene" / "tex").mkdir()
    _tex8_png(tmp_path / "scene" / "tex" / "mr.png", 0.4, 1.0)
    scene = _tex8_scene(tmp_path / "scene", "tex/mr.png")
    from satbake.pipeline.scene import analyse_scene

    needs = analyse_scene(scene)
    assert needs.notes == () and needs.diffuse is False, needs.notes


def test_tex8_a_relative_path_outside_the_folder_is_not_read(tmp_path):
    """#14.8: `../outside.png` (a readable PNG) is not read: note, full range, the bake goes on."""
    _tex8_png(tmp_path / "outside.png", 0.4, 1.0)
    scene = _tex8_scene(tmp_path / "scene", "../outside.png")
    _tex8_refused(tmp_path, scene, "../outside.png", "outside the scene's folder")


def test_tex8_an_absolute_path_is_not_read(tmp_path):
    """#14.8: absolute URIs (a PNG elsewhere, /etc/passwd, /dev/zero) are not read."""
    outside = _tex8_png(tmp_path / "outside.png", 0.4, 1.0)
    for i, uri in enumerate([str(outside), "/etc/passwd", "/dev/zero"]):
        scene = _tex8_scene(tmp_path / f"scene{i}", uri)
        _tex8_refused(tmp_path / f"run{i}", scene, uri, "outside the scene's folder")


def test_tex8_a_symlink_that_escapes_the_folder_is_not_read(tmp_path):
    """#14.8: a link in the folder to a file (or /dev/zero) outside it is resolved and refused."""
    outside = _tex8_png(tmp_path / "outside.png", 0.4, 1.0)
    for i, target in enumerate([outside, Path("/dev/zero")]):
        scene = _tex8_scene(tmp_path / f"scene{i}", "link.png")
        (scene.parent / "link.png").symlink_to(target)
        _tex8_refused(tmp_path / f"run{i}", scene, "link.png", "outside the scene's folder")
    # a link that stays inside the folder is followed
    scene = _tex8_scene(tmp_path / "inside", "link.png")
    (scene.parent / "link.png").symlink_to(scene.parent / "level_mr0.png")
    from satbake.pipeline.scene import analyse_scene

    assert analyse_scene(scene).notes == ()


def test_tex8_a_fifo_texture_never_hangs(tmp_path):
    """#14.8: a FIFO inside the folder is refused by stat before any open (60 s bound)."""
    scene = _tex8_scene(tmp_path / "scene", "pipe.png")
    os.mkfifo(scene.parent / "pipe.png")
    _tex8_refused(tmp_path, scene, "pipe.png", "not a regular file (a FIFO)")


def test_tex8_a_huge_declared_size_is_refused_from_the_header(tmp_path):
    """#14.8: a tiny PNG declaring 8192x8192 RGBA (1 GiB of float32) is not decoded under
    --max-memory 256M (cap 64 MiB); 12000x12000 (2.1 GiB) is refused at the default 4G (cap
    1 GiB). (OpenImageIO itself rejects PNG headers of 1 GiB or more of 8-bit pixels.)"""
    scene = _tex8_scene(tmp_path / "a", "huge.png")
    huge = _tex8_huge_png(scene.parent / "huge.png", 8192)
    assert huge.stat().st_size < 64 << 10
    _tex8_refused(
        tmp_path / "r1", scene, "huge.png", "over the texture cap", "--max-memory", "256M"
    )
    scene = _tex8_scene(tmp_path / "b", "huge.png")
    _tex8_huge_png(scene.parent / "huge.png", 12000)
    _tex8_refused(tmp_path / "r2", scene, "huge.png", "over the texture cap")


def test_tex8_the_cap_follows_the_memory_budget_and_bounds_data_uris(tmp_path):
    """#14.8: cap = max_memory / 4 (4G default); a data URI over it is not decoded."""
    import base64

    from satbake.pipeline.scene import analyse_scene, texture_cap

    assert texture_cap() == texture_cap(None) == 1 << 30
    assert texture_cap(256 << 20) == 64 << 20
    png = _tex8_png(tmp_path / "t.png", 0.4, 1.0).read_bytes()
    scene = _tex8_scene(tmp_path / "s", "data:image/png;base64," + base64.b64encode(png).decode())
    assert analyse_scene(scene).notes == ()  # an 8x8 data URI within the cap is read
    needs = analyse_scene(scene, max_memory=4 * 100)  # cap 100 B: the URI's payload is over it
    (note,) = needs.notes
    assert "data URI" in note and "over the texture cap" in note and needs.diffuse, note
    needs = analyse_scene(scene, max_memory=4 * 1000)  # the payload fits, 8x8x3x4 = 768 B fits
    assert needs.notes == ()
    needs = analyse_scene(scene, max_memory=4 * 700)  # the bytes fit, the decode does not
    (note,) = needs.notes
    assert "8x8x3 decodes to 768 B" in note, note


def test_tex8_a_buffer_uri_outside_the_folder_is_not_read(tmp_path):
    """#14.8: an image in a buffer view of a buffer whose URI is `../outside.bin` is refused."""
    from satbake.pipeline.scene import analyse_scene

    data = _tex8_png(tmp_path / "outside.png", 0.4, 1.0).read_bytes()
    (tmp_path / "outside.bin").write_bytes(data)
    scene = _tex8_scene(tmp_path / "s")
    gltf = json.loads(scene.read_text())
    gltf["buffers"].append({"uri": "../outside.bin", "byteLength": len(data)})
    gltf["bufferViews"].append({"buffer": 1, "byteOffset": 0, "byteLength": len(data)})
    gltf["images"][0] = {"bufferView": len(gltf["bufferViews"]) - 1, "mimeType": "image/png"}
    scene.write_text(json.dumps(gltf))
    needs = analyse_scene(scene)
    (note,) = needs.notes
    assert "not read" in note and "outside the scene's folder" in note and needs.diffuse, note
