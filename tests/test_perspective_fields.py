import numpy as np
import pytest

from puffin4m.geometry.camera import camera_to_world, pixel_rays
from puffin4m.geometry.perspective_fields import (
    camera_from_field,
    camera_from_map,
    camera_map,
    latitude_field,
    split_camera_map,
    up_field,
)

DEG = np.pi / 180.0


def test_design_reference_values():
    args = (10 * DEG, 20 * DEG, 60 * DEG, 512, 512)
    lat = np.rad2deg(latitude_field(*args))
    assert lat[256, 256] == pytest.approx(20.0, abs=1e-4)
    assert lat[0, 256] == pytest.approx(49.3679, abs=1e-4)
    assert lat[511, 256] == pytest.approx(-9.4893, abs=1e-4)
    np.testing.assert_allclose(up_field(*args)[256, 256], [-0.173648, -0.984808], atol=1e-6)


def test_latitude_is_the_angle_of_the_world_ray_above_the_horizon():
    roll, pitch, yaw, vfov = 0.3, -0.5, 2.0, 1.2
    rays = pixel_rays(40, 30, 30 / (2 * np.tan(vfov / 2))) @ camera_to_world(roll, pitch, yaw).T
    expected = np.arcsin(-rays[..., 1] / np.linalg.norm(rays, axis=-1))
    np.testing.assert_allclose(latitude_field(roll, pitch, vfov, 40, 30), expected, atol=1e-12)


def test_up_vector_points_to_the_image_of_world_up():
    roll, pitch, vfov, w, h = 0.4, 0.2, 1.0, 64, 48
    up = up_field(roll, pitch, vfov, w, h)
    f = h / (2 * np.tan(vfov / 2))
    rotation = camera_to_world(roll, pitch)
    for x, y in [(3, 5), (40, 20), (63, 47)]:
        ray = np.array([(x - w / 2) / f, (y - h / 2) / f, 1.0])
        above = rotation.T @ (rotation @ ray + 1e-4 * np.array([0, -1.0, 0]))  # step up in world
        step = np.array([f * above[0] / above[2] + w / 2 - x, f * above[1] / above[2] + h / 2 - y])
        np.testing.assert_allclose(up[y, x], step / np.linalg.norm(step), atol=1e-4)


def test_stored_map_layout():
    cmap = camera_map(0.1, 0.2, 1.0, 32, 24)
    assert cmap.shape == (3, 24, 32) and cmap.dtype == np.float16
    up, lat = split_camera_map(camera_map(0.1, 0.2, 1.0, 32, 24, dtype=np.float32))
    np.testing.assert_allclose(lat, latitude_field(0.1, 0.2, 1.0, 32, 24), atol=1e-6)
    np.testing.assert_allclose(up, up_field(0.1, 0.2, 1.0, 32, 24), atol=1e-6)


def test_camera_recovered_from_noiseless_fields_across_the_sampling_ranges():
    rng = np.random.default_rng(0)
    for _ in range(200):
        roll, pitch = rng.uniform(-45 * DEG, 45 * DEG, 2)
        vfov = rng.uniform(20 * DEG, 105 * DEG)
        w, h = rng.choice([512, 640, 333]), rng.choice([512, 480, 301])
        estimate = camera_from_field(
            up_field(roll, pitch, vfov, w, h), latitude_field(roll, pitch, vfov, w, h)
        )
        np.testing.assert_allclose(estimate, (roll, pitch, vfov), atol=1e-6)


def test_camera_recovered_from_a_stored_float32_map_and_robust_to_noise():
    truth = (-0.3, 0.5, 1.4)
    cmap = camera_map(*truth, 256, 256, dtype=np.float32)
    np.testing.assert_allclose(camera_from_map(cmap), truth, atol=1e-6)
    noisy = cmap + np.random.default_rng(0).normal(0, 0.01, cmap.shape).astype(np.float32)
    np.testing.assert_allclose(camera_from_map(noisy), truth, atol=0.01)
