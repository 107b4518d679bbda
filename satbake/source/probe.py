"""Probe reading: file(s) -> :class:`Probe`, linear float32 RGB in the working colour space.

Stages of :func:`load_probe`, each one a small function below:

1. open the file(s) with OpenImageIO and pick the part/subimage and channels (R, G, B; A dropped;
   one grey channel replicated); refuse before reading any pixel if the float32 copy would exceed
   ``max_bytes``, and refuse 8/16-bit integer (LDR) files unless ``allow_ldr``;
2. resolve the projection (given, from the EXR ``envmap`` attribute, or from the aspect ratio);
3. NaN/Inf: an error naming the count and the first pixel, or replaced by 0 with ``sanitize``;
4. colour: OpenColorIO CPU processor from the source colour space to the working space: a named
   space (option or file metadata) converted by the config, or the file's chromaticities (EXR
   attribute, Radiance ``PRIMARIES=``, the OpenEXR default Rec.709/D65) as an exact float64
   matrix with Bradford adaptation (:mod:`satbake.source.colour`) in an OCIO ``MatrixTransform``;
5. negative values (counted in the working space) clamped to 0 unless ``keep_negative``;
6. cube layouts cut into GL faces ``[6, S, S, 3]`` (:mod:`satbake.geometry.projections`).

:meth:`Probe.lookup` samples the probe in its own projection (bilinear) for world directions, with
``rotate`` / ``flip_x`` applied there.  Every user-caused failure is a one-line
:class:`~satbake.errors.ProbeError` naming the file, or a :class:`~satbake.errors.SettingsError`.
Conventions, layouts and policies are described for users in ``docs/probes.md``.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import logging
import math
import os
import stat
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import OpenImageIO as oiio
import PyOpenColorIO as OCIO

from satbake.errors import ProbeError, SettingsError
from satbake.geometry import projections as proj
from satbake.settings import PROJECTIONS  # (defined there, light, for the command line)
from satbake.source import colour

__all__ = ["PROJECTIONS", "Probe", "ProbeReport", "inspect_probe", "load_probe"]

CUBE_PROJECTIONS = ("cross-h", "cross-v", "strip-h", "strip-v", "faces")
DISC_PROJECTIONS = ("angular", "mirrorball")

DEFAULT_MAX_BYTES = 4 << 30
LINEAR_REC709 = "Linear Rec.709 (sRGB)"
SRGB_ENCODED = "sRGB Encoded Rec.709 (sRGB)"

_log = logging.getLogger(__name__)

_CHUNK = 1 << 18  # directions per lookup chunk: bounds temporaries to a few tens of MiB
_ASPECT_TOLERANCE = 0.02  # relative: 1023x768 is still "4:3" (and then fails the exact layout fit)
_AUTO_ASPECTS = (
    ("equirect", 2.0),
    ("cross-h", 4.0 / 3.0),
    ("cross-v", 3.0 / 4.0),
    ("strip-h", 6.0),
    ("strip-v", 1.0 / 6.0),
)
# Linear colour spaces whose chromaticities (rx ry gx gy bx by wx wy) satbake knows, with the
# names and aliases a config may give them (ocio://default's name first).  A file's chromaticities
# within _NAMED_TOLERANCE of one of them are reported by its name; a working space among them is
# the target of the chromaticities matrix (otherwise the first of them the config has is, and the
# config converts on from there).
_NAMED_CHROMATICITIES: tuple[tuple[tuple[str, ...], colour.Chromaticities], ...] = (
    ((LINEAR_REC709, "lin_rec709", "lin_srgb", "Utility - Linear - sRGB"), colour.REC709),
    (("ACES2065-1", "lin_ap0", "aces"), colour.ACES_AP0),
    (("ACEScg", "lin_ap1"), colour.ACES_AP1),
    (("Linear P3-D65", "lin_p3d65", "Utility - Linear - P3-D65"), colour.P3_D65),
    (("Linear Rec.2020", "lin_rec2020", "Utility - Linear - Rec.2020"), colour.REC2020),
    (("Linear AdobeRGB", "lin_adobergb"), colour.ADOBE_RGB),
)
_NAMED_TOLERANCE = 1e-3  # xy units
# A chromaticities matrix this close to the identity (largest entry difference) is not applied:
# float32 storage of a set equal to the working space's leaves ~1e-7, below the 1e-6 relative
# accuracy the conversion promises, and skipping it keeps such files' pixels bit for bit.
_IDENTITY_TOLERANCE = 1e-6
_SAME_SET = 1e-7  # xy: two files' sets agree when they differ by float32 rounding only
_RADIANCE_HEADER_MAX = 1 << 16  # bytes of a .hdr file searched for the header's PRIMARIES= line
# OIIO's legacy colour-space names that OCIO configs do not define.  OIIO's pnm reader labels
# every PFM "Rec709" (the primaries; PFM data is linear by definition).
_LEGACY_FLOAT = {"linear": LINEAR_REC709, "scene_linear": LINEAR_REC709, "rec709": LINEAR_REC709}
_LEGACY_LDR = {"srgb": SRGB_ENCODED, "rec709": SRGB_ENCODED}
_INTEGER_TYPES = (oiio.UINT8, oiio.INT8, oiio.UINT16, oiio.INT16, oiio.UINT32, oiio.INT32)


@dataclass(frozen=True)
class ProbeReport:
    """What validation found and did (JSON-serialisable with :func:`dataclasses.asdict`).

    ``negative_count`` counts channel values below 0 in the working space (with no colour
    conversion: exactly the file's negative values; after one it includes out-of-gamut colours).
    ``nonfinite_first`` is the (x, y) file pixel of the first NaN/Inf in row-major order.
    ``min``, ``max``, ``mean`` are over all channel values after the policy.  ``dynamic_range`` is
    the largest pixel luminance over the smallest positive one (the config's luma weights), and 0.0
    when no pixel has a positive luminance, so it is always finite.
    """

    negative_count: int
    negatives_clamped: bool
    nonfinite_count: int
    nonfinite_first: tuple[int, int] | None
    sanitized: bool
    min: float
    max: float
    mean: float
    dynamic_range: float


@dataclass(frozen=True, eq=False)
class Probe:
    """A validated probe in its native projection (see ``docs/probes.md`` for every layout).

    ``pixels`` is float32, C-contiguous, linear RGB in ``working_space``: ``[H, W, 3]`` for
    equirect / angular / mirrorball, ``[6, S, S, 3]`` for every cube layout, faces in GL order
    +X, -X, +Y, -Y, +Z, -Z, each in GL cube-map addressing with row 0 at t = 0.

    Colour: ``source_colorspace`` names the source (an OCIO colour space, or
    ``"chromaticities (rx ry gx gy bx by wx wy)"`` for a set matching no named space);
    ``colour_source`` says where it came from (``input_colorspace``, ``oiio:ColorSpace``,
    ``chromaticities``, ``PRIMARIES``, ``exr-default`` or ``assumed``); ``chromaticities`` are the
    eight values used, if any; ``colour_matrix`` is the 3 x 3 matrix (rows; float64) the
    conversion applied to file RGB, the identity when none was, None when it is not a matrix.
    """

    path: Path
    projection: str
    pixels: np.ndarray
    file_format: str
    source_colorspace: str
    working_space: str
    ocio_config: str
    sha256: str
    report: ProbeReport
    rotate_deg: float
    flip_x: bool
    colour_source: str = "unknown"
    chromaticities: tuple[float, ...] | None = None
    colour_matrix: tuple[tuple[float, float, float], ...] | None = None

    def lookup(self, dirs: np.ndarray) -> np.ndarray:
        """Radiance ``[..., 3]`` float64 for unit world directions ``[..., 3]`` (+Y up).

        Bilinear interpolation of the source in its own projection: equirect wraps in azimuth and
        clamps at the poles (the half rows above the first and below the last texel centre are
        flat); cube faces are padded from their neighbours, so interpolation is continuous across
        face seams; disc maps only interpolate texels whose centres lie in the disc (the corners
        outside it hold copies of the nearest rim texel).  The environment is first mirrored
        (``flip_x``: x -> -x) and then turned ``rotate_deg`` about +Y by the right-hand rule
        (counter-clockwise seen from above: content at azimuth phi moves to phi - rotate, phi as
        in conventions.md, which grows clockwise seen from above).
        """
        d = np.asarray(dirs, dtype=np.float64)
        flat = d.reshape(-1, 3)
        out = np.empty(flat.shape, dtype=np.float64)
        to_source = self._world_to_source
        sample = self._sampler
        for start in range(0, flat.shape[0], _CHUNK):
            chunk = flat[start : start + _CHUNK]
            if to_source is not None:
                chunk = chunk @ to_source.T
            out[start : start + _CHUNK] = sample(chunk)
        return out.reshape(d.shape)

    @property
    def texel_angle(self) -> float:
        """Mean angular size (radians) of a texel along a great circle of the projection.

        Equirect: pi / H (= 2 pi / W at 2:1); cube: pi / (2 S) (a face spans 90 degrees);
        angular and mirror ball: 2 pi / S (pi from centre to rim over S / 2 texels).
        """
        if self.projection == "equirect":
            return math.pi / self.pixels.shape[0]
        if self.projection in CUBE_PROJECTIONS:
            return math.pi / (2.0 * self.pixels.shape[1])
        return 2.0 * math.pi / self.pixels.shape[0]

    def mean_radiance(self) -> np.ndarray:
        """Solid-angle-weighted mean radiance over the sphere, float64 ``[3]``.

        Each native texel is weighted by its solid angle: exact for equirect rows
        ((cos theta0 - cos theta1) dphi) and cube texels (:func:`~satbake.geometry.projections.
        cube_texel_solid_angles`), integrated numerically for the disc maps (Gauss-Legendre 4 x 4
        inside the disc, a 32 x 32 grid on texels the rim cuts).  The sum is divided by the total
        weight (4 pi up to that quadrature), so a constant probe returns its constant exactly.
        Rotation and mirroring do not change it.
        """
        weights = _solid_angles(self.projection, self.pixels.shape)
        images = self.pixels.reshape((-1, *self.pixels.shape[-3:]))
        total = np.zeros(3)
        for image in images:
            for row, w in zip(image, weights, strict=True):
                total += w @ row
        return total / (weights.sum() * images.shape[0])

    @property
    def world_to_source(self) -> np.ndarray | None:
        """3 x 3 matrix taking world directions to the source's own frame (None: identity)."""
        return self._world_to_source

    @cached_property
    def _world_to_source(self) -> np.ndarray | None:
        """Matrix taking world directions to source directions (None for the identity)."""
        if self.rotate_deg == 0.0 and not self.flip_x:
            return None
        a = math.radians(self.rotate_deg)
        c, s = math.cos(a), math.sin(a)
        unrotate = np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])  # R_y(-rotate)
        flip = np.diag([-1.0 if self.flip_x else 1.0, 1.0, 1.0])
        return flip @ unrotate

    @cached_property
    def _sampler(self) -> Callable[[np.ndarray], np.ndarray]:
        """Bilinear sampler: source directions ``[n, 3]`` -> radiance ``[n, 3]`` float64."""
        if self.projection == "equirect":
            height, width = self.pixels.shape[:2]
            table = self.pixels.reshape(-1, 3)

            def equirect(d: np.ndarray) -> np.ndarray:
                x, y = proj.dir_to_equirect(d, width, height)
                return _bilinear(table, 0, x, y, width, height, wrap_x=True)

            return equirect
        if self.projection in CUBE_PROJECTIONS:
            size = self.pixels.shape[1]
            padded = pad_cube(self.pixels).reshape(-1, 3)
            face_stride = (size + 2) ** 2

            def cube(d: np.ndarray) -> np.ndarray:
                face, x, y = proj.dir_to_cube(d, size)
                return _bilinear(padded, face * face_stride, x + 1.0, y + 1.0, size + 2, size + 2)

            return cube
        size = self.pixels.shape[0]
        to_disc = proj.dir_to_angular if self.projection == "angular" else proj.dir_to_mirrorball
        filled = _fill_outside_disc(self.pixels).reshape(-1, 3)

        def disc(d: np.ndarray) -> np.ndarray:
            x, y = to_disc(d, size)
            return _bilinear(filled, 0, x, y, size, size)

        return disc


