"""Bench panoramas: a real 4096x2048 photo and an 8192x4096 version of it, made once and cached.

The real photo comes from /work/shared/panoramas when that folder exists. The 8192 version is
the photo upscaled with cv2.INTER_CUBIC and stored as a quality-95 JPEG in bench/.cache, so every
run decodes the same file. Without the shared folder, puffin4m.imaging.synth.room(width) is rendered
once per width instead (slower to create, same role).
"""

from __future__ import annotations

from pathlib import Path

import cv2

from puffin4m.imaging.panorama_io import probe, read_panorama, write_image

from .common import CACHE_DIR

SHARED_PHOTO = Path("/work/shared/panoramas/aframe_louvre_outdoor_night.jpg")
JPEG_QUALITY = 95


def bench_panorama(width: int) -> Path:
    """Path of the bench panorama `width` pixels wide (4096 or 8192), creating it if needed."""
    if SHARED_PHOTO.is_file():
        return _photo(width)
    return _synthetic(width)


def _photo(width: int) -> Path:
    """The shared photo at its own width, or cached upscaled to `width` (cubic)."""
    if probe(SHARED_PHOTO).width == width:
        return SHARED_PHOTO
    path = CACHE_DIR / f"{SHARED_PHOTO.stem}_{width}.jpg"
    if not path.is_file():
        source = read_panorama(SHARED_PHOTO).rgb
        _write(path, cv2.resize(source, (width, width // 2), interpolation=cv2.INTER_CUBIC))
    return path


def _synthetic(width: int) -> Path:
    """puffin4m.imaging.synth.room(width), 8-bit sRGB, cached."""
    from puffin4m.imaging import synth

    path = CACHE_DIR / f"synth_room_{width}.jpg"
    if not path.is_file():
        _write(path, synth.to_srgb8(synth.room(width)))
    return path


def _write(path: Path, rgb) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_image(path, rgb, quality=JPEG_QUALITY)
