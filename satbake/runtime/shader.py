"""Emit the reference runtime shader for a bake: GLSL, and HLSL / MSL through SPIR-V.

``gl/runtime/satbake_ibl.glsl`` and its includes are flattened by :mod:`satbake._kernels` (strict
``#include`` resolution) with the bake's parameters injected as ``#define`` s
(:func:`defines`, from :func:`satbake.runtime.spec.runtime_spec` of the manifest).  Files written by
:func:`emit` (``docs/runtime-shader.md``):

``satbake_ibl.glsl``              the include engines use (GLSL 4.50, no version line)
``satbake_ibl_entry.frag``        a minimal fragment entry point around it
``satbake_example.frag`` / ``.vert``  a complete metallic-roughness material and its vertex stage
``*.hlsl`` / ``*.msl``            (``hlsl`` / ``msl``) the three shaders compiled to SPIR-V by
                                  glslangValidator (Vulkan 1.0) and translated by spirv-cross
                                  (HLSL shader model 5.0; MSL 2.0), each re-compiled where a
                                  compiler exists (HLSL by glslang's HLSL front end)

The tools are Debian's ``glslang-tools`` and ``spirv-cross`` (``scripts/setup.sh`` installs them);
a missing tool raises :class:`~satbake.errors.SettingsError` naming the package.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from satbake import _kernels as kernels
from satbake.errors import OutputError, SettingsError
from satbake.formats.atomic import atomic_write
from satbake.manifest import file_entry
from satbake.runtime.spec import RuntimeSpec, runtime_spec
from satbake.settings import SHADER_LANGUAGES, Settings

SHADERS = (  # (source under gl/, output name, stage)
    ("runtime/satbake_ibl.glsl", "satbake_ibl.glsl", "include"),
    ("runtime/satbake_ibl_entry.frag", "satbake_ibl_entry.frag", "frag"),
    ("examples/satbake_example.frag", "satbake_example.frag", "frag"),
    ("examples/satbake_example.vert", "satbake_example.vert", "vert"),
)
ENTRY_POINTS = (
    "vec3 satbake_specular(vec3 R, float roughness)",
    "vec3 satbake_chain_specular(vec3 R, float roughness)",
    "vec3 satbake_prefiltered(vec3 R, float roughness)",
    "vec3 satbake_diffuse(vec3 N)",
    "float satbake_chain_lod(float roughness)",
)
TOOL_PACKAGES = {"glslangValidator": "glslang-tools", "spirv-cross": "spirv-cross"}
_TIMEOUT = 120


def _glsl_float(value: float) -> str:
    text = repr(float(value))
    return text if ("." in text or "e" in text) else text + ".0"


def _array(kind: str, values: Sequence[Any]) -> str:
    if kind == "float":
        items = [_glsl_float(v) for v in values]
    elif kind == "uint":
        items = [f"{int(v)}u" for v in values]
    else:
        items = [str(int(v)) for v in values]
    return f"{kind}[{len(items)}]({', '.join(items)})"


def defines(spec: RuntimeSpec) -> dict[str, kernels.DefineValue]:
    """The ``#define`` s of a bake (names and meanings: docs/runtime-shader.md, "Defines")."""
    out: dict[str, kernels.DefineValue] = {
        "SATBAKE_FACE_SIZE": spec.face_size,
        "SATBAKE_PADDING": spec.padding,
        "SATBAKE_TEXELS": spec.texels,
        "SATBAKE_SEAM_BAND": spec.seam_band,
        "SATBAKE_HAS_SAT": bool(spec.levels),
        "SATBAKE_HAS_IRRADIANCE": spec.irradiance is not None,
        "SATBAKE_HAS_CHAIN": spec.chain is not None,
    }
    if spec.levels:
        limbs, widths = [0, 0, 0, 0], [0, 0, 0, 0]
        step_log2, offset_q, offset = [0] * 18, [0] * 36, [0.0] * 18
        for order, info in spec.tables.items():
            out[f"SATBAKE_SAT_ORDER{order}"] = True
            limbs[order] = info.limbs
            widths[order] = info.max_width
            for face in (0, 1):
                for c in range(3):
                    index = (order - 1) * 6 + 3 * face + c
                    step_log2[index] = info.step_log2[face][c]
                    m = info.offset_q[face][c] & 0xFFFFFFFFFFFFFFFF  # two's complement words
                    offset_q[2 * index] = m & 0xFFFFFFFF
                    offset_q[2 * index + 1] = m >> 32
                    offset[index] = info.offset[face][c]
        for order in (1, 2, 3):
            out.setdefault(f"SATBAKE_SAT_ORDER{order}", False)
        comps = [c for level in spec.levels for c in level.components]
        first = [0]
        for level in spec.levels:
            first.append(first[-1] + len(level.components))
        out.update(
            SATBAKE_ENCODING_WRAP=spec.encoding == "wrap",
            SATBAKE_SAT_LIMBS=_array("int", limbs),
            SATBAKE_SAT_MAX_WIDTH=_array("int", widths),
            SATBAKE_SAT_STEP_LOG2=_array("int", step_log2),
            SATBAKE_SAT_OFFSET_Q=_array("uint", offset_q),
            SATBAKE_SAT_OFFSET=_array("float", offset),
            SATBAKE_SPEC_LEVELS=len(spec.levels),
            SATBAKE_SPEC_ROUGHNESS=_array("float", spec.roughness),
            SATBAKE_SPEC_FIRST=_array("int", first),
            SATBAKE_SPEC_COMPONENTS=len(comps),
            SATBAKE_SPEC_ORDER=_array("int", [c.order for c in comps]),
            SATBAKE_SPEC_WIDTH=_array("float", [c.width for c in comps]),
            SATBAKE_SPEC_SIGMA=_array("float", [c.sigma for c in comps]),
            SATBAKE_SPEC_SHARE=_array("float", [c.share for c in comps]),
            SATBAKE_SAT_MAX_ROUGHNESS=float(spec.max_roughness),
        )
    if spec.irradiance is not None:
        size, padding = spec.irradiance["size"], spec.irradiance["padding"]
        out.update(
            SATBAKE_IRR_SIZE=size,
            SATBAKE_IRR_PADDING=padding,
            SATBAKE_IRR_TEXELS=size + 2 * padding,
            SATBAKE_IRR_SEAM_BAND=2.0 / size,
        )
    if spec.chain is not None:
        rough = spec.chain["roughness"]
        out.update(
            SATBAKE_CHAIN_LEVELS=len(rough),
            SATBAKE_CHAIN_ROUGHNESS=_array("float", rough),
            SATBAKE_CHAIN_MIPS=int(spec.chain["mips"]),
        )
    return out