# --- public entry points -------------------------------------------------------------------------


def load_probe(
    path: str | Path | Sequence[str | Path],
    projection: str = "auto",
    *,
    layer: str | None = None,
    rotate: float = 0.0,
    flip_x: bool = False,
    input_colorspace: str | None = None,
    working_space: str = LINEAR_REC709,
    ocio_config: str = "ocio://default",
    allow_ldr: bool = False,
    sanitize: bool = False,
    keep_negative: bool = False,
    radiance_scale: tuple[float, float, float] = (1.0, 1.0, 1.0),
    max_bytes: int = DEFAULT_MAX_BYTES,
) -> Probe:
    """Read, validate and convert a probe; see the module docstring for the stages.

    path: one file; six face files in GL order (+X -X +Y -Y +Z -Z); or one path containing
        ``{face}``, expanded to px nx py ny pz nz.
    projection: one of :data:`PROJECTIONS`, or "auto" (EXR envmap attribute, else aspect ratio).
    layer: EXR part name or channel prefix (``diffuse`` for ``diffuse.R`` ...) to read.
    rotate, flip_x: degrees about +Y (right-hand rule) and an x mirror, applied by ``lookup``.
    input_colorspace: overrides the file's colour space; working_space, ocio_config: the target
        colour space and the OCIO config (a built-in ``ocio://`` name or a file).
    allow_ldr: accept 8/16-bit integer files (as sRGB-encoded unless input_colorspace says).
    sanitize: replace NaN/Inf by 0 instead of failing; keep_negative: do not clamp values < 0.
    radiance_scale: R, G, B multipliers of the working-space radiance (a USD dome light's
        colour x intensity x 2^exposure); the report describes the file before it.
    max_bytes: refuse files whose float32 pixels would take more memory than this.

    Raises ProbeError for bad files and SettingsError for bad options.
    """
    _check_choice("projection", projection, ("auto", *PROJECTIONS))
    if not math.isfinite(rotate):
        raise SettingsError(f"rotate must be a finite number of degrees, got {rotate!r}")
    config = _ocio_config(ocio_config)
    working = _colorspace(config, working_space, "working_space")
    requested = (
        _colorspace(config, input_colorspace, "input_colorspace") if input_colorspace else None
    )
    paths, pattern = _probe_paths(path, projection)

    with _opened(paths, layer) as headers:
        _check_budget(headers, max_bytes)
        kind = _probe_projection(projection, headers)
        _check_minimum_size(kind, headers)
        ldr = any([_check_ldr(h, allow_ldr) for h in headers])
        source = (
            _Colour("input_colorspace", requested, None)
            if requested
            else _file_colour(config, headers, ldr)
        )
        processor, matrix = _conversion(ocio_config, source, working)
        stack = _read_stack(headers)

    nonfinite_count, nonfinite_first = _check_finite(stack, paths, sanitize)
    if processor is not None:
        for image in stack:
            processor.applyRGB(image)
    negative_count = int(np.count_nonzero(stack < 0.0))
    if negative_count and not keep_negative:
        np.maximum(stack, 0.0, out=stack)
    report = ProbeReport(
        negative_count=negative_count,
        negatives_clamped=negative_count > 0 and not keep_negative,
        nonfinite_count=nonfinite_count,
        nonfinite_first=nonfinite_first,
        sanitized=nonfinite_count > 0,
        **_value_stats(stack, config.getDefaultLumaCoefs()),
    )
    if tuple(radiance_scale) != (1.0, 1.0, 1.0):
        stack *= np.asarray(radiance_scale, dtype=stack.dtype)
    if source.source == "assumed":  # said once the probe is known to be good: errors stay one line
        _log.warning(
            "%s: no colour space in the file's metadata; assuming %r", paths[0], source.name
        )
    probe = Probe(
        path=pattern or paths[0],
        projection="strip-v" if kind == "exr-cube" else kind,
        pixels=_arrange(kind, stack),
        file_format=headers[0].format_name,
        source_colorspace=source.label,
        working_space=working,
        ocio_config=ocio_config,
        sha256=_sha256(paths),
        report=report,
        rotate_deg=float(rotate),
        flip_x=bool(flip_x),
        colour_source=source.source,
        chromaticities=source.chromaticities,
        colour_matrix=None if matrix is None else _rows(matrix),
    )
    _warn_absurd_texel(probe, paths)
    return probe


