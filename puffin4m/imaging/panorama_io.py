"""Image I/O edge of puffin4m: find, validate, decode and write images (docs/architecture.md).

Every file read or written by the tool goes through this module, so the rest of the code only
sees numpy arrays:

- Panoramas are read with OpenImageIO, so any format it reads works (8/16-bit and float).
  `read_panorama` returns (H, W, 3) uint8 sRGB plus an optional validity mask: 8-bit data as
  stored, 16-bit data rounded as x / 257, float (linear) data tone-mapped by `tonemap_to_srgb8`
  (by default at the file's own exposure, highlights rolled off: see `ToneMap`).
- Header checks (`probe`) reject bad files before any pixel is decoded: missing, empty, not an
  image, not 2:1, too small, too many pixels (a decompression-bomb guard), odd channel layouts.
- Decode errors are never ignored: OIIO's JPEG reader returns a grey-filled image for a truncated
  file and only flags the error, so the reader's error state is checked after every read.
- Alpha is straight (unassociated) on both sides: colour values are used as stored in the file,
  and arrays given to `write_image` are written as they are, never (un)premultiplied.
- Crops and maps that end up inside shards are encoded in memory with OpenCV (`encode_jpeg`,
  `encode_png`), which is faster than a file round trip.
"""

from __future__ import annotations

import errno
import functools
import math
import os
import resource
import stat
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import OpenImageIO as oiio

from puffin4m.engine import storage
from puffin4m.engine.atomic import atomic_path
from puffin4m.engine.config import PanoramaLimits, ToneMap
from puffin4m.geometry.camera import equirect_row_latitude

# Extensions `find_panoramas` picks up (lower case). Formats this OIIO build lacks (e.g. HEIC)
# are still listed so they fail with a recorded reason instead of being skipped silently.
_IMAGE_EXTENSIONS = frozenset(
    {
        ".jpg",
        ".jpeg",
        ".jpe",
        ".png",
        ".tif",
        ".tiff",
        ".exr",
        ".hdr",
        ".rgbe",
        ".webp",
        ".jxl",
        ".jp2",
        ".j2k",
        ".heic",
        ".heif",
        ".avif",
        ".bmp",
        ".tga",
        ".dpx",
        ".psd",
        ".pfm",
        ".ppm",
    }
)
_MASK_SUFFIX = ".mask.png"

_FLOAT_TYPES = (oiio.HALF, oiio.FLOAT, oiio.DOUBLE)
# Accepted channel layouts: channel count -> index OIIO must report as alpha (-1: none).
_ALPHA_INDEX = {1: -1, 2: 1, 3: -1, 4: 3}
_OIIO_TYPES = {
    np.dtype(np.uint8): "uint8",
    np.dtype(np.uint16): "uint16",
    np.dtype(np.float16): "half",
    np.dtype(np.float32): "float",
}
_QUALITY_FORMATS = ("jpeg", "webp")  # OIIO formats whose "Compression" takes "<format>:<quality>"

_LUMA = np.array([0.2126, 0.7152, 0.0722], np.float32)  # Rec. 709 / sRGB primaries
_LOG_EPS = 1e-6  # Reinhard's delta: keeps log() finite on black pixels
_BLOCK_PIXELS = 1 << 20  # tone-map in row blocks so float temporaries stay around 12 MB
_HISTOGRAM_LOW, _HISTOGRAM_STEPS = 2.0**-40, 32  # exposure histogram: from 2^-40, 1/32 stop
_HISTOGRAM_BINS = 64 * _HISTOGRAM_STEPS  # up to 2^24; values beyond land in the last bin


def _knee(rgb: np.ndarray, white: float, knee: float) -> np.ndarray:
    k = np.float32(knee)
    t = np.maximum(rgb - k, 0.0) / (1 - k)
    t_white = (max(white, 1.0) - knee) / (1.0 - knee)
    shoulder = k + (1 - k) * t * (1 + t * np.float32(1.0 / t_white**2)) / (1 + t)
    return np.where(rgb <= k, rgb, shoulder)


