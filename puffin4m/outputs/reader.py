"""Reader-side helpers for training code that streams puffin4m shards."""

from __future__ import annotations

import json

import numpy as np

from puffin4m.geometry.perspective_fields import camera_map


def sample_json(sample: dict) -> dict:
    """The json member of a sample as webdataset or wids yields it (bytes, str or decoded)."""
    document = sample.get("json", sample.get(".json", sample))
    if isinstance(document, (bytes, bytearray)):
        document = document.decode()
    return json.loads(document) if isinstance(document, str) else document


def camera_map_from_sample(sample: dict, dtype=np.float32) -> np.ndarray:
    """The camera map (3, h, w) of a sample, from the camera its json carries: the same array
    the `camera.npy` member holds when shards are written with camera maps."""
    camera = sample_json(sample)["camera"]
    lens = camera.get("lens") or {}
    return camera_map(
        camera["roll"],
        camera["pitch"],
        camera["vfov"],
        camera["width"],
        camera["height"],
        dtype=dtype,
        lens=lens.get("model", "pinhole"),
        k1=lens.get("k1", 0.0),
    )


def with_camera_map(sample: dict) -> dict:
    """The sample with "camera_map" added (float32, from its json): a webdataset `.map`
    step, importable so DataLoader workers can run it."""
    sample["camera_map"] = camera_map_from_sample(sample)
    return sample
