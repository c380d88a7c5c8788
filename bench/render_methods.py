"""The crop renderers the render bench compares, all behind one end-to-end pipeline.

`crop_panorama(path, cameras, method)` is what a render worker does with one panorama file:
decode it, turn it into views with `method(image, cameras)`, JPEG-encode every view and build
its label row. Only the method differs between the compared renderers:

- "ours": puffin4m.imaging.renderer.render_views (latitude-compensated pyramid, per-pixel level).
- "py360convert": py360convert.e2p per view, bilinear (no anti-aliasing).
- "geocalib": GeoCalib's dataset-script approach: per view, the whole panorama is INTER_AREA
  resized so that one panorama pixel matches one crop pixel at the view centre, then one
  bilinear remap.
- "floor": one bilinear remap per view at full resolution, no anti-aliasing: the least work
  any renderer must do.
- "decode": no views at all (decode only), the fixed cost per panorama shared by every method.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator

import cv2
import numpy as np
import py360convert
from py360convert.utils import EquirecSampler

from puffin4m.engine.config import RenderConfig
from puffin4m.geometry.camera import Camera
from puffin4m.imaging.panorama_io import encode_jpeg, read_panorama
from puffin4m.imaging.renderer import render_views
from puffin4m.stages.render import label_row, panorama_image

VIEWS = 16
CROP_SIZE = 512
SEED = 0
PANO_ID = "0123456789abcdef"  # for the label rows
CHUNK_ID = "bench"
VOCABULARY = "paper"
JPEG_QUALITY = 95

Method = Callable[[np.ndarray, list[Camera]], Iterator[np.ndarray]]


def bench_cameras(count: int = VIEWS, size: int = CROP_SIZE) -> list[Camera]:
    """`count` cameras drawn as puffin4m.geometry.sampling does, uniform in the Puffin-4M ranges of
    RenderConfig (roll and pitch U[-45, 45] deg, vfov U[20, 105] deg, yaw U[0, 360) deg), but
    from the bench's own fixed generator: the set (hence the work) must not change when the
    package's seeding does, or runs could not be compared."""
    rng = np.random.default_rng(SEED)
    ranges = RenderConfig().ranges
    roll, pitch, vfov, yaw = (
        rng.uniform(*ranges[name], size=count) for name in ("roll", "pitch", "vfov", "yaw")
    )
    return [
        Camera(float(r), float(p), float(y), float(v), size, size)
        for r, p, y, v in zip(roll, pitch, np.mod(yaw, 2.0 * np.pi), vfov)
    ]


def camera_table(cameras: list[Camera]) -> list[dict]:
    """The cameras in degrees, for the results file."""
    return [
        {
            "roll": math.degrees(c.roll),
            "pitch": math.degrees(c.pitch),
            "yaw": math.degrees(c.yaw),
            "vfov": math.degrees(c.vfov),
            "width": c.width,
            "height": c.height,
        }
        for c in cameras
    ]


def crop_panorama(path, cameras: list[Camera], method: Method) -> int:
    """Decode, render, encode and label every view of one panorama; returns the bytes written."""
    pano = read_panorama(path)
    image = panorama_image(pano)
    width, height = pano.info.width, pano.info.height
    written = 0
    for index, (camera, view) in enumerate(zip(cameras, method(image, cameras))):
        written += len(encode_jpeg(np.ascontiguousarray(view[..., :3]), JPEG_QUALITY))
        label_row(camera, PANO_ID, index, width, height, VOCABULARY, 0.0, chunk_id=CHUNK_ID)
    return written


def bilinear(image: np.ndarray, camera: Camera) -> np.ndarray:
    """One bilinear lookup of the camera's rays at the image's resolution (wrapping columns)."""
    u, v = camera.equirect_coordinates(image.shape[1], image.shape[0])
    return cv2.remap(image, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)


def floor_views(image: np.ndarray, cameras: list[Camera]) -> Iterator[np.ndarray]:
    """Ray map + one bilinear remap per view, no anti-aliasing."""
    return (bilinear(image, camera) for camera in cameras)


def geocalib_resolution(pano_height: int, camera: Camera) -> int | None:
    """Panorama height at which one pixel spans one crop pixel at the view centre, pi * focal;
    None when the crop is magnified there (the panorama is then used as it is)."""
    target = int(round(math.pi * camera.focal))
    return target if target < pano_height else None


def geocalib_views(image: np.ndarray, cameras: list[Camera]) -> Iterator[np.ndarray]:
    """Per view: INTER_AREA resize of the whole panorama to geocalib_resolution, then remap."""
    for camera in cameras:
        height = geocalib_resolution(image.shape[0], camera)
        resized = (
            image
            if height is None
            else cv2.resize(image, (2 * height, height), interpolation=cv2.INTER_AREA)
        )
        yield bilinear(resized, camera)


def py360convert_views(image: np.ndarray, cameras: list[Camera]) -> Iterator[np.ndarray]:
    """py360convert.e2p per view, bilinear.

    Mapping of our camera (docs/conventions.md) onto e2p's arguments, as documented there:
    fov_deg = (horizontal fov from vfov and the aspect, vfov); u_deg = yaw wrapped to
    [-180, 180) ("+ right"); v_deg = pitch ("+ up"); in_rot_deg = roll; out_hw = (h, w).
    The sign of e2p's in-plane rotation is not checked against ours: only the work matters here.
    e2p memoises its ray maps (lru_cache of 8); the cache is cleared first so every view pays
    for its map, as it would in a real run where no camera repeats.
    """
    EquirecSampler.from_perspective.cache_clear()
    for camera in cameras:
        hfov = 2.0 * math.atan(math.tan(camera.vfov / 2.0) * camera.width / camera.height)
        yield py360convert.e2p(
            image,
            fov_deg=(math.degrees(hfov), math.degrees(camera.vfov)),
            u_deg=(math.degrees(camera.yaw) + 180.0) % 360.0 - 180.0,
            v_deg=math.degrees(camera.pitch),
            out_hw=(camera.height, camera.width),
            in_rot_deg=math.degrees(camera.roll),
            mode="bilinear",
        )


def decode_only(image: np.ndarray, cameras: list[Camera]) -> Iterator[np.ndarray]:
    """No views: what read_panorama alone costs, which no renderer can avoid."""
    return iter(())


METHODS: dict[str, Method] = {
    "ours": render_views,
    "py360convert": py360convert_views,
    "geocalib": geocalib_views,
    "floor": floor_views,
    "decode": decode_only,
}