def _reinhard(rgb: np.ndarray, white: float, knee: float) -> np.ndarray:
    lum = rgb @ _LUMA
    inv_white2 = np.float32(1.0 / white**2 if white > 0 else 0.0)
    display = lum * (1 + lum * inv_white2) / (1 + lum)
    return rgb * np.divide(display, lum, out=np.zeros_like(lum), where=lum > 0)[..., None]


def _aces(rgb: np.ndarray, white: float, knee: float) -> np.ndarray:
    return rgb * (2.51 * rgb + 0.03) / (rgb * (2.43 * rgb + 0.59) + 0.14)


TONE_CURVES = {  # curve name -> f(exposed rgb, white, knee)
    "knee": _knee,
    "reinhard": _reinhard,
    "aces": _aces,
    "clip": lambda rgb, white, knee: rgb,
}


class PanoramaError(Exception):
    """A file that cannot be used as a panorama; str() is "<path>: <reason>"."""

    def __init__(self, path: str | os.PathLike, reason: str):
        super().__init__(str(path), reason)  # both in args, so the error pickles across processes
        self.path = str(path)
        self.reason = reason

    def __str__(self) -> str:
        return f"{self.path}: {self.reason}"


@dataclass(frozen=True)
class PanoramaInfo:
    """Header facts about a panorama file, as OIIO reports them."""

    path: str
    width: int  # the display window: the whole sphere
    height: int
    channels: int
    format: str  # OIIO format name: "jpeg", "png", "openexr", "hdr", "tiff", "webp", ...
    bit_depth: int  # bits per stored sample: 8, 16 (also half), 32 (also float), 64 (double)
    is_float: bool
    has_alpha: bool
    # the stored pixels (x, y, width, height) within the display window, when they are not all
    # of it (OpenEXR data windows, TIFF offsets); the rest of the sphere is missing
    data_window: tuple[int, int, int, int] | None = None


@dataclass
class Panorama:
    """A decoded panorama: what every later stage samples from."""

    rgb: np.ndarray  # (H, W, 3) uint8 sRGB, C-contiguous
    valid: np.ndarray | None  # (H, W) bool, False where pixels are missing; None: all valid
    info: PanoramaInfo


def find_panoramas(directory: str | os.PathLike) -> list[str | Path]:
    """All image files under directory (recursive, sorted), leaving out `*.mask.png` masks."""
    files, _ = find_entries(directory)
    return files


def find_entries(
    directory: str | os.PathLike,
) -> tuple[list[str | Path], list[tuple[Path, str]]]:
    """(image files, [(entry, why it is not one)]) under directory, recursive and sorted: every
    entry named like an image that is not a regular file (a dangling or looping symbolic link,
    a FIFO, socket or device, a directory) is listed with its reason, never skipped silently.
    Under a URL on an object store, every object named like an image (as URLs)."""
    if storage.is_url(directory):
        urls = storage.list_files(str(directory))
        return [u for u in urls if _named_like_image(u) and not _is_mask(u)], []
    root = storage.local_path(directory)
    if not root.is_dir():
        raise NotADirectoryError(f"{root}: not a directory")
    files: list[str | Path] = []
    others = []
    for path in sorted(root.rglob("*")):
        if not _named_like_image(path) or _is_mask(path):
            continue
        problem = _entry_problem(path)
        if problem is None:
            files.append(path)
        else:
            others.append((path, problem))
    return files, others


def _entry_problem(path: Path) -> str | None:
    """Why a directory entry is not a regular file, None when it is one."""
    try:
        mode = path.stat().st_mode
    except OSError as error:
        if error.errno == errno.ELOOP:
            return "symbolic link loop"
        if path.is_symlink():
            return f"dangling symbolic link to {os.readlink(path)}"
        return f"cannot read ({error.strerror})"
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISDIR(mode):
        return "a directory, not an image file"
    kind = {
        stat.S_IFIFO: "a FIFO",
        stat.S_IFSOCK: "a socket",
        stat.S_IFCHR: "a device",
        stat.S_IFBLK: "a device",
    }.get(stat.S_IFMT(mode), "a special file")
    return f"not a regular file ({kind})"