def source(name: str, spec: RuntimeSpec | None) -> str:
    """Flattened text of a shader under ``gl/`` with the bake's defines (none without a spec)."""
    text = kernels.source("gl", name, defines(spec) if spec is not None else None)
    header = (
        "// Generated by satbake from gl/" + name + " (docs/runtime-shader.md): do not edit;\n"
        "// regenerate with `satbake shader -o DIR --manifest OUT/<probe>/manifest.json`.\n"
    )
    if re.match(r"#\s*version\b", text):
        first, _, rest = text.partition("\n")
        return first + "\n" + header + rest
    return header + text


def tool(name: str) -> str:
    """Path of glslangValidator / spirv-cross, or SettingsError naming the Debian package."""
    path = shutil.which(name)
    if path is None:
        raise SettingsError(
            f"{name} not found: install the Debian package {TOOL_PACKAGES[name]} "
            "(scripts/setup.sh does) to emit or validate HLSL / MSL"
        )
    return path


def _run(args: list[str], what: str) -> str:
    done = subprocess.run(args, capture_output=True, text=True, timeout=_TIMEOUT, check=False)
    if done.returncode != 0:
        output = (done.stdout + done.stderr).strip()
        raise OutputError(f"{what} failed ({' '.join(args[:2])} ...): {output[-2000:]}")
    return done.stdout


def compile_glsl(text: str, stage: str, target: str, work: Path, name: str) -> Path:
    """Compile a complete GLSL 4.50 shader with glslangValidator.

    ``target`` ``"opengl"``: validation as OpenGL GLSL (no output file); ``"vulkan"``: SPIR-V
    for Vulkan 1.0, returned.  OutputError with the compiler's messages on failure.
    """
    exe = tool("glslangValidator")
    src = work / f"{name}.{stage}"
    src.write_text(text)
    if target == "opengl":
        _run([exe, "-S", stage, str(src)], f"glslangValidator (OpenGL) on {name}")
        return src
    spv = work / f"{name}.{stage}.spv"
    _run(
        [exe, "-V", "--target-env", "vulkan1.0", "-S", stage, "-o", str(spv), str(src)],
        f"glslangValidator (Vulkan) on {name}",
    )
    return spv


def cross_compile(spv: Path, language: str) -> str:
    """spirv-cross translation of SPIR-V: ``"hlsl"`` (shader model 5.0) or ``"msl"`` (MSL 2.0)."""
    exe = tool("spirv-cross")
    if language == "hlsl":
        args = [exe, str(spv), "--hlsl", "--shader-model", "50"]
    elif language == "msl":
        args = [exe, str(spv), "--msl", "--msl-version", "20000"]
    else:
        raise SettingsError(f"cross-compilation target {language!r}: choose hlsl or msl")
    return _run(args, f"spirv-cross --{language} on {spv.name}")


def recompile_hlsl(text: str, stage: str, work: Path, name: str) -> None:
    """Compile HLSL with glslang's HLSL front end (entry ``main``) to check it re-parses."""
    exe = tool("glslangValidator")
    src = work / f"{name}.{stage}.hlsl"
    src.write_text(text)
    _run(
        [
            exe,
            "-D",
            "-V",
            "-e",
            "main",
            "-S",
            stage,
            "-o",
            str(work / f"{name}.hlsl.spv"),
            str(src),
        ],
        f"glslangValidator (HLSL) on {name}",
    )


