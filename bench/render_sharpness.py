"""Sharpness of the renderer against a sensor-like reference, per minification bin (not timed).

The reference is what a sensor pixel integrates: each crop pixel the mean of 8 x 8 bilinear
lookups at full resolution, spread evenly over its area (`supersampled_view`). Against it, PSNR
(dB, pooled MSE over the bin's crops) of

- ours: `render_views` (one pyramid per panorama, all its cameras);
- bilinear: one bilinear lookup per pixel at full resolution (no anti-aliasing);
- area: GeoCalib's dataset script, the panorama INTER_AREA-resized so one pixel spans one
  crop pixel at the view centre, then one bilinear lookup;
- py360convert: `e2p`, bilinear. Its pixel grid is symmetric (`linspace(-tan, tan, w)`), so
  with the field of view given as below its pixel (i, j) is our sub-pixel position
  (i + 1/2, j + 1/2): it is scored against the reference at that offset.

Bins are by minification at the view centre (panorama pixels per crop pixel, `upsampling_factor`):
<= 1, 1-1.5, 1.5-2, 2-3, >= 3. The cameras are drawn uniform in the recipe's roll, pitch and
yaw ranges, with vfov uniform within the part of the recipe's range that falls in each bin, the
same number per bin, so every bin is measured; every method sees the same cameras.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import py360convert

from puffin4m.engine.config import RenderConfig
from puffin4m.geometry.camera import Camera
from puffin4m.imaging.panorama_io import read_panorama
from puffin4m.imaging.renderer import render_views, supersampled_view

from .common import table, verdict
from .panoramas import bench_panorama
from .render_methods import bilinear, geocalib_views

SHARED = Path("/work/shared/panoramas")
PHOTOS = ("aframe_louvre_outdoor_night.jpg", "threejs_2294472375_hut_indoor.jpg")
BINS = ((0.0, 1.0), (1.0, 1.5), (1.5, 2.0), (2.0, 3.0), (3.0, math.inf))
PER_BIN = 4  # cameras per bin and panorama
QUICK_PER_BIN = 2
CROP_SIZE = 512
SEED = 1
METHODS = ("ours", "bilinear", "area", "py360convert")


def run(quick: bool) -> dict:
    """Every method on every camera of every panorama; print the table, return the results."""
    paths = [SHARED / name for name in PHOTOS if (SHARED / name).is_file()]
    paths = paths or [bench_panorama(4096)]
    per_bin = QUICK_PER_BIN if quick else PER_BIN
    crops = []
    for index, path in enumerate(paths):
        image = read_panorama(path).rgb
        cameras = binned_cameras(image.shape[0], per_bin, np.random.default_rng([SEED, index]))
        crops += [dict(panorama=path.name, **c) for c in _scores(image, cameras)]
    bins = [_bin_summary(crops, low, high) for low, high in BINS]
    print(_table(bins, len(paths), per_bin))
    return {
        "panoramas": [str(p) for p in paths],
        "crop_size": CROP_SIZE,
        "bins": bins,
        "crops": crops,
        "pass": all(b["pass"] for b in bins),
    }


def vfov_for_factor(factor: float, pano_height: int, size: int = CROP_SIZE) -> float:
    """The vfov (radians) of a size x size crop whose centre minifies the panorama by factor:
    factor = H / (pi f) with f = size / (2 tan(vfov / 2))."""
    return 2.0 * math.atan(factor * math.pi * size / (2.0 * pano_height))


def binned_cameras(pano_height: int, per_bin: int, rng: np.random.Generator) -> list[Camera]:
    """per_bin cameras in each minification bin (see the module docstring)."""
    ranges = RenderConfig().ranges
    cameras = []
    for low, high in BINS:
        vfov = (
            max(ranges["vfov"][0], vfov_for_factor(low, pano_height)),
            min(ranges["vfov"][1], vfov_for_factor(min(high, 1e6), pano_height)),
        )
        if vfov[0] >= vfov[1]:
            continue  # this panorama's resolution puts no recipe camera in the bin
        for _ in range(per_bin):
            roll, pitch, yaw = (rng.uniform(*ranges[name]) for name in ("roll", "pitch", "yaw"))
            cameras.append(Camera(roll, pitch, yaw, rng.uniform(*vfov), CROP_SIZE, CROP_SIZE))
    return cameras


def py360convert_view(image: np.ndarray, camera: Camera) -> np.ndarray:
    """e2p with the field of view that gives its pixels our focal length: its grid spans
    [-tan(fov/2), tan(fov/2)] over w pixels, so tan(fov/2) = (w - 1) / (2 f)."""
    fov = [
        2.0 * math.degrees(math.atan((n - 1) / (2.0 * camera.focal)))
        for n in (camera.width, camera.height)
    ]
    return py360convert.e2p(
        image,
        fov_deg=tuple(fov),
        u_deg=(math.degrees(camera.yaw) + 180.0) % 360.0 - 180.0,
        v_deg=math.degrees(camera.pitch),
        out_hw=(camera.height, camera.width),
        in_rot_deg=math.degrees(camera.roll),
        mode="bilinear",
    )


def _scores(image: np.ndarray, cameras: list[Camera]) -> list[dict]:
    """Per camera: its minification and every method's mean squared error against its reference."""
    ours = list(render_views(image.copy(), cameras))
    area = list(geocalib_views(image, cameras))
    linear = image.astype(np.float32)
    rows = []
    for camera, our_view, area_view in zip(cameras, ours, area):
        reference = supersampled_view(linear, camera)
        shifted = supersampled_view(linear, camera, offset=(0.5, 0.5))
        views = {
            "ours": (our_view, reference),
            "bilinear": (bilinear(image, camera), reference),
            "area": (area_view, reference),
            "py360convert": (py360convert_view(image, camera), shifted),
        }
        rows.append(
            {
                "factor": camera.upsampling_factor(image.shape[0]),
                "vfov_deg": math.degrees(camera.vfov),
                **{
                    f"mse_{name}": float(np.mean((view.astype(np.float64) - ref) ** 2))
                    for name, (view, ref) in views.items()
                },
            }
        )
    return rows


