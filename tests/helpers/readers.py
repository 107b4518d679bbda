"""The independent readers the output tests check satbake's files with (none is satbake's code).

* npm packages run by Node.js from ``$SATBAKE_NODE_MODULES`` or ``tests/readers/node_modules``
  (``npm ci`` there; scripts/setup.sh does it): ``ktx-parse`` with ``zstddec`` (three.js's KTX2
  path) and Babylon.js's DDS importer.  A missing reader fails the test, never skips it.
* a Radiance RGBE decoder written from the format description: header, ``-Y H +X W``, adaptive
  RLE scanlines; value = mantissa 2^(exponent - 136).
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from tests.helpers.paths import ROOT


def _missing(reason: str) -> None:
    """A missing independent reader fails the test: scripts/setup.sh installs every reader."""
    pytest.fail(f"{reason}; scripts/setup.sh installs the readers (npm ci in tests/readers)")


# --- ktx-parse (three.js) -------------------------------------------------------------------------

_KTX_PARSE_SCRIPT = """
import { readFileSync } from "node:fs";
import { pathToFileURL } from "node:url";
const [ktxParse, zstddec, file] = process.argv.slice(2);
const { read } = await import(pathToFileURL(ktxParse).href);
const { ZSTDDecoder } = await import(pathToFileURL(zstddec).href);
const c = read(new Uint8Array(readFileSync(file)));
const zstd = new ZSTDDecoder();
await zstd.init();
const levels = c.levels.map((l) => {
  const raw = c.supercompressionScheme === 2
    ? zstd.decode(l.levelData, l.uncompressedByteLength) : l.levelData;
  return { uncompressedByteLength: l.uncompressedByteLength,
           data: Buffer.from(raw.buffer, raw.byteOffset, raw.byteLength).toString("base64") };
});
const keyValue = Object.fromEntries(Object.entries(c.keyValue).map(
  ([k, v]) => [k, typeof v === "string" ? v : Buffer.from(v).toString("latin1")]));
console.log(JSON.stringify({ ...c, levels, keyValue, globalData: null }));
"""


def _node_modules() -> Path:
    for candidate in (
        os.environ.get("SATBAKE_NODE_MODULES"),
        ROOT / "tests" / "readers" / "node_modules",
    ):
        if candidate and Path(candidate).is_dir():
            return Path(candidate)
    _missing("no node_modules with the npm readers (set SATBAKE_NODE_MODULES)")
    raise AssertionError  # unreachable: _missing raises


def package_dir(name: str) -> Path:
    """Folder of an installed npm package (fails without it or without Node.js)."""
    package = _node_modules() / name
    if shutil.which("node") is None or not (package / "package.json").is_file():
        _missing(f"Node.js and the npm package {name} are needed")
    return package


def package_entry(name: str) -> Path:
    """Absolute path of an installed npm package's entry point (exports "." or main)."""
    package = package_dir(name)
    meta = json.loads((package / "package.json").read_text())
    entry = meta.get("exports", {}).get(".")
    if isinstance(entry, dict):
        entry = entry.get("default") or entry.get("import")
    return package / (entry or meta["main"])


def run_node(script: str, args: list[str], tmp_path: Path) -> dict:
    path = tmp_path / "reader.mjs"
    path.write_text(script)
    done = subprocess.run(
        ["node", str(path), *args], capture_output=True, text=True, timeout=60, check=False
    )
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def ktx_parse(file: Path, tmp_path: Path) -> dict:
    entries = [str(package_entry("ktx-parse")), str(package_entry("zstddec"))]
    return run_node(_KTX_PARSE_SCRIPT, [*entries, str(file)], tmp_path)


def parsed_levels(container: dict, pixel_type: str) -> list[np.ndarray]:
    dtype = np.float16 if pixel_type == "half" else np.float32
    out = []
    for k, level in enumerate(container["levels"]):
        size = max(1, container["pixelWidth"] >> k)
        data = np.frombuffer(base64.b64decode(level["data"]), dtype=dtype)
        out.append(data.reshape(6, size, size, 4).astype(np.float32))
    return out


# --- Babylon.js (DDS) -----------------------------------------------------------------------------

_BABYLON_SCRIPT = """
import { readFileSync } from "node:fs";
import { pathToFileURL } from "node:url";
const [ddsModule, file] = process.argv.slice(2);
const { DDSTools } = await import(pathToFileURL(ddsModule).href);
const bytes = readFileSync(file);
const data = new Uint8Array(bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.length));
const info = DDSTools.GetDDSInfo(data);
const uploads = [];
const engine = {  // float textures available, so Babylon hands over float32 RGBA per face/mip
  getCaps: () => ({ s3tc: null, textureFloat: true, textureFloatLinearFiltering: true,
                    textureHalfFloat: false, textureHalfFloatLinearFiltering: false }),
  _getRGBABufferInternalSizedFormat: () => 0,
  _uploadDataToTextureDirectly: (texture, array, face, mip) => uploads.push({ face, mip,
    type: array.constructor.name,
    data: Buffer.from(array.buffer, array.byteOffset, array.byteLength).toString("base64") }),
};
DDSTools.UploadDDSLevels(engine, {}, data, info, true, info.isCube ? 6 : 1);
console.log(JSON.stringify({ info, uploads }));
"""


def babylon(path: Path, tmp_path: Path) -> dict:
    module = package_dir("@babylonjs/core") / "Misc" / "dds.pure.js"
    return run_node(_BABYLON_SCRIPT, [str(module), str(path)], tmp_path)


# --- Radiance RGBE --------------------------------------------------------------------------------


def read_rgbe(path) -> np.ndarray:
    """Decode a Radiance RGBE file (new-style RLE or flat scanlines) to float64 ``[H, W, 3]``."""
    data = path.read_bytes()
    header_end = data.index(b"\n\n") + 2
    assert data.startswith((b"#?RADIANCE", b"#?RGBE"))
    assert b"FORMAT=32-bit_rle_rgbe" in data[:header_end]
    line_end = data.index(b"\n", header_end)
    y_sign, height, x_sign, width = data[header_end:line_end].split()
    assert (y_sign, x_sign) == (b"-Y", b"+X")  # top row first, left to right
    height, width = int(height), int(width)
    pos = line_end + 1
    pixels = np.zeros((height, width, 4), dtype=np.uint8)
    for row in range(height):
        if data[pos : pos + 2] == b"\x02\x02" and 8 <= width < 32768:
            assert int.from_bytes(data[pos + 2 : pos + 4], "big") == width
            pos += 4
            for channel in range(4):
                col = 0
                while col < width:
                    count = data[pos]
                    if count > 128:  # a run of count - 128 copies of the next byte
                        pixels[row, col : col + count - 128, channel] = data[pos + 1]
                        col, pos = col + count - 128, pos + 2
                    else:  # count literal bytes
                        pixels[row, col : col + count, channel] = list(
                            data[pos + 1 : pos + 1 + count]
                        )
                        col, pos = col + count, pos + 1 + count
        else:
            flat = np.frombuffer(data, np.uint8, 4 * width, pos).reshape(width, 4)
            pixels[row] = flat
            pos += 4 * width
    assert pos == len(data)
    exponent = pixels[..., 3].astype(np.float64)
    scale = np.where(exponent > 0, np.exp2(exponent - 136.0), 0.0)
    return pixels[..., :3] * scale[..., None]
