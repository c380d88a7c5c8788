import numpy as np
import pytest

from puffin4m.geometry import camera as cam

DEG = np.pi / 180.0


def test_rotation_axes_follow_the_sign_conventions():
    forward = np.array([0.0, 0.0, 1.0])
    # pitch > 0 tilts the optical axis up (world up is -y)
    assert (cam.camera_to_world(0.0, 0.3) @ forward)[1] < 0
    # yaw > 0 turns right (+x)
    assert (cam.camera_to_world(0.0, 0.0, 0.3) @ forward)[0] > 0
    # roll > 0 is clockwise seen from behind: the camera's right axis (+x) dips down (+y)
    assert (cam.camera_to_world(0.3, 0.0) @ np.array([1.0, 0.0, 0.0]))[1] > 0


def test_gravity_formula_matches_rotation():
    rng = np.random.default_rng(0)
    for roll, pitch, yaw in rng.uniform(-1.5, 1.5, (50, 3)):
        rotation = cam.camera_to_world(roll, pitch, yaw)
        np.testing.assert_allclose(
            cam.gravity_in_camera(roll, pitch), rotation.T @ cam.WORLD_UP, atol=1e-12
        )
        np.testing.assert_allclose(
            cam.roll_pitch_from_gravity(rotation.T @ cam.WORLD_UP), (roll, pitch), atol=1e-12
        )


def test_focal_and_pixel_rays():
    assert cam.focal_from_vfov(np.pi / 2, 512) == pytest.approx(256.0)
    assert cam.vfov_from_focal(256.0, 512) == pytest.approx(np.pi / 2)
    rays = cam.pixel_rays(4, 2, focal=2.0)
    np.testing.assert_allclose(rays[0, 0], [-1.0, -0.5, 1.0])  # x = 0 is the first column
    np.testing.assert_allclose(rays[1, 2], [0.0, 0.0, 1.0])  # principal point at (w/2, h/2)


def test_equirect_pixel_centre_convention():
    width, height = 8, 4
    # lon = 0 is the centre column boundary: u = W/2 - 0.5; the top edge (lat 90) is v = -0.5
    u, v = cam.direction_to_equirect(np.array([0.0, 0.0, 1.0]), width, height)
    assert (u, v) == pytest.approx((3.5, 1.5))
    u, v = cam.direction_to_equirect(np.array([0.0, -1.0, 0.0]), width, height)
    assert v == pytest.approx(-0.5)
    u, _ = cam.direction_to_equirect(np.array([1.0, 0.0, 0.0]), width, height)  # lon 90 deg
    assert u == pytest.approx(5.5)


def test_equirect_round_trip():
    rng = np.random.default_rng(1)
    d = rng.normal(size=(1000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    u, v = cam.direction_to_equirect(d, 2048, 1024)
    np.testing.assert_allclose(cam.equirect_to_direction(u, v, 2048, 1024), d, atol=1e-12)
    assert cam.equirect_directions(16, 8).shape == (8, 16, 3)


def test_camera_equirect_coordinates_match_the_reference_mapping():
    rng = np.random.default_rng(2)
    align = cam.camera_to_world(0.2, -0.4, 1.0)
    for roll, pitch, yaw, vfov in rng.uniform(
        [-0.8, -0.8, 0, 0.35], [0.8, 0.8, 6.28, 1.8], (10, 4)
    ):
        c = cam.Camera(roll, pitch, yaw, vfov, 64, 48)
        for rotation, kwargs in ((c.rotation, {}), (align.T @ c.rotation, {"align": align})):
            fast_u, fast_v = c.equirect_coordinates(4096, 2048, **kwargs)
            ref_u, ref_v = cam.direction_to_equirect(
                cam.pixel_rays(64, 48, c.focal) @ rotation.T, 4096, 2048
            )
            wrap = (fast_u - ref_u + 2048) % 4096 - 2048  # the seam may land on either side
            assert np.abs(wrap).max() < 2e-3 and np.abs(fast_v - ref_v).max() < 2e-3


def test_upsampling_factor():
    c = cam.Camera(0.0, 0.0, 0.0, np.pi / 2, 512, 512)  # f = 256 px
    assert c.upsampling_factor(2048) == pytest.approx(2048 / (np.pi * 256))