def emit(
    out_dir: str | Path,
    manifest: dict[str, Any] | None = None,
    languages: Sequence[str] = ("glsl",),
    validate: bool = True,
) -> list[dict[str, Any]]:
    """Write the runtime shaders for ``manifest`` (None: GLSL templates without the bake's
    defines) into ``out_dir``; returns manifest-style entries (``role: "shader"``).

    ``validate`` compiles every complete GLSL shader for OpenGL 4.5 and Vulkan with
    glslangValidator first (HLSL / MSL always go through it).  Raises SettingsError for an
    unknown language, a missing tool, or HLSL / MSL without a manifest.
    """
    langs = tuple(dict.fromkeys(languages))
    unknown = [lang for lang in langs if lang not in SHADER_LANGUAGES]
    if unknown:
        raise SettingsError(
            f"shader language(s) {unknown}: choose from {', '.join(SHADER_LANGUAGES)}"
        )
    spec = runtime_spec(manifest) if manifest is not None else None
    cross = [lang for lang in langs if lang != "glsl"]
    if cross and spec is None:
        raise SettingsError("HLSL / MSL need the bake's parameters: pass its manifest.json")
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{out}: cannot create folder: {exc.strerror or exc}") from exc
    entries: list[dict[str, Any]] = []
    texts = {name: source(src, spec) for src, name, _ in SHADERS}
    with tempfile.TemporaryDirectory(prefix="satbake-shader-") as tmp:
        work = Path(tmp)
        spirv: dict[str, Path] = {}
        if spec is not None and (validate or cross):
            for _, name, stage in SHADERS:
                if stage == "include":
                    continue
                stem = name.rsplit(".", 1)[0]
                if validate:
                    compile_glsl(texts[name], stage, "opengl", work, stem)
                spirv[name] = compile_glsl(texts[name], stage, "vulkan", work, stem)
        if "glsl" in langs:
            for src, name, stage in SHADERS:
                atomic_write(out / name, texts[name])
                entries.append(_entry(name, "glsl", stage, src, spec))
        for lang in cross:
            for src, name, stage in SHADERS:
                if stage == "include":
                    continue
                text = cross_compile(spirv[name], lang)
                if lang == "hlsl" and validate:
                    recompile_hlsl(text, stage, work, name.rsplit(".", 1)[0])
                target = f"{name}.{lang}"
                atomic_write(out / target, text)
                entries.append(_entry(target, lang, stage, src, spec))
    return entries


def bindings(spec: RuntimeSpec) -> list[dict[str, Any]]:
    """The textures the shader binds: binding, sampler, texel format, layers, source file."""
    out: list[dict[str, Any]] = []
    for order, info in spec.tables.items():
        wrap = info.encoding == "wrap"
        out.append(
            {
                "binding": order - 1,
                "name": f"satbake_sat{order}",
                "sampler": "usampler2DArray" if wrap else "sampler2DArray",
                "format": ("RG32UI" if info.limbs == 2 else "RGBA32UI") if wrap else "R32F",
                "layers": "6: layer = 3 face + channel (front R G B, back R G B)",
                "texels": "texel (i, j) = table[j, i], limbs w0.. in R, G, B, A",
                "size": [spec.texels, spec.texels],
                "source": info.path,
            }
        )
    if spec.irradiance is not None:
        size = spec.irradiance["size"] + 2 * spec.irradiance["padding"]
        out.append(
            {
                "binding": 3,
                "name": "satbake_irradiance",
                "sampler": "sampler2DArray",
                "format": "RGBA32F (or RGB32F)",
                "layers": "2: front, back",
                "size": [size, size],
                "source": spec.irradiance["path"],
            }
        )
    if spec.chain is not None:
        out.append(
            {
                "binding": 4,
                "name": "satbake_chain",
                "sampler": "samplerCube",
                "format": "as in the file (RGBA16F / RGBA32F), trilinear, seamless",
                "mips": spec.chain["mips"],
                "size": [spec.chain["size"], spec.chain["size"]],
                "source": spec.chain["paths"],
            }
        )
    return out


def _entry(name: str, lang: str, stage: str, src: str, spec: RuntimeSpec | None) -> dict[str, Any]:
    fields: dict[str, Any] = {
        "language": lang,
        "stage": stage,
        "source": f"gl/{src}",
        "format": {"glsl": "glsl450", "hlsl": "hlsl_sm50", "msl": "msl20"}[lang],
    }
    if stage == "include" or name.startswith("satbake_ibl_entry"):
        fields["entry_points"] = list(ENTRY_POINTS)
    if spec is not None and stage in ("include", "frag"):
        fields["bindings"] = bindings(spec)
        fields["sat_max_roughness"] = spec.max_roughness
        fields["sat_roughness_grid"] = list(spec.roughness)
    return file_entry("shader", name, **fields)


def write_bake_shaders(
    folder: str | Path, manifest: dict[str, Any], settings: Settings
) -> list[dict[str, Any]]:
    """The bake's ``shader`` output: :func:`emit` into the staging folder with the settings'
    languages.  GLSL is not re-validated here (the tests compile it for OpenGL and Vulkan);
    HLSL / MSL go through glslangValidator and spirv-cross."""
    languages = tuple(getattr(settings, "shader_languages", ("glsl",)))
    return emit(folder, manifest, languages, validate=False)
