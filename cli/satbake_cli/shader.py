"""``satbake shader -o DIR [--lang glsl,hlsl,msl] [--manifest OUT/<probe>/manifest.json]``.

Writes the reference runtime shader (docs/runtime-shader.md): ``satbake_ibl.glsl`` (the include
engines use), a minimal entry point and a complete example material, with the bake's parameters
as #defines when a manifest is given (without one: templates that name the defines they need).
``--lang hlsl`` / ``msl`` compile to SPIR-V with glslangValidator and translate with spirv-cross
(Debian packages glslang-tools, spirv-cross; they need a manifest).  Every GLSL shader is
compiled for OpenGL 4.5 and Vulkan first unless ``--no-validate``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from satbake.errors import EXIT_CODES_HELP, ExitCode, SettingsError
from satbake.manifest import read_manifest


def _languages(text: str) -> tuple[str, ...]:
    return tuple(x.strip() for x in text.split(",") if x.strip())


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "shader",
        help="emit the runtime shader (GLSL, HLSL, MSL) for a bake",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=EXIT_CODES_HELP,
    )
    p.add_argument("-o", "--out", type=Path, required=True, help="output folder")
    p.add_argument(
        "--lang",
        type=_languages,
        default=("glsl",),
        metavar="glsl,hlsl,msl",
        help="languages to write (default glsl)",
    )
    p.add_argument("--manifest", type=Path, metavar="FILE", help="the bake's manifest.json")
    p.add_argument("--no-validate", action="store_true", help="do not compile the GLSL first")
    p.add_argument("--json", action="store_true", help="print the file entries as JSON")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from satbake.runtime.shader import emit  # loads numpy (see satbake_cli)

    manifest = None
    if args.manifest is not None:
        try:
            manifest = read_manifest(args.manifest)
        except (OSError, ValueError) as exc:
            raise SettingsError(f"{args.manifest}: cannot read the manifest: {exc}") from exc
    validate = not args.no_validate and manifest is not None
    entries = emit(args.out, manifest, args.lang, validate=validate)
    if args.json:
        print(json.dumps(entries, indent=2))
    else:
        for entry in entries:
            print(f"{args.out / entry['path']} ({entry['language']}, {entry['stage']})")
    return ExitCode.OK