ABSURD_VALUE = 1e20  # a texel channel above this holding ...
ABSURD_SHARE = 0.5  # ... more than this share of the probe's energy is warned about


def _warn_absurd_texel(probe: Probe, paths: Sequence[Path]) -> None:
    """Warn (not refuse: HDR suns are real) when one texel over :data:`ABSURD_VALUE` holds more
    than :data:`ABSURD_SHARE` of the probe's solid-angle-weighted energy: a corrupt texel would
    otherwise scale every output by orders of magnitude without a word."""
    pixels = probe.pixels
    if pixels.size == 0 or float(pixels.max()) <= ABSURD_VALUE:
        return
    images = pixels.reshape((-1, *pixels.shape[-3:]))
    weights = _solid_angles(probe.projection, pixels.shape)
    energy = images.astype(np.float64).sum(axis=-1) * weights
    total = float(energy.sum())
    index = int(np.argmax(energy))
    if not total > 0.0 or energy.ravel()[index] <= ABSURD_SHARE * total:
        return
    image, y, x = (int(i) for i in np.unravel_index(index, energy.shape))
    face = f", face {image}" if energy.shape[0] > 1 else ""
    path = paths[image] if len(paths) == energy.shape[0] else paths[0]
    _log.warning(
        "%s: texel (x=%d, y=%d%s) = %.3g holds %.0f %% of the probe's energy; a corrupt value? "
        "every output scales with it",
        path,
        x,
        y,
        face,
        float(images[image, y, x].max()),
        100.0 * float(energy.ravel()[index]) / total,
    )


def inspect_probe(
    path: str | Path | Sequence[str | Path], projection: str = "auto", *, layer: str | None = None
) -> dict[str, Any]:
    """Describe a probe for ``satbake info`` (JSON-serialisable), without judging its values.

    Reports the header (format, size, channels, pixel type, compression, parts), the projection
    (detected; None with ``projection_error`` when it cannot be), the declared colour space, and
    statistics of the raw values: min/max/mean and dynamic range over the finite values, negative
    and NaN/Inf counts with the first NaN/Inf pixel.  Fails only on unreadable files.
    """
    _check_choice("projection", projection, ("auto", *PROJECTIONS))
    paths, pattern = _probe_paths(path, projection)
    with _opened(paths, layer) as headers:
        files = [_header_info(h) for h in headers]
        info: dict[str, Any] = dict(files[0]) if len(files) == 1 else {"files": files}
        info["path"] = str(pattern or paths[0])
        try:
            kind = _probe_projection(projection, headers)
            info["projection"] = "strip-v" if kind == "exr-cube" else kind
        except ProbeError as error:
            info["projection"], info["projection_error"] = None, error.message
        _check_budget(headers, DEFAULT_MAX_BYTES)
        stack = _read_stack(headers)
    finite = np.isfinite(stack)
    nonfinite = int(finite.size - np.count_nonzero(finite))
    first = _first_pixel(~finite) if nonfinite else None
    info["negative_count"] = int(np.count_nonzero(stack < 0.0))
    info["nonfinite_count"] = nonfinite
    info["nonfinite_first"] = first and {"file": str(paths[first[0]]), "x": first[1], "y": first[2]}
    good = stack.reshape(-1, 3)[finite.reshape(-1, 3).all(axis=1)] if nonfinite else stack
    info.update(_value_stats(good, _ocio_config("ocio://default").getDefaultLumaCoefs()))
    return info


# --- paths and headers ---------------------------------------------------------------------------


def _check_choice(what: str, value: str, choices: Sequence[str]) -> None:
    if value not in choices:
        raise SettingsError(f"unknown {what} {value!r}; choose one of: {', '.join(choices)}")