def _psnr(mse: float) -> float:
    return 10.0 * math.log10(255.0**2 / mse)


def _bin_summary(crops: list[dict], low: float, high: float) -> dict:
    """PSNR of the pooled MSE per method; pass: ours at least as close as bilinear and area."""
    inside = [c for c in crops if low <= c["factor"] < high]
    summary = {"low": low, "high": high, "crops": len(inside)}
    for name in METHODS:
        summary[f"psnr_{name}"] = (
            _psnr(float(np.mean([c[f"mse_{name}"] for c in inside]))) if inside else None
        )
    summary["pass"] = not inside or summary["psnr_ours"] >= max(
        summary["psnr_bilinear"], summary["psnr_area"]
    )
    return summary


def _bin_label(low: float, high: float) -> str:
    if low == 0.0:
        return f"<= {high:g}x"
    return f">= {low:g}x" if math.isinf(high) else f"{low:g}-{high:g}x"


def _table(bins: list[dict], panoramas: int, per_bin: int) -> str:
    rows = [
        [
            _bin_label(b["low"], b["high"]),
            b["crops"],
            *(f"{b[f'psnr_{name}']:.2f}" if b["crops"] else "-" for name in METHODS),
            verdict(b["pass"]),
        ]
        for b in bins
    ]
    title = (
        f"render sharpness: PSNR (dB) against the 8x8 supersampled box reference, "
        f"{CROP_SIZE}x{CROP_SIZE} crops of {panoramas} panoramas, {per_bin} cameras per bin "
        f"and panorama (ours must be >= bilinear and area in every bin)"
    )
    headers = ["minification", "crops", *(f"{name}" for name in METHODS), ""]
    return table(headers, rows, title)
