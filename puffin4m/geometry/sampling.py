"""Camera sampling: how many crops a panorama gives and which cameras they have.

Deterministic per panorama: the generator is seeded from the global seed and the panorama's
content hash, so the order of panoramas, the number of workers and the executor change nothing.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from puffin4m.engine.config import RenderConfig
from puffin4m.engine.errors import ConfigError
from puffin4m.geometry.camera import (
    LENS_MODELS,
    Camera,
    focal_from_vfov,
    k1_from_hat,
    k1_hat_limits,
    vfov_from_focal,
)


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


def _with_sizes(
    rng: np.random.Generator, cameras: list[Camera], config: RenderConfig
) -> list[Camera]:
    """The cameras in the configured size buckets, drawn by weight after their angles (nothing
    is drawn for one bucket or none, so the cameras stay those of the unbucketed recipe)."""
    if not config.sizes:
        return cameras
    weights = np.asarray(config.size_weights, float)
    picks = (
        rng.choice(len(config.sizes), size=len(cameras), p=weights / weights.sum())
        if len(config.sizes) > 1
        else np.zeros(len(cameras), int)
    )
    return [
        dataclasses.replace(camera, width=config.sizes[pick][0], height=config.sizes[pick][1])
        for camera, pick in zip(cameras, picks)
    ]


def sample_sequences(seed: int, pano_id: str, config: RenderConfig) -> list[list[Camera]]:
    """Camera trajectories: `sequences` lists of `sequence_views` cameras each. The first view
    has roll 0, a pitch in sequence_pitch_deg, a random yaw and a vfov from the usual range;
    each next view turns by the sequence's yaw step (drawn once, left or right), pitch step and
    roll step, so the path is smooth; the vfov and size stay. Empty when disabled."""
    rng = panorama_rng(seed, pano_id, "sequence")
    radians = lambda name: np.radians(getattr(config, f"sequence_{name}_deg"))
    sequences = []
    for _ in range(config.sequences):
        vfov = rng.uniform(*config.ranges["vfov"])
        yaw, pitch = rng.uniform(0.0, 2.0 * np.pi), rng.uniform(*radians("pitch"))
        yaw_step = rng.uniform(*radians("yaw_step")) * rng.choice([-1.0, 1.0])
        pitch_step, roll_step = (
            rng.uniform(*radians("pitch_step")),
            rng.uniform(*radians("roll_step")),
        )
        sequences.append(
            [
                Camera(
                    float(k * roll_step),
                    float(pitch + k * pitch_step),
                    float(np.mod(yaw + k * yaw_step, 2.0 * np.pi)),
                    float(vfov),
                    config.width,
                    config.height,
                )
                for k in range(config.sequence_views)
            ]
        )
    return sequences


def check_lenses(config: RenderConfig) -> None:
    """ConfigError unless every configured lens model exists and the k1_hat range overlaps its
    limits at every single-view size."""
    unknown = sorted(set(config.lens_models) - set(LENS_MODELS))
    if unknown:
        raise ConfigError(f"render.lens_models: unknown {unknown}; known: {sorted(LENS_MODELS)}")
    low, high = config.k1_hat
    for model in config.lens_models:
        for width, height in config.single_sizes:
            limit_low, limit_high = k1_hat_limits(model, width, height)
            if model != "pinhole" and max(low, limit_low) > min(high, limit_high):
                raise ConfigError(
                    f"render.k1_hat {[low, high]} lies outside the {model} limits "
                    f"[{limit_low:.4f}, {limit_high:.4f}] of {width} x {height} crops"
                )


def k1_hat_range(config: RenderConfig, lens: str, width: int, height: int) -> tuple[float, float]:
    """The k1_hat range a lens is drawn from: the configured one cut to the lens's limits for
    the crop size."""
    low, high = k1_hat_limits(lens, width, height)
    return max(config.k1_hat[0], low), min(config.k1_hat[1], high)


def _with_lenses(
    rng: np.random.Generator, cameras: list[Camera], config: RenderConfig
) -> list[Camera]:
    """The cameras through lenses drawn after their angles: a model by weight, then k1_hat
    uniform in the configured range within the model's limits for the crop size. A
    pinhole-only config draws nothing, so its cameras are the same as without lenses."""
    if not config.distorted:
        return cameras
    weights = np.asarray(config.lens_weights, float)
    models = rng.choice(len(config.lens_models), size=len(cameras), p=weights / weights.sum())
    fractions = rng.uniform(size=len(cameras))
    lensed = []
    for camera, model, fraction in zip(cameras, models, fractions):
        lens = config.lens_models[model]
        if lens == "pinhole":
            lensed.append(camera)
            continue
        low, high = k1_hat_range(config, lens, camera.width, camera.height)
        focal = focal_from_vfov(camera.vfov, camera.height)
        k1 = float(k1_from_hat(low + fraction * (high - low), focal, camera.height))
        lensed.append(dataclasses.replace(camera, lens=lens, k1=k1))
    return lensed


def sample_cameras(seed: int, pano_id: str, pano_width: int, config: RenderConfig) -> list[Camera]:
    """The single-view cameras of one panorama, uniform in each configured range, in the
    configured size buckets, through the configured lenses."""
    rng = panorama_rng(seed, pano_id)
    cameras = _uniform_cameras(rng, crop_count(pano_width, config), config)
    return _with_lenses(rng, _with_sizes(rng, cameras, config), config)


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