def _named_like_image(path: str | Path) -> bool:
    return os.path.splitext(storage.base_name(path))[1].lower() in _IMAGE_EXTENSIONS


def mask_path_for(path: str | os.PathLike) -> str | Path:
    """Where the optional validity mask of a panorama lives: "<stem>.mask.png" beside it."""
    stem = os.path.splitext(storage.base_name(path))[0]
    return storage.sibling(path, stem + _MASK_SUFFIX)


def _is_mask(path: str | Path) -> bool:
    """Whether path is a validity mask (named as mask_path_for names them), not a panorama."""
    return storage.base_name(path).lower().endswith(_MASK_SUFFIX)


def probe(path: str | os.PathLike, limits: PanoramaLimits = PanoramaLimits()) -> PanoramaInfo:
    """Read and validate the header only; raises PanoramaError saying what is wrong."""
    path = storage.location(path)
    with _open(path) as inp:
        return _checked_info(path, inp, limits)


def read_panorama(
    path: str | os.PathLike,
    limits: PanoramaLimits = PanoramaLimits(),
    tonemap: ToneMap = ToneMap(),
) -> Panorama:
    """Validate, then decode once into uint8 sRGB plus the validity from alpha and/or mask file
    and/or the data window (pixels outside it are missing).

    Integer data is converted to uint8 by OIIO while decoding (16-bit: round(x / 257), checked
    exactly by the tests) and float data is read at its stored precision (half stays half), so
    the full-size buffers are the decoded pixels and the uint8 result, which for 8-bit RGB is
    the same array; tone mapping works in row blocks. Running out of memory is this panorama's
    failure (PanoramaError "out of memory decoding WxH"), not the run's.
    """
    path = storage.location(path)
    with _open(path) as inp:
        info = _checked_info(path, inp, limits)
        needed, available = _decode_bytes(info), memory_available()
        if needed > available:
            raise PanoramaError(
                path,
                f"out of memory decoding {info.width}x{info.height} (needs about "
                f"{needed >> 20} MiB, {available >> 20} MiB available)",
            )
        try:
            return _decoded(path, inp, info, tonemap)
        except MemoryError:
            raise PanoramaError(
                path, f"out of memory decoding {info.width}x{info.height}"
            ) from None