def _probe_paths(
    path: str | Path | Sequence[str | Path], projection: str
) -> tuple[list[Path], Path | None]:
    """(files, pattern): one file, or six face files from a ``{face}`` pattern or a sequence."""
    if isinstance(path, (str, os.PathLike)):
        text = os.fspath(path)
        if "{face}" in text:
            paths = [Path(text.replace("{face}", token)) for token in proj.FACE_TOKENS]
            return _check_faces_projection(paths, projection), Path(text)
        if projection == "faces":
            raise SettingsError(
                f"projection 'faces' needs six files or a path containing {{face}}, got {text!r}"
            )
        return [Path(text)], None
    paths = [Path(p) for p in path]
    if len(paths) != 6:
        raise SettingsError(f"a faces probe needs six files (+X -X +Y -Y +Z -Z), got {len(paths)}")
    return _check_faces_projection(paths, projection), None


def _check_faces_projection(paths: list[Path], projection: str) -> list[Path]:
    if projection not in ("auto", "faces"):
        raise SettingsError(f"six face files are a 'faces' probe, not {projection!r}")
    return paths


@dataclass(frozen=True)
class _Header:
    """An open file with its chosen subimage and channel indices (3 for RGB, 1 for grey)."""

    path: Path
    inp: oiio.ImageInput
    format_name: str
    subimage: int
    spec: oiio.ImageSpec  # of that subimage
    channels: tuple[int, ...]
    subimages: tuple[tuple[str, tuple[str, ...]], ...]  # (name, channel names) of every subimage

    @property
    def read_bytes(self) -> int:
        """Bytes of the float32 buffer the pixel read allocates (the channel span it reads)."""
        span = max(self.channels) - min(self.channels) + 1
        return int(self.spec.width) * int(self.spec.height) * span * 4


@contextlib.contextmanager
def _opened(paths: Sequence[Path], layer: str | None) -> Iterator[list[_Header]]:
    """Open every file (headers only) and close them all on exit."""
    headers: list[_Header] = []
    try:
        for p in paths:
            headers.append(_open(p, layer))
        yield headers
    finally:
        for h in headers:
            h.inp.close()


def _open(path: Path, layer: str | None) -> _Header:
    try:
        mode = os.stat(path).st_mode  # before any open(): a FIFO would block it
    except FileNotFoundError:
        raise ProbeError(path, "no such file") from None
    except OSError as exc:
        raise ProbeError(path, f"cannot read: {exc.strerror or exc}") from None
    if not stat.S_ISREG(mode):
        raise ProbeError(path, f"not a regular file ({_file_kind(mode)})")
    if path.stat().st_size == 0:
        raise ProbeError(path, "empty file (0 bytes)")
    inp = oiio.ImageInput.open(str(path), _open_config())
    if inp is None:
        raise ProbeError(path, f"not a readable image: {_one_line(oiio.geterror())}")
    try:
        subimages: list[tuple[str, tuple[str, ...], Any]] = []
        while inp.seek_subimage(len(subimages), 0):
            spec = inp.spec()
            name = spec.getattribute("name") or spec.getattribute("oiio:subimagename") or ""
            subimages.append((str(name), tuple(spec.channelnames), spec))
        inp.geterror()  # the failed seek past the last subimage leaves an error message
        index, channels = _select_channels(path, [(n, c) for n, c, _ in subimages], layer)
        spec = subimages[index][2]
        if spec.deep:
            raise ProbeError(path, "deep images are not supported")
        return _Header(
            path=path,
            inp=inp,
            format_name=inp.format_name(),
            subimage=index,
            spec=spec,
            channels=channels,
            subimages=tuple((n, c) for n, c, _ in subimages),
        )
    except BaseException:
        inp.close()
        raise


@functools.lru_cache(maxsize=1)
def _file_kind(mode: int) -> str:
    kinds = (
        (stat.S_ISDIR, "a folder"),
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
    )
    return next((name for test, name in kinds if test(mode)), "not a file")


def _open_config() -> oiio.ImageSpec:
    """Open hints: PFM rows are stored bottom to top, and OIIO 3 only flips them when asked."""
    config = oiio.ImageSpec()
    config.attribute("pnm:pfmflip", 1)
    return config


def _select_channels(
    path: Path, subimages: list[tuple[str, tuple[str, ...]]], layer: str | None
) -> tuple[int, tuple[int, ...]]:
    """(subimage, channel indices): see ``docs/probes.md`` "Channels and layers"."""

    def rgb(names: tuple[str, ...], prefix: str = "") -> tuple[int, ...] | None:
        wanted = [prefix + c for c in "RGB"]
        return tuple(names.index(w) for w in wanted) if all(w in names for w in wanted) else None

    if layer is None:
        for index, (_, names) in enumerate(subimages):
            found = rgb(names)
            if found:
                return index, found
        if len(subimages[0][1]) == 1 and _grey(subimages[0][1][0]):
            return 0, (0,)
    else:
        for index, (name, names) in enumerate(subimages):
            found = rgb(names, layer + ".") or (rgb(names) if name == layer else None)
            if found:
                return index, found
            if name == layer and len(names) == 1 and _grey(names[0]):
                return index, (0,)
        parts = ", ".join(repr(n) for n, _ in subimages if n) or "none"
        layers = ", ".join(repr(x) for x in _layers(subimages)) or "none"
        raise ProbeError(
            path,
            f"no part or layer {layer!r} with R, G, B channels (parts: {parts}; layers: {layers})",
        )
    listing = "; ".join(f"{n or '#' + str(i)}: {','.join(c)}" for i, (n, c) in enumerate(subimages))
    raise ProbeError(
        path,
        f"unsupported channel layout ({listing}): no colour channel; need R, G, B (A is "
        "ignored) or one grey channel (Y)"
        + (f"; choose a layer: {', '.join(_layers(subimages))}" if _layers(subimages) else ""),
    )


def _grey(channel: str) -> bool:
    """Whether a lone channel is colour (Y, R, G or B, a layer prefix allowed): a file holding
    only A, Z or another non-colour channel is refused rather than read as grey radiance."""
    return channel.rsplit(".", 1)[-1].upper() in ("Y", "R", "G", "B")


def _layers(subimages: list[tuple[str, tuple[str, ...]]]) -> list[str]:
    """Channel-name prefixes that have R, G and B channels (``diffuse`` for ``diffuse.R`` ...)."""
    found: list[str] = []
    for _, names in subimages:
        for name in names:
            prefix = name.rpartition(".")[0]
            if prefix and prefix not in found and all(f"{prefix}.{c}" in names for c in "RGB"):
                found.append(prefix)
    return found


def _check_budget(headers: Sequence[_Header], max_bytes: int) -> None:
    total = sum(h.read_bytes for h in headers)
    if total > max_bytes:
        h = headers[0]
        raise ProbeError(
            h.path,
            f"reading {h.spec.width}x{h.spec.height} pixels x {len(headers)} file(s) needs "
            f"{_size(total)} of float32, over the memory budget max_bytes = {_size(max_bytes)}",
        )


