"""Bench section "lens": lens distortion against GeoCalib's first-order fields, and its cost.

1. Accuracy (not timed): GeoCalib's `get_up_field` and `get_latitude_field` (a faithful numpy
   copy, tests/geocalib_reference.py) against puffin4m's exact fields, in degrees, over roll and
   pitch in {-45, -20, 0, 20, 45}, vfov in {20, 40, 60, 80, 105} deg, 128 x 128, pixels within
   80 deg of the horizon, for each model and k1_hat within its limits.
2. Cost: rendering the 16 bench cameras from one 4096-wide panorama (pyramid built once per
   trial) as pinhole views and through each lens at k1_hat = -0.2; the median over rounds of
   the per-round CPU-time ratio to pinhole.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from puffin4m.geometry.camera import focal_from_vfov, gravity_in_camera, k1_from_hat, k1_hat_limits
from puffin4m.geometry.perspective_fields import latitude_field, up_field
from puffin4m.imaging.panorama_io import read_panorama
from puffin4m.imaging.renderer import render_views
from tests import geocalib_reference as geocalib

from .common import interleaved, median, paired_ratio, table
from .panoramas import bench_panorama
from .render_methods import bench_cameras

SIZE = 128
K1_HATS = (-0.3, -0.2, -0.1, -0.05, 0.05, 0.1, 0.2, 0.3)
ANGLES_DEG = (-45, -20, 0, 20, 45)
VFOVS_DEG = (20, 40, 60, 80, 105)
RENDER_K1_HAT = -0.2
REPEATS, QUICK_REPEATS = 7, 3


def field_errors(lens: str, k1_hat: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel up-vector and latitude differences (degrees) over the camera grid."""
    ups, lats = [], []
    for vfov in np.radians(VFOVS_DEG):
        focal = float(focal_from_vfov(vfov, SIZE))
        k1 = float(k1_from_hat(k1_hat, focal, SIZE))
        for roll in np.radians(ANGLES_DEG):
            for pitch in np.radians(ANGLES_DEG):
                g = gravity_in_camera(roll, pitch)
                args = (roll, pitch, vfov, SIZE, SIZE)
                up = up_field(*args, lens=lens, k1=k1)
                lat = latitude_field(*args, lens=lens, k1=k1)
                cosine = np.sum(up * geocalib.get_up_field(g, SIZE, SIZE, focal, lens, k1), -1)
                lat_first = geocalib.get_latitude_field(g, SIZE, SIZE, focal, lens, k1)
                away = np.abs(lat) < math.radians(80)
                ups.append(np.degrees(np.arccos(np.clip(cosine, -1, 1)))[away])
                lats.append(np.degrees(np.abs(lat - lat_first))[away])
    return np.concatenate(ups), np.concatenate(lats)


def _render(path: str, cameras) -> None:
    for _ in render_views(read_panorama(path).rgb, cameras):
        pass


def run(quick: bool) -> dict:
    rows, accuracy = [], []
    for lens in ("simple_radial", "simple_divisional"):
        low, high = k1_hat_limits(lens, SIZE, SIZE)
        for k1_hat in (k for k in K1_HATS if low <= k <= high):
            up, lat = field_errors(lens, k1_hat)
            entry = {
                "lens": lens,
                "k1_hat": k1_hat,
                "up_median": float(np.median(up)),
                "up_p99": float(np.percentile(up, 99)),
                "up_max": float(up.max()),
                "latitude_median": float(np.median(lat)),
                "latitude_max": float(lat.max()),
            }
            accuracy.append(entry)
            rows.append(
                [
                    lens,
                    f"{k1_hat:+.2f}",
                    f"{entry['up_median']:.2f}",
                    f"{entry['up_p99']:.1f}",
                    f"{entry['up_max']:.1f}",
                    f"{entry['latitude_median']:.3f}",
                    f"{entry['latitude_max']:.2f}",
                ]
            )
    print(
        table(
            ["lens", "k1_hat", "up med", "up p99", "up max", "lat med", "lat max"],
            rows,
            "GeoCalib's first-order fields vs exact (degrees)",
            left=2,
        )
    )

    path = str(bench_panorama(4096))
    pinhole = bench_cameras()
    trials = {"pinhole": functools.partial(_render, path, pinhole)}
    for lens in ("simple_radial", "simple_divisional"):
        trials[lens] = functools.partial(
            _render,
            path,
            [
                dataclasses.replace(
                    c, lens=lens, k1=float(k1_from_hat(RENDER_K1_HAT, c.focal, c.height))
                )
                for c in pinhole
            ],
        )
    samples = interleaved(trials, QUICK_REPEATS if quick else REPEATS)
    cost = {
        name: {
            "cpu_s_median": median(s.cpu for s in runs),
            "ratio_to_pinhole": paired_ratio(runs, samples["pinhole"]),
        }
        for name, runs in samples.items()
    }
    print()
    print(
        table(
            ["cameras", "CPU s (median)", "/ pinhole"],
            [
                [name, f"{c['cpu_s_median']:.3f}", f"{c['ratio_to_pinhole']:.2f}"]
                for name, c in cost.items()
            ],
            f"{len(pinhole)} views from one 4096-wide panorama, k1_hat = {RENDER_K1_HAT}",
        )
    )
    return {"accuracy": accuracy, "render_cost": cost}