def _decode_bytes(info: PanoramaInfo) -> int:
    """Bytes a decode holds at once: the stored samples, the uint8 RGB result and the validity
    mask (a decoder that cannot allocate may abort the process instead of raising)."""
    pixels = info.width * info.height
    return pixels * (info.channels * info.bit_depth // 8 + 3 + 1)


def memory_available() -> int:
    """Bytes this process can still allocate: the least of the free memory, the address-space
    limit left (RLIMIT_AS) and the cgroup's limit left."""
    limits = []
    try:
        meminfo = Path("/proc/meminfo").read_text()
        kb = next(
            line.split()[1] for line in meminfo.splitlines() if line.startswith("MemAvailable")
        )
        limits.append(int(kb) << 10)
    except (OSError, StopIteration):
        pass
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft != resource.RLIM_INFINITY:
        try:
            status = Path("/proc/self/status").read_text()
            size = next(
                line.split()[1] for line in status.splitlines() if line.startswith("VmSize")
            )
            limits.append(soft - (int(size) << 10))
        except (OSError, StopIteration):
            pass
    try:
        cgroup = Path("/sys/fs/cgroup")
        maximum = (cgroup / "memory.max").read_text().strip()
        if maximum != "max":
            limits.append(int(maximum) - int((cgroup / "memory.current").read_text()))
    except (OSError, ValueError):
        pass
    return max(0, min(limits)) if limits else 1 << 62


def _decoded(
    path: str | Path, inp: oiio.ImageInput, info: PanoramaInfo, tonemap: ToneMap
) -> Panorama:
    """The panorama of an open, checked file (read_panorama's work)."""
    valid = _read_mask(path, info)  # before the big decode: a bad mask fails fast
    pixel_type = ("half" if info.bit_depth == 16 else "float") if info.is_float else "uint8"
    pixels = _decode(inp, path, info.channels, pixel_type)
    if info.data_window is not None:
        pixels, stored = _in_display_window(pixels, info)
        valid = stored if valid is None else valid & stored
    if info.has_alpha:
        opaque = pixels[..., -1] >= (0.5 if info.is_float else 128)  # alpha >= 0.5
        valid = opaque if valid is None else valid & opaque
    colour = pixels[..., : 1 if info.channels <= 2 else 3]
    if colour.shape[2] == 1:
        colour = np.broadcast_to(colour, (info.height, info.width, 3))
    if info.is_float:
        rgb = tonemap_to_srgb8(colour, tonemap, valid)
    else:
        rgb = np.ascontiguousarray(colour)
    return Panorama(rgb=rgb, valid=valid, info=info)


def read_linear(path: str | os.PathLike, limits: PanoramaLimits = PanoramaLimits()) -> np.ndarray:
    """The colour of a float panorama as stored, (H, W, 3) float32 linear, before tone mapping
    (its data window placed in the display window, zeros elsewhere)."""
    path = storage.location(path)
    with _open(path) as inp:
        info = _checked_info(path, inp, limits)
        if not info.is_float:
            raise PanoramaError(path, f"not a float image ({info.format}, {info.bit_depth}-bit)")
        pixels = _decode(inp, path, info.channels, "float")
    if info.data_window is not None:
        pixels, _ = _in_display_window(pixels, info)
    colour = pixels[..., : 1 if info.channels <= 2 else 3]
    return np.ascontiguousarray(np.broadcast_to(colour, (info.height, info.width, 3)))


@contextmanager
def _open(path: str | Path) -> Iterator[oiio.ImageInput]:
    """An open OIIO reader for path (colour as stored, not premultiplied), closed afterwards;
    a file on an object store is read from a local temporary copy."""
    if storage.is_url(path):
        if not storage.exists(path):
            raise PanoramaError(path, "no such file")
    elif not Path(path).is_file():
        raise PanoramaError(
            path, "no such file" if not Path(path).exists() else "not a regular file"
        )
    if storage.size(path) == 0:
        raise PanoramaError(path, "empty file")
    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)
    with storage.local_copy(path) as local:
        named = lambda text: text.replace(str(local), str(path))  # errors name the file given
        inp = oiio.ImageInput.open(str(local), config)
        if inp is None:
            error = named(_one_line(oiio.geterror()))
            raise PanoramaError(path, f"not a readable image ({error})")
        try:
            yield inp
        except PanoramaError as error:
            raise PanoramaError(error.path, named(error.reason)) from None
        finally:
            inp.close()


def _checked_info(path: str | Path, inp: oiio.ImageInput, limits: PanoramaLimits) -> PanoramaInfo:
    """PanoramaInfo from the open file's header, or PanoramaError if it breaks the limits."""
    spec = inp.spec()
    data = (spec.x - spec.full_x, spec.y - spec.full_y, spec.width, spec.height)
    display = (spec.full_width, spec.full_height)
    info = PanoramaInfo(
        path=str(path),
        width=display[0],
        height=display[1],
        channels=spec.nchannels,
        format=inp.format_name(),
        bit_depth=spec.format.size() * 8,
        is_float=spec.format.basetype in _FLOAT_TYPES,
        has_alpha=spec.alpha_channel >= 0,
        data_window=None if data == (0, 0, *display) else data,
    )
    problem = (
        _size_problem(info, limits) or _data_window_problem(info, limits) or _channel_problem(spec)
    )
    if problem:
        raise PanoramaError(path, problem)
    return info


def _size_problem(info: PanoramaInfo, limits: PanoramaLimits) -> str | None:
    """Why the panorama's size is unusable, or None."""
    w, h = info.width, info.height
    if w * h > limits.max_pixels:
        return f"{w}x{h} = {w * h} pixels exceeds the limit of {limits.max_pixels}"
    if abs(w - 2 * h) > limits.aspect_slack:
        return f"{w}x{h} is not a 2:1 equirectangular panorama (|W - 2H| > {limits.aspect_slack})"
    if h < limits.min_height:
        return f"height {h} is below the minimum of {limits.min_height}"
    return None


