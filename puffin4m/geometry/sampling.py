"""Camera sampling: how many crops a panorama gives and which cameras they have.

Deterministic per panorama: the generator is seeded from the global seed and the panorama's
content hash, so the order of panoramas, the number of workers and the executor change nothing.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from puffin4m.engine.config import RenderConfig
from puffin4m.geometry.camera import Camera, vfov_from_focal


def seeded_rng(seed: int, *keys: str) -> np.random.Generator:
    """Generator for the global seed and a purpose named by strings (order matters)."""
    return np.random.default_rng([seed, *(int.from_bytes(k.encode(), "little") for k in keys)])


def panorama_rng(seed: int, pano_id: str, stream: str = "render") -> np.random.Generator:
    """Generator for one panorama and purpose (e.g. single views vs cross-view pairs)."""
    return seeded_rng(seed, pano_id, stream)


def crop_count(pano_width: int, config: RenderConfig) -> int:
    """clip(round(views_per_4k * W / 4096), min_views, max_views)."""
    count = int(round(config.views_per_4k * pano_width / 4096.0))
    return int(np.clip(count, config.min_views, config.max_views))


def _uniform_cameras(rng: np.random.Generator, count: int, config: RenderConfig) -> list[Camera]:
    """count cameras uniform in each configured range (draw order: roll, pitch, vfov, yaw)."""
    ranges = config.ranges
    draws = {
        name: rng.uniform(*ranges[name], size=count) for name in ("roll", "pitch", "vfov", "yaw")
    }
    draws["yaw"] = np.mod(draws["yaw"], 2.0 * np.pi)
    return [
        Camera(
            float(draws["roll"][i]),
            float(draws["pitch"][i]),
            float(draws["yaw"][i]),
            float(draws["vfov"][i]),
            config.width,
            config.height,
        )
        for i in range(count)
    ]


def magnification_vfov(pano_height: int, config: RenderConfig) -> float:
    """The narrowest vfov (radians) of a crop that magnifies the panorama at most
    config.max_magnification times at its centre: upsampling_factor = H / (pi f) >= 1 / max."""
    return float(vfov_from_focal(config.max_magnification * pano_height / np.pi, config.height))


def panorama_settings(pano_height: int, config: RenderConfig) -> RenderConfig | None:
    """The settings one panorama's cameras are drawn with: the vfov range's low end raised to
    magnification_vfov (the crop count still follows the width); None when that lies above the
    range's high end, so every view would magnify more (the panorama is then skipped)."""
    low, high = config.vfov_deg
    floor = math.degrees(magnification_vfov(pano_height, config))
    if floor > high:
        return None
    return config if floor <= low else dataclasses.replace(config, vfov_deg=(floor, high))


def sample_cameras(seed: int, pano_id: str, pano_width: int, config: RenderConfig) -> list[Camera]:
    """The single-view cameras of one panorama, uniform in each configured range."""
    return _uniform_cameras(panorama_rng(seed, pano_id), crop_count(pano_width, config), config)


def sample_cross_view(seed: int, pano_id: str, config: RenderConfig) -> list[Camera]:
    """[initial, target, target, ...]: the initial view at roll = pitch = yaw = 0 (vfov from
    the usual range), targets from the usual ranges with yaw U[0, 360). Empty when disabled."""
    if config.cross_view_targets == 0:
        return []
    rng = panorama_rng(seed, pano_id, "cross_view")
    initial = Camera(
        0.0, 0.0, 0.0, float(rng.uniform(*config.ranges["vfov"])), config.width, config.height
    )
    return [initial, *_uniform_cameras(rng, config.cross_view_targets, config)]


def sample_photography(seed: int, pano_id: str, config: RenderConfig) -> list[list[Camera]]:
    """Aesthetic groups: [initial, neighbour, ...] each. The initial view has roll 0, pitch
    U[photography_pitch_deg], a random yaw and a vfov from the usual range; neighbours share its
    roll and vfov, with pitch and yaw offset by U[-photography_offset_deg, +...] each."""
    rng = panorama_rng(seed, pano_id, "photography")
    low, high = np.radians(config.photography_pitch_deg)
    offset = np.radians(config.photography_offset_deg)
    groups = []
    for _ in range(config.photography_groups):
        pitch, yaw = rng.uniform(low, high), rng.uniform(0.0, 2.0 * np.pi)
        vfov = rng.uniform(*config.ranges["vfov"])
        deltas = rng.uniform(-offset, offset, size=(config.photography_neighbours, 2))
        groups.append(
            [
                Camera(
                    0.0,
                    float(pitch + dp),
                    float(np.mod(yaw + dy, 2.0 * np.pi)),
                    float(vfov),
                    config.width,
                    config.height,
                )
                for dp, dy in [(0.0, 0.0), *deltas]
            ]
        )
    return groups