def _size(n: int) -> str:
    if n < 1024:
        return f"{n} B"
    value = float(n)
    for unit in ("KiB", "MiB", "GiB"):
        value /= 1024.0
        if value < 1024.0 or unit == "GiB":
            break
    return f"{value:.1f} {unit}"


def _check_ldr(header: _Header, allow_ldr: bool) -> bool:
    """True for an integer-valued file; ProbeError for one unless ``allow_ldr``."""
    fmt = header.spec.format
    if fmt.basetype not in _INTEGER_TYPES:
        return False
    if not allow_ldr:
        raise ProbeError(
            header.path,
            f"{fmt.size() * 8}-bit LDR image (integer pixels, not HDR radiance); pass --allow-ldr "
            f"(allow_ldr=True) to read it as {SRGB_ENCODED!r} or as --input-colorspace",
        )
    return True


def _read_stack(headers: Sequence[_Header]) -> np.ndarray:
    """Pixels of every file as one ``[files, H, W, 3]`` float32 array."""
    if len(headers) == 1:
        return _read_pixels(headers[0])[None]
    return np.stack([_read_pixels(h) for h in headers])


def _read_pixels(header: _Header) -> np.ndarray:
    """RGB float32 ``[H, W, 3]`` of the header's subimage and channels (grey replicated)."""
    spec, channels = header.spec, header.channels
    lo, hi = min(channels), max(channels) + 1
    data = header.inp.read_image(header.subimage, 0, lo, hi, oiio.FLOAT)
    error = header.inp.geterror()
    if data is None or error:
        raise ProbeError(header.path, f"read failed (truncated or corrupt?): {_one_line(error)}")
    shape = (int(spec.height), int(spec.width), hi - lo)
    if data.shape != shape:
        raise ProbeError(header.path, f"short read: got {data.shape} values for {shape}")
    picked = [c - lo for c in channels]
    if len(picked) == 1:
        return np.repeat(data[..., picked], 3, axis=-1)
    if picked == [0, 1, 2] and shape[2] == 3:
        return np.ascontiguousarray(data, dtype=np.float32)
    return np.ascontiguousarray(data[..., picked], dtype=np.float32)


def _header_info(header: _Header) -> dict[str, Any]:
    spec = header.spec
    chosen = [spec.channelnames[c] for c in header.channels]
    return {
        "path": str(header.path),
        "format": header.format_name,
        "width": int(spec.width),
        "height": int(spec.height),
        "channels": list(spec.channelnames),
        "channels_read": chosen,
        "pixel_type": str(spec.format),
        "compression": spec.getattribute("compression"),
        "subimage": header.subimage,
        "subimages": [{"name": n, "channels": list(c)} for n, c in header.subimages],
        **_declared_or_problem(header),
    }


def _declared_or_problem(header: _Header) -> dict[str, Any]:
    """``declared_colorspace`` (a name, a chromaticities label, the problem, or None: nothing
    declared) and ``colour_source`` (as in :class:`Probe`; None: nothing declared)."""
    try:
        declared = _declared(header, header.spec.format.basetype in _INTEGER_TYPES)
    except ProbeError as error:
        return {"declared_colorspace": error.message, "colour_source": None}
    if declared is None:
        return {"declared_colorspace": None, "colour_source": None}
    if declared.chromaticities is not None:
        named = _named_match(declared.chromaticities, lambda name: name)
        declared = replace(declared, name=named)
    label = None if declared.source == "exr-default" else declared.label
    return {"declared_colorspace": label, "colour_source": declared.source}


def _one_line(message: str, limit: int = 300) -> str:
    text = " ".join(message.split()) or "unknown error"
    return text if len(text) <= limit else text[: limit - 3] + "..."


# --- projection ----------------------------------------------------------------------------------


def _probe_projection(requested: str, headers: Sequence[_Header]) -> str:
    """The resolved projection, with the image size checked against it."""
    if len(headers) > 1:
        _check_faces(headers)
        return "faces"
    h = headers[0]
    width, height = int(h.spec.width), int(h.spec.height)
    kind = _detect_projection(h) if requested == "auto" else requested
    if kind in proj.LAYOUTS and proj.layout_face_size(kind, width, height) is None:
        grid = proj.LAYOUTS[kind]
        raise ProbeError(
            h.path,
            f"a {width}x{height} image does not fit the {kind} layout, which needs "
            f"{grid.columns}S x {grid.rows}S pixels for a face size S",
        )
    if kind in DISC_PROJECTIONS and width != height:
        raise ProbeError(h.path, f"an {kind} probe must be square, got {width}x{height}")
    return kind


MIN_EQUIRECT = (8, 4)  # width, height: 45 degrees a texel; below it bakes are 100 %+ wrong
MIN_DISC = 8  # angular / mirror ball side, the same 45 degrees a texel
MIN_FACE = 2  # cube face side (any layout, or six files): 45 degrees a texel


def _check_minimum_size(kind: str, headers: Sequence[_Header]) -> None:
    """Refuse (bad input) a probe too small to describe any lighting: below 45 degrees a texel
    (``docs/decisions.md``); e.g. a 2x1 equirect baked with 124-164 % irradiance error."""
    h = headers[0]
    width, height = int(h.spec.width), int(h.spec.height)
    layout = "strip-v" if kind == "exr-cube" else kind
    if kind == "equirect":
        small = width < MIN_EQUIRECT[0] or height < MIN_EQUIRECT[1]
        need = f"{MIN_EQUIRECT[0]}x{MIN_EQUIRECT[1]}"
    elif kind in DISC_PROJECTIONS:
        small, need = width < MIN_DISC, f"{MIN_DISC}x{MIN_DISC}"
    else:
        face = width if kind == "faces" else None
        if layout in proj.LAYOUTS:
            face = proj.layout_face_size(layout, width, height)
        small, need = face is not None and face < MIN_FACE, f"faces of {MIN_FACE}x{MIN_FACE}"
    if small:
        raise ProbeError(
            h.path,
            f"a {width}x{height} {kind} probe is too small to bake: the minimum is {need}",
        )


def _detect_projection(header: _Header) -> str:
    """From the EXR ``envmap`` attribute (OIIO's ``textureformat``), else the aspect ratio."""
    texture = header.spec.getattribute("textureformat")
    if texture == "LatLong Environment":
        return "equirect"
    if texture == "CubeFace Environment":
        return "exr-cube"  # OpenEXR's vertical strip, faces mirrored relative to GL
    width, height = int(header.spec.width), int(header.spec.height)
    aspect = width / height
    for kind, expected in _AUTO_ASPECTS:
        if abs(aspect / expected - 1.0) <= _ASPECT_TOLERANCE:
            return kind
    if abs(aspect - 1.0) <= _ASPECT_TOLERANCE:
        raise ProbeError(
            header.path,
            f"a square {width}x{height} probe is an angular map or a mirror ball: "
            "pass --projection angular|mirrorball",
        )
    raise ProbeError(
        header.path,
        f"cannot detect the projection of a {width}x{height} image (aspect {aspect:.3f}); expected "
        "2:1 equirect, 4:3 cross-h, 3:4 cross-v, 6:1 strip-h or 1:6 strip-v: pass --projection",
    )