def _data_window_problem(info: PanoramaInfo, limits: PanoramaLimits) -> str | None:
    """Why the stored pixels cannot be placed on the display window's sphere, or None."""
    if info.data_window is None:
        return None
    x, y, w, h = info.data_window
    if w * h > limits.max_pixels:
        return f"data window {w}x{h} = {w * h} pixels exceeds the limit of {limits.max_pixels}"
    if x >= info.width or y >= info.height or x + w <= 0 or y + h <= 0:
        return (
            f"data window {w}x{h} at ({x}, {y}) lies outside the {info.width}x{info.height} "
            "display window: no pixel of the sphere is stored"
        )
    return None


def _in_display_window(pixels: np.ndarray, info: PanoramaInfo) -> tuple[np.ndarray, np.ndarray]:
    """The stored pixels placed in the display window (zeros elsewhere; pixels outside it are
    dropped), and where the sphere is stored, (H, W) bool."""
    x, y, w, h = info.data_window
    canvas = np.zeros((info.height, info.width, pixels.shape[2]), pixels.dtype)
    stored = np.zeros((info.height, info.width), bool)
    top, left = max(y, 0), max(x, 0)
    bottom, right = min(y + h, info.height), min(x + w, info.width)
    canvas[top:bottom, left:right] = pixels[top - y : bottom - y, left - x : right - x]
    stored[top:bottom, left:right] = True
    return canvas, stored


def _channel_problem(spec: oiio.ImageSpec) -> str | None:
    """Why the channel layout is unusable (only Y, YA, RGB, RGBA are), or None."""
    if _ALPHA_INDEX.get(spec.nchannels) == spec.alpha_channel:
        return None
    return f"unsupported channels {','.join(spec.channelnames)}; expected Y, YA, RGB or RGBA"


def _decode(inp: oiio.ImageInput, path: str | Path, nchannels: int, pixel_type: str) -> np.ndarray:
    """The first nchannels of subimage 0 as (H, W, C) pixel_type; raises on any reader error."""
    pixels = inp.read_image(0, 0, 0, nchannels, pixel_type)
    error = inp.geterror()  # set (with pixels still returned) e.g. for a truncated JPEG
    if pixels is None or error:
        raise PanoramaError(path, f"cannot decode ({_one_line(error)})")
    return pixels


def _one_line(oiio_error: str) -> str:
    """OIIO's (possibly multi-line) error text as one line, for failure records."""
    return "; ".join(line for line in oiio_error.splitlines() if line.strip()) or "no details"


def _read_mask(path: str | Path, info: PanoramaInfo) -> np.ndarray | None:
    """(H, W) bool from the mask file's first channel (nonzero = valid), None without a mask."""
    mask = mask_path_for(path)
    if not storage.exists(mask):
        return None
    try:
        with _open(mask) as inp:
            spec = inp.spec()
            if (spec.width, spec.height) != (info.width, info.height):
                raise PanoramaError(
                    mask, f"is {spec.width}x{spec.height}, expected {info.width}x{info.height}"
                )
            return _decode(inp, mask, 1, "unknown")[..., 0] != 0  # "unknown": as stored
    except PanoramaError as err:
        raise PanoramaError(path, f"mask {err}") from err


def tonemap_to_srgb8(
    linear_rgb: np.ndarray, tonemap: ToneMap = ToneMap(), valid: np.ndarray | None = None
) -> np.ndarray:
    """(H, W, 3) linear float RGB -> uint8 sRGB with the ToneMap (see its docstring).

    NaN, infinite and negative values count as black; the exposure is judged on the `valid`
    pixels only ((H, W) bool; None: all). Works in row blocks (two passes: the exposure
    statistics, then the mapping), so memory beyond the output stays small.
    """
    if linear_rgb.ndim != 3 or linear_rgb.shape[2] != 3 or linear_rgb.dtype.kind != "f":
        raise ValueError(f"expected (H, W, 3) float RGB, got {linear_rgb.shape} {linear_rgb.dtype}")
    height, width = linear_rgb.shape[:2]
    stats = exposure_statistics(linear_rgb, tonemap.max_clipped, valid)
    scale = exposure_scale(stats, tonemap)
    white = stats.peak * scale if tonemap.white is None else tonemap.white
    curve = functools.partial(TONE_CURVES[tonemap.curve], white=white, knee=tonemap.knee)
    out = np.empty((height, width, 3), np.uint8)
    for rows in _row_blocks(height, width):
        rgb = _light(linear_rgb[rows])
        rgb *= np.float32(scale)
        out[rows] = _srgb8(curve(rgb))
    return out


@dataclass(frozen=True)
class ExposureStatistics:
    """What the exposure rules read from a linear image (see ToneMap)."""

    log_average: float  # Reinhard's log-average luminance (eq. 1), over pixels
    peak: float  # the maximum luminance
    quantile: float  # the brightest channel's quantile at 1 - max_clipped, over the sphere


def exposure_statistics(
    linear_rgb: np.ndarray, max_clipped: float, valid: np.ndarray | None = None
) -> ExposureStatistics:
    """One pass over an equirectangular linear image in row blocks, over its `valid` pixels
    (None or none valid: all). The quantile comes from a cos-latitude-weighted histogram of
    log2 values in 1/32-stop bins (within 2.2%)."""
    height, width = linear_rgb.shape[:2]
    if valid is not None and not valid.any():
        valid = None
    weights = np.cos(equirect_row_latitude(np.arange(height), height))
    counts = np.zeros(_HISTOGRAM_BINS + 1)
    log_sum, peak, pixels = 0.0, 0.0, 0
    for rows in _row_blocks(height, width):
        rgb = _light(linear_rgb[rows])
        row_weights = np.broadcast_to(weights[rows, None], rgb.shape[:2])
        if valid is not None:  # the valid pixels of the block, (n, 3) and (n,)
            rgb, row_weights = rgb[valid[rows]], row_weights[valid[rows]]
        if rgb.size == 0:
            continue
        lum = rgb @ _LUMA
        log_sum += float(np.log(lum + _LOG_EPS).sum(dtype=np.float64))
        pixels += lum.size
        peak = max(peak, float(lum.max()))
        brightest = rgb.max(axis=-1)
        bins = np.floor(
            (np.log2(np.maximum(brightest, _HISTOGRAM_LOW)) - np.log2(_HISTOGRAM_LOW))
            * _HISTOGRAM_STEPS
        ).astype(np.int64)
        counts += np.bincount(
            np.clip(bins, 0, _HISTOGRAM_BINS).ravel(), row_weights.ravel(), _HISTOGRAM_BINS + 1
        )
    cumulative = np.cumsum(counts) / counts.sum()
    upper = int(np.searchsorted(cumulative, 1.0 - max_clipped)) + 1  # the bin's upper edge
    quantile = _HISTOGRAM_LOW * 2.0 ** (upper / _HISTOGRAM_STEPS)
    return ExposureStatistics(math.exp(log_sum / pixels), peak, float(quantile))


def exposure_scale(stats: ExposureStatistics, tonemap: ToneMap) -> float:
    """The scale applied to the linear values before the tone curve (see ToneMap)."""
    if not isinstance(tonemap.exposure, str):
        return float(tonemap.exposure)
    if tonemap.exposure == "key":
        return tonemap.key / stats.log_average
    dark = 2.0**-tonemap.dark_stops
    if stats.quantile > 1.0:
        return 1.0 / stats.quantile
    return dark / stats.quantile if stats.quantile < dark else 1.0