def _check_faces(headers: Sequence[_Header]) -> None:
    size = int(headers[0].spec.width)
    for h in headers:
        width, height = int(h.spec.width), int(h.spec.height)
        if width != height:
            raise ProbeError(h.path, f"cube face files must be square, got {width}x{height}")
        if width != size:
            raise ProbeError(
                h.path, f"face is {width}x{height} but {headers[0].path} is {size}x{size}"
            )


def _arrange(kind: str, stack: np.ndarray) -> np.ndarray:
    """Probe.pixels from the ``[files, H, W, 3]`` stack."""
    if kind == "faces":
        return stack
    if kind in proj.LAYOUTS:
        return proj.layout_to_faces(stack[0], kind)
    return stack[0]


# --- colour --------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=8)
def _ocio_config(name: str) -> OCIO.Config:
    try:
        return OCIO.Config.CreateFromFile(name)
    except (OCIO.Exception, OCIO.ExceptionMissingFile) as error:
        raise SettingsError(f"cannot load OCIO config {name!r}: {_one_line(str(error))}") from None


def _colorspace(config: OCIO.Config, name: str, what: str) -> str:
    """The config's canonical name for ``name`` (aliases allowed), else SettingsError."""
    space = config.getColorSpace(name)
    if space is None:
        names = [
            cs.getName() for cs in config.getColorSpaces() if not cs.getName().endswith("Display")
        ]
        raise SettingsError(
            f"unknown colour space {name!r} for {what}; the config has e.g. {', '.join(names[:8])}"
        )
    return str(space.getName())


@dataclass(frozen=True)
class _Colour:
    """Where a probe's colour comes from: a named OCIO space or a set of chromaticities.

    ``source``: as :attr:`Probe.colour_source`.  ``name``: the config's colour space (for a set
    of chromaticities, the named space it matches, if any).  ``chromaticities``: the eight values
    (rx ry gx gy bx by wx wy) converted by matrix, None for a named space.
    """

    source: str
    name: str | None
    chromaticities: tuple[float, ...] | None

    @property
    def label(self) -> str:
        """:attr:`Probe.source_colorspace`: the name, else the chromaticities themselves."""
        if self.name is not None:
            return self.name
        return _chromaticities_text(self.chromaticities or ())

    def same_as(self, other: _Colour) -> bool:
        """Whether two face files convert alike (sets equal up to float32 rounding)."""
        if self.chromaticities is None and other.chromaticities is None:
            return self.name == other.name
        if self.chromaticities is None or other.chromaticities is None:
            return False
        return bool(np.allclose(self.chromaticities, other.chromaticities, rtol=0, atol=_SAME_SET))


def _chromaticities_text(chroma: Sequence[float]) -> str:
    return f"chromaticities ({' '.join(f'{c:.6g}' for c in chroma)})"


def _declared(header: _Header, ldr: bool) -> _Colour | None:
    """What the file itself says about its colour (no config needed), None when nothing.

    In order: a Radiance ``PRIMARIES=`` header line (before OIIO's ``oiio:ColorSpace``, which its
    .hdr reader sets on every file); ``oiio:ColorSpace``; the EXR ``chromaticities`` attribute;
    for an EXR file without one, OpenEXR's default (Rec.709 primaries, D65 white).  Integer
    (LDR) files' chromaticities are not used: their values are not linear.
    """
    if header.format_name == "hdr":
        primaries = _radiance_primaries(header.path)
        if primaries is not None:
            return _checked(header.path, "PRIMARIES", primaries)
    declared = header.spec.getattribute("oiio:ColorSpace")
    if declared:
        return _Colour("oiio:ColorSpace", str(declared), None)
    if ldr:
        return None
    chroma = header.spec.getattribute("chromaticities")
    if chroma is not None:
        values = chroma if isinstance(chroma, tuple) else (chroma,)
        return _checked(header.path, "chromaticities", tuple(float(c) for c in values))
    if header.format_name == "openexr":
        return _Colour("exr-default", None, colour.REC709)
    return None


def _checked(path: Path, source: str, chroma: tuple[float, ...]) -> _Colour:
    """The set as a :class:`_Colour`, or a ProbeError saying why it cannot be used."""
    problem = colour.check_chromaticities(chroma)
    if problem:
        what = "PRIMARIES header" if source == "PRIMARIES" else "chromaticities attribute"
        raise ProbeError(
            path,
            f"{what} ({' '.join(f'{c:.6g}' for c in chroma)}) is unusable: {problem}; "
            "pass --input-colorspace",
        )
    return _Colour(source, None, chroma)


def _radiance_primaries(path: Path) -> tuple[float, ...] | None:
    """The values of the last ``PRIMARIES=`` line of a Radiance header (None: no such line).

    The header is ASCII lines after the ``#?RADIANCE`` magic up to the first empty line; OIIO
    does not expose this one.
    """
    with path.open("rb") as f:
        head = f.read(_RADIANCE_HEADER_MAX)
    found = None
    for line in head.split(b"\n")[1:]:
        if not line.strip():
            break
        if line.startswith(b"PRIMARIES="):
            found = line[len(b"PRIMARIES=") :].decode("ascii", "replace")
    if found is None:
        return None
    try:
        values = tuple(float(v) for v in found.split())
    except ValueError:
        values = ()
    if len(values) != 8:
        raise ProbeError(
            path,
            f"PRIMARIES header {found.strip()!r} is not 8 numbers (rx ry gx gy bx by wx wy); "
            "pass --input-colorspace",
        )
    return values


def _named_match(chroma: Sequence[float], resolve: Callable[[str], str | None]) -> str | None:
    """The name (``resolve``-d, e.g. by the config) of a known space within tolerance, or None."""
    for names, known in _NAMED_CHROMATICITIES:
        if np.allclose(chroma, known, rtol=0, atol=_NAMED_TOLERANCE):
            for name in names:
                resolved = resolve(name)
                if resolved is not None:
                    return resolved
    return None


def _config_name(config: OCIO.Config, name: str) -> str | None:
    space = config.getColorSpace(name)
    return None if space is None else str(space.getName())


def _file_colour(config: OCIO.Config, headers: Sequence[_Header], ldr: bool) -> _Colour:
    """The source colour of the files (face files must agree); see :func:`_declared`."""
    found = [_header_colour(config, h, ldr) for h in headers]
    for h, c in zip(headers, found, strict=True):
        if not c.same_as(found[0]):
            raise ProbeError(
                h.path, f"colour space {c.label} differs from {found[0].label} of {headers[0].path}"
            )
    return found[0]


def _header_colour(config: OCIO.Config, header: _Header, ldr: bool) -> _Colour:
    declared = _declared(header, ldr)
    if declared is None:
        return _Colour("assumed", SRGB_ENCODED if ldr else LINEAR_REC709, None)
    if declared.chromaticities is not None:
        named = _named_match(declared.chromaticities, lambda name: _config_name(config, name))
        return replace(declared, name=named)
    assert declared.name is not None
    space = _config_name(config, declared.name)
    if space is not None:
        return replace(declared, name=space)
    legacy = (_LEGACY_LDR if ldr else _LEGACY_FLOAT).get(declared.name.lower())
    if legacy is None:
        raise ProbeError(
            header.path,
            f"declares colour space {declared.name!r}, unknown to the OCIO config: "
            "pass --input-colorspace",
        )
    return replace(declared, name=legacy)


def _conversion(
    ocio_config: str, source: _Colour, working: str
) -> tuple[OCIO.CPUProcessor | None, np.ndarray | None]:
    """(CPU processor, or None for no conversion; the 3 x 3 matrix applied, None if not one)."""
    if source.chromaticities is not None:
        return _chromaticities_processor(ocio_config, source.chromaticities, working)
    assert source.name is not None
    if source.name == working:
        return None, np.eye(3)
    return _processor(ocio_config, source.name, working)


@functools.lru_cache(maxsize=16)
def _processor(
    ocio_config: str, source: str, target: str
) -> tuple[OCIO.CPUProcessor, np.ndarray | None]:
    """CPU processor without lossy optimisations (the default one uses a fast pow: 2e-5 off)."""
    processor = _ocio_config(ocio_config).getProcessor(source, target)
    return processor.getOptimizedCPUProcessor(OCIO.OPTIMIZATION_LOSSLESS), _matrix_of(processor)


@functools.lru_cache(maxsize=16)
def _chromaticities_processor(
    ocio_config: str, chroma: tuple[float, ...], working: str
) -> tuple[OCIO.CPUProcessor | None, np.ndarray | None]:
    """The file's chromaticities -> working space: an exact float64 matrix in OCIO.

    The matrix (:func:`satbake.source.colour.conversion_matrix`, Bradford to the target's white)
    goes to the working space when satbake knows its chromaticities; otherwise to the first known
    space the config has, followed by the config's own conversion from there.
    """
    config = _ocio_config(ocio_config)
    target, via = _matrix_target(config, ocio_config, working)
    matrix = colour.conversion_matrix(chroma, target)
    if via == working and np.abs(matrix - np.eye(3)).max() <= _IDENTITY_TOLERANCE:
        return None, np.eye(3)
    group = OCIO.GroupTransform()
    m44 = np.eye(4)
    m44[:3, :3] = matrix
    group.appendTransform(OCIO.MatrixTransform(matrix=[float(v) for v in m44.ravel()]))
    if via != working:
        group.appendTransform(OCIO.ColorSpaceTransform(src=via, dst=working))
    processor = config.getProcessor(group)
    return processor.getOptimizedCPUProcessor(OCIO.OPTIMIZATION_LOSSLESS), _matrix_of(processor)


def _matrix_target(
    config: OCIO.Config, ocio_config: str, working: str
) -> tuple[tuple[float, ...], str]:
    """(chromaticities, colour space) the chromaticities matrix converts to, for ``working``."""
    present = []
    for names, known in _NAMED_CHROMATICITIES:
        space = next(filter(None, (_config_name(config, n) for n in names)), None)
        if space == working:
            return known, working
        if space is not None:
            present.append((known, space))
    if not present:
        raise SettingsError(
            f"OCIO config {ocio_config!r} has no colour space of known primaries (e.g. "
            f"{LINEAR_REC709!r}, 'ACES2065-1') to convert a file's chromaticities to "
            f"{working!r}: pass --input-colorspace"
        )
    return present[0]


def _matrix_of(processor: OCIO.Processor) -> np.ndarray | None:
    """The processor's RGB transform as one float64 3 x 3 matrix, None if it is not linear."""
    optimised = processor.getOptimizedProcessor(OCIO.OPTIMIZATION_LOSSLESS)
    total = np.eye(4)
    for transform in optimised.createGroupTransform():
        if not isinstance(transform, OCIO.MatrixTransform) or any(transform.getOffset()):
            return None
        step: np.ndarray = np.array(transform.getMatrix(), dtype=np.float64).reshape(4, 4)
        if transform.getDirection() == OCIO.TRANSFORM_DIR_INVERSE:
            step = np.linalg.inv(step)
        total = step @ total
    if np.any(total[:3, 3]):  # alpha feeding RGB
        return None
    return total[:3, :3]


def _rows(matrix: np.ndarray) -> tuple[tuple[float, float, float], ...]:
    return tuple((float(r[0]), float(r[1]), float(r[2])) for r in matrix)


# --- values --------------------------------------------------------------------------------------


def _first_pixel(bad: np.ndarray) -> tuple[int, int, int]:
    """(file index, x, y) of the first flagged pixel of ``bad`` ``[files, H, W, 3]``."""
    index = int(np.argmax(bad.any(axis=-1).ravel()))
    height, width = bad.shape[1:3]
    return index // (height * width), index % width, (index // width) % height


def _check_finite(
    stack: np.ndarray, paths: Sequence[Path], sanitize: bool
) -> tuple[int, tuple[int, int] | None]:
    """(count, first (x, y)) of NaN/Inf values; ProbeError unless ``sanitize`` (then set to 0)."""
    bad = ~np.isfinite(stack)
    count = int(np.count_nonzero(bad))
    if not count:
        return 0, None
    f, x, y = _first_pixel(bad)
    if not sanitize:
        raise ProbeError(
            paths[f],
            f"{count} NaN/Inf channel value(s), the first at pixel (x={x}, y={y}); "
            "pass --sanitize to replace them with 0",
        )
    stack[bad] = 0.0
    return count, (x, y)


def _value_stats(values: np.ndarray, luma: Sequence[float]) -> dict[str, float]:
    """min / max / mean of the finite RGB ``values [..., 3]`` and their dynamic range."""
    if values.size == 0:
        return {"min": 0.0, "max": 0.0, "mean": 0.0, "dynamic_range": 0.0}
    lum = values @ np.asarray(luma, dtype=np.float64)
    positive = lum[lum > 0.0]
    dynamic_range = float(lum.max() / positive.min()) if positive.size else 0.0
    return {
        "min": float(values.min()),
        "max": float(values.max()),
        "mean": float(values.mean(dtype=np.float64)),
        "dynamic_range": dynamic_range,
    }