def _row_blocks(height: int, width: int) -> Iterator[slice]:
    """Row slices covering an image in blocks of about _BLOCK_PIXELS pixels."""
    rows = max(1, _BLOCK_PIXELS // width)
    return (slice(y, y + rows) for y in range(0, height, rows))


def _light(block: np.ndarray) -> np.ndarray:
    """float32 copy of a block of linear values with NaN, infinities and negatives set to 0."""
    block = np.nan_to_num(block.astype(np.float32), copy=False, nan=0.0, posinf=0.0, neginf=0.0)
    return np.maximum(block, 0.0, out=block)


def _srgb8(linear: np.ndarray) -> np.ndarray:
    """sRGB OETF (IEC 61966-2-1) of linear values clipped to [0, 1], rounded to uint8."""
    v = np.clip(linear, 0.0, 1.0)
    v = np.where(v <= 0.0031308, 12.92 * v, 1.055 * np.power(v, 1 / 2.4) - 0.055)
    return np.rint(v * 255).astype(np.uint8)


def write_image(path: str | os.PathLike, array: np.ndarray, quality: int = 95) -> None:
    """Write an (H, W[, C]) uint8/uint16/float16/float32 array, C in 1, 3, 4 (RGB(A)), with OIIO.

    The format comes from the extension; quality applies to JPEG and WebP. The file appears
    atomically (a temporary file in the same directory, then os.replace), so a crash never
    leaves a half-written image that a resumed run would take as done.
    """
    path = Path(path)
    pixels = _as_hwc(array, _OIIO_TYPES, (1, 3, 4), str(path))
    out = oiio.ImageOutput.create(str(path))
    if out is None:
        raise ValueError(f"{path}: cannot write this format ({oiio.geterror()})")
    height, width, channels = pixels.shape
    spec = oiio.ImageSpec(width, height, channels, _OIIO_TYPES[pixels.dtype])
    if channels == 1:
        spec.channelnames = ("Y",)
    spec.attribute("oiio:UnassociatedAlpha", 1)  # write alpha images as given
    spec.attribute("DateTime", "")  # no write-time date: the same pixels give the same bytes
    if out.format_name() in _QUALITY_FORMATS:
        spec.attribute("Compression", f"{out.format_name()}:{quality}")
    with atomic_path(path) as tmp:
        written = out.open(str(tmp), spec) and out.write_image(pixels)
        error = out.geterror()
        if not (out.close() and written):
            raise OSError(f"{path}: cannot write image ({error or out.geterror()})")


def encode_jpeg(rgb: np.ndarray, quality: int = 95) -> bytes:
    """JPEG bytes of an (H, W, 3) uint8 RGB array (OpenCV: fast, no file)."""
    rgb = _as_hwc(rgb, (np.uint8,), (3,), "encode_jpeg")
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    return _imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])


def encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of an (H, W[, C]) uint8/uint16 array, C in 1 (grey), 3 (RGB), 4 (RGBA)."""
    image = _as_hwc(image, (np.uint8, np.uint16), (1, 3, 4), "encode_png")
    to_bgr = {3: cv2.COLOR_RGB2BGR, 4: cv2.COLOR_RGBA2BGRA}.get(image.shape[2])
    return _imencode(".png", image if to_bgr is None else cv2.cvtColor(image, to_bgr))


def _imencode(ext: str, image: np.ndarray, params: list[int] | None = None) -> bytes:
    """cv2.imencode as bytes, raising instead of returning a failure flag."""
    ok, buffer = cv2.imencode(ext, image, params or [])
    if not ok:
        raise ValueError(f"OpenCV could not encode a {image.shape} {image.dtype} array as {ext}")
    return buffer.tobytes()


def _as_hwc(
    array: np.ndarray, dtypes: Iterable[type | np.dtype], channels: tuple[int, ...], where: str
) -> np.ndarray:
    """array as a C-contiguous (H, W, C) array (copied only if needed), or ValueError.

    Always 3-D: OIIO 3.2's write_image crashes (segfault) on a 2-D uint16 array.
    """
    a = np.asarray(array)
    if a.ndim == 2:
        a = a[..., None]
    if a.ndim != 3 or a.shape[2] not in channels or a.dtype not in [np.dtype(t) for t in dtypes]:
        allowed = ", ".join(np.dtype(t).name for t in dtypes)
        raise ValueError(
            f"{where}: expected an (H, W) or (H, W, C) array with C in {channels} and dtype in "
            f"({allowed}), got shape {a.shape} dtype {a.dtype}"
        )
    return np.ascontiguousarray(a)