def _sha256(paths: Sequence[Path]) -> str:
    digest = hashlib.sha256()
    for p in paths:
        with p.open("rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()


# --- sampling and solid angles -------------------------------------------------------------------


def _bilinear(
    table: np.ndarray,
    base: np.ndarray | int,
    x: np.ndarray,
    y: np.ndarray,
    width: int,
    height: int,
    wrap_x: bool = False,
) -> np.ndarray:
    """Bilinear read, float64 ``[n, 3]``, of images stored row-major in ``table [texels, 3]``.

    ``base`` is the index of each image's first texel; (x, y) are continuous pixel coordinates
    (centres at +1/2).  x wraps (``wrap_x``) or clamps to the edge texels, y clamps.
    """
    x = x - 0.5
    y = y - 0.5
    x0f, y0f = np.floor(x), np.floor(y)
    fx, fy = x - x0f, y - y0f
    x0, y0 = x0f.astype(np.intp), y0f.astype(np.intp)
    if wrap_x:
        x0 %= width
        x1 = x0 + 1
        x1[x1 == width] = 0
    else:
        x1 = np.clip(x0 + 1, 0, width - 1)
        np.clip(x0, 0, width - 1, out=x0)
    y1 = np.clip(y0 + 1, 0, height - 1)
    np.clip(y0, 0, height - 1, out=y0)
    row0 = y0 * width + base
    row1 = y1 * width + base
    gx, gy = 1.0 - fx, 1.0 - fy
    out = np.take(table, row0 + x0, axis=0) * (gx * gy)[:, None]
    out += np.take(table, row0 + x1, axis=0) * (fx * gy)[:, None]
    out += np.take(table, row1 + x0, axis=0) * (gx * fy)[:, None]
    out += np.take(table, row1 + x1, axis=0) * (fx * fy)[:, None]
    return out


def pad_cube(faces: np.ndarray) -> np.ndarray:
    """Faces ``[6, S + 2, S + 2, 3]`` with a one-texel border read from the neighbouring faces.

    Each border texel takes the bilinear (clamped) value of the neighbour face at the border
    texel's own direction (its face plane extended), so interpolation crosses seams smoothly.
    The four corner texels, where only three faces meet, hold the mean of their three neighbours.
    """
    size = faces.shape[1]
    padded = np.zeros((6, size + 2, size + 2, 3), dtype=np.float32)
    padded[:, 1:-1, 1:-1] = faces
    border = np.ones((size + 2, size + 2), dtype=bool)
    border[1:-1, 1:-1] = False
    rows, cols = np.nonzero(border)
    face = np.repeat(np.arange(6), rows.size)
    dirs = proj.cube_to_dir(face, np.tile(cols, 6) - 0.5, np.tile(rows, 6) - 0.5, size)
    other, x, y = proj.dir_to_cube(dirs, size)
    values = _bilinear(faces.reshape(-1, 3), other * size * size, x, y, size, size)
    padded[face, np.tile(rows, 6), np.tile(cols, 6)] = values
    for r, c, dr, dc in ((0, 0, 1, 1), (0, -1, 1, -1), (-1, 0, -1, 1), (-1, -1, -1, -1)):
        # Three faces meet at a cube corner: like GL seamless filtering, use the mean of the three.
        padded[:, r, c] = (
            padded[:, r + dr, c] + padded[:, r, c + dc] + padded[:, r + dr, c + dc]
        ) / 3
    return padded


def _fill_outside_disc(image: np.ndarray) -> np.ndarray:
    """Copy of a disc map with every texel centred outside the disc set to a texel inside it.

    The replacement is the texel nearest the point at radius 1 - 1.5 / S on the same ray, which
    lies inside the disc; bilinear lookups near the rim then interpolate only in-disc data.
    """
    size = image.shape[0]
    centre = (np.arange(size) + 0.5) * 2.0 / size - 1.0
    u, v = np.meshgrid(centre, centre, indexing="xy")
    r = np.hypot(u, v)
    outside = r > 1.0
    scale = (1.0 - 1.5 / size) / r[outside]
    cols = np.clip(np.floor((u[outside] * scale + 1.0) * 0.5 * size), 0, size - 1).astype(np.intp)
    rows = np.clip(np.floor((v[outside] * scale + 1.0) * 0.5 * size), 0, size - 1).astype(np.intp)
    filled = image.copy()
    filled[outside] = image[rows, cols]
    return filled


def _solid_angles(projection: str, shape: tuple[int, ...]) -> np.ndarray:
    """Solid angle (sr) of each texel of one image of ``Probe.pixels``, ``[H, W]`` float64."""
    if projection == "equirect":
        height, width = shape[:2]
        cos_edges = np.cos(np.pi * np.arange(height + 1) / height)
        rows = (cos_edges[:-1] - cos_edges[1:]) * (2.0 * np.pi / width)
        return np.broadcast_to(rows[:, None], (height, width))
    if projection in CUBE_PROJECTIONS:
        return proj.cube_texel_solid_angles(shape[1])
    if projection == "angular":
        return _disc_solid_angles(shape[0], lambda r2: np.pi**2 * np.sinc(np.sqrt(r2)))
    return _disc_solid_angles(shape[0], lambda r2: np.full_like(r2, 4.0))


def _disc_solid_angles(size: int, density: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """Per-texel integral of ``density`` (sr per unit disc area, a function of r^2) over the disc.

    Texels wholly inside: 4 x 4 Gauss-Legendre; texels the rim cuts: a 32 x 32 midpoint grid of
    the density times the in-disc indicator; texels wholly outside: 0.
    """
    half = 1.0 / size  # half a texel in disc units
    centre = (np.arange(size) + 0.5) * 2.0 * half - 1.0
    near = np.maximum(np.abs(centre) - half, 0.0) ** 2
    far = (np.abs(centre) + half) ** 2
    inside = far[:, None] + far[None, :] <= 1.0
    cut = (near[:, None] + near[None, :] < 1.0) & ~inside

    weights = np.zeros((size, size))
    nodes, node_weights = np.polynomial.legendre.leggauss(4)
    for a, wa in zip(nodes, node_weights, strict=True):
        for b, wb in zip(nodes, node_weights, strict=True):
            r2 = (centre[:, None] + a * half) ** 2 + (centre[None, :] + b * half) ** 2
            weights += (wa * wb * half * half) * density(r2)
    weights[~inside] = 0.0

    offsets = ((np.arange(32) + 0.5) / 32.0 * 2.0 - 1.0) * half
    cell = (2.0 * half / 32.0) ** 2
    rows, cols = np.nonzero(cut)
    for start in range(0, rows.size, 4096):
        r, c = rows[start : start + 4096], cols[start : start + 4096]
        u = centre[c][:, None, None] + offsets[None, None, :]
        v = centre[r][:, None, None] + offsets[None, :, None]
        r2 = u * u + v * v
        in_disc = np.where(r2 < 1.0, density(np.minimum(r2, 1.0)), 0.0)
        weights[r, c] = in_disc.sum(axis=(1, 2)) * cell
    return weights
