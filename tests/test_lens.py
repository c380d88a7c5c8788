"""Lens distortion: GeoCalib's camera models, exact pixel <-> ray maps and exact Perspective
Fields of distorted cameras, checked against faithful copies of GeoCalib's formulas
(geocalib_reference) and against references computed independently (30-digit roots)."""

import math

import cv2
import geocalib_reference as geocalib
import mpmath
import numpy as np
import pytest

from puffin4m.geometry.camera import (
    LENS_MODELS,
    RADIAL_SCALE_LIMITS,
    Camera,
    camera_to_world,
    corner_distortion,
    direction_to_equirect,
    distort,
    distortion_jacobian,
    focal_from_vfov,
    gravity_in_camera,
    k1_from_hat,
    k1_hat_limits,
    lens_model,
    pixel_rays,
    undistort,
    undistorted_grid,
)
from puffin4m.geometry.perspective_fields import camera_map, latitude_field, up_field
from puffin4m.imaging.renderer import render_views

DEG = math.pi / 180.0
DISTORTED = ("simple_radial", "simple_divisional")
SIZES = ((128, 128), (192, 108), (120, 160))  # the aspect ratios of 512 x 512, 768 x 432, 480 x 640


def _corners(width, height, focal):
    """Normalised distorted coordinates of the four corner pixels."""
    xs, ys = (0.0, width - 1.0), (0.0, height - 1.0)
    return np.array([[(x - width / 2) / focal, (y - height / 2) / focal] for x in xs for y in ys])


def _known_cameras():
    """(lens, k1, width, height, focal) at both ends of each model's k1 range, several sizes."""
    for lens in DISTORTED:
        for width, height in SIZES:
            low, high = k1_hat_limits(lens, width, height)
            for vfov in (25 * DEG, 70 * DEG, 100 * DEG):
                focal = float(focal_from_vfov(vfov, height))
                for k1_hat in (low, 0.5 * low, 0.5 * high, high):
                    yield lens, float(k1_from_hat(k1_hat, focal, height)), width, height, focal


@pytest.mark.parametrize("lens", DISTORTED)
def test_distort_is_geocalibs_distort(lens):
    points = np.random.default_rng(0).uniform(-0.8, 0.8, (500, 2))
    for k1 in (-0.2, -0.05, 0.0, 0.05, 0.2):
        np.testing.assert_allclose(
            distort(points, lens, k1), geocalib.distort(points, lens, k1), rtol=0, atol=1e-12
        )


def test_divisional_undistort_is_geocalibs_closed_form():
    points = np.random.default_rng(1).uniform(-1.0, 1.0, (500, 2))
    for k1 in (-0.3, 0.1):
        ours, valid = undistort(points, "simple_divisional", k1)
        assert valid.all()
        np.testing.assert_allclose(ours, geocalib.divisional_undistort(points, k1), atol=1e-14)


def test_simple_radial_undistort_is_the_exact_inverse_where_geocalibs_is_first_order():
    points = np.array([[0.6, 0.8]])  # r_d = 1
    ours, valid = undistort(points, "simple_radial", -0.1)
    first_order = geocalib.radial_undistort(points, -0.1)
    assert valid.all()
    np.testing.assert_allclose(geocalib.distort(ours, "simple_radial", -0.1), points, atol=1e-14)
    assert np.abs(geocalib.distort(first_order, "simple_radial", -0.1) - points).max() > 0.01


def test_simple_radial_inverse_matches_the_30_digit_root_of_the_cubic():
    for k1, r_d in ((-0.1, 1.0), (0.2, 1.0), (-0.05, 1.7)):
        cubic = lambda r, k1=k1, r_d=r_d: r + k1 * r**3 - r_d
        exact = mpmath.findroot(cubic, r_d, tol=mpmath.mpf(10) ** -30)
        r, valid = LENS_MODELS["simple_radial"].undistorted_radius(np.array(r_d), k1)
        assert valid and float(r) == pytest.approx(float(exact), rel=1e-15)
    # one reference value in full: r - 0.1 r^3 = 1
    r, _ = LENS_MODELS["simple_radial"].undistorted_radius(np.array(1.0), -0.1)
    assert float(r) == pytest.approx(1.1534673051, abs=1e-10)


def test_pixel_ray_round_trips_at_the_image_corners():
    for lens, k1, width, height, focal in _known_cameras():
        corners = _corners(width, height, focal)
        rays, valid = undistort(corners, lens, k1)
        assert valid.all(), (lens, k1, width, height)
        back = distort(rays, lens, k1)
        assert np.abs(back - corners).max() * focal < 1e-9  # pixels


def test_every_pixel_of_a_sampled_lens_has_a_ray():
    for lens, k1, width, height, focal in _known_cameras():
        u, v = undistorted_grid(width, height, focal, lens, k1)
        assert np.isfinite(u).all() and np.isfinite(v).all()


def test_newton_marks_pixels_beyond_the_fold_invalid():
    # r (1 - 0.5 r^2) peaks at r_d = (2/3) sqrt(2/3) = 0.5443: no ray beyond it
    _, valid = LENS_MODELS["simple_radial"].undistorted_radius(np.array([0.54, 0.55]), -0.5)
    assert valid.tolist() == [True, False]
    with pytest.raises(ValueError, match="one-to-one"):
        undistorted_grid(64, 64, 32.0, "simple_radial", -0.5)


def test_divisional_pixels_beyond_ninety_degrees_are_invalid():
    _, valid = undistort(np.array([[0.99, 0.0], [1.01, 0.0]]), "simple_divisional", -1.0)
    assert valid.tolist() == [True, False]


@pytest.mark.parametrize("lens", DISTORTED)
def test_distortion_jacobian_matches_finite_differences(lens):
    points = np.random.default_rng(2).uniform(-0.7, 0.7, (50, 2))
    points[0] = 0.0
    eps = 1e-6
    for k1 in (-0.15, 0.15):
        numeric = np.stack(
            [
                (distort(points + eps * e, lens, k1) - distort(points - eps * e, lens, k1))
                / (2 * eps)
                for e in np.eye(2)
            ],
            axis=-1,
        )
        np.testing.assert_allclose(distortion_jacobian(points, lens, k1), numeric, atol=1e-8)


def test_k1_limits_put_the_corner_radial_scale_on_its_bounds():
    for lens in DISTORTED:
        model = lens_model(lens)
        for width, height in SIZES:
            focal = 300.0
            r_d = math.hypot(width / 2, height / 2) / focal
            for k1_hat, bound in zip(k1_hat_limits(lens, width, height), RADIAL_SCALE_LIMITS):
                k1 = float(k1_from_hat(k1_hat, focal, height))
                r, valid = model.undistorted_radius(np.array(r_d), k1)
                assert valid
                assert float(model.radial_scale(r, r_d, k1)) == pytest.approx(bound, rel=1e-9)


def test_pinhole_lens_is_the_identity():
    points = np.array([[0.3, -0.4], [0.0, 0.0]])
    np.testing.assert_array_equal(distort(points, "pinhole", 0.0), points)
    np.testing.assert_array_equal(undistort(points, "pinhole", 0.0)[0], points)
    np.testing.assert_array_equal(distortion_jacobian(points, "pinhole", 0.0), [np.eye(2)] * 2)
    assert k1_hat_limits("pinhole", 512, 512) == (0.0, 0.0)


def test_unknown_lens_and_a_distorted_pinhole_are_errors():
    with pytest.raises(ValueError, match="unknown lens model 'fisheye'"):
        Camera(0.0, 0.0, 0.0, 1.0, 64, 64, lens="fisheye", k1=0.1)
    with pytest.raises(ValueError, match="pinhole"):
        Camera(0.0, 0.0, 0.0, 1.0, 64, 64, lens="pinhole", k1=0.1)


def test_corner_distortion_reference_values():
    # simple_radial k1 = -0.1 with the corner at r_d = 1: r = 1.1534673051, r_d / r - 1
    focal = math.hypot(256, 256)
    assert corner_distortion("simple_radial", -0.1, 512, 512, focal) == pytest.approx(
        1 / 1.1534673051 - 1, abs=1e-9
    )
    # simple_divisional: r = r_d / (1 + k1 r_d^2), so r_d / r - 1 = k1 r_d^2
    assert corner_distortion("simple_divisional", -0.2, 512, 512, focal) == pytest.approx(-0.2)
    assert corner_distortion("pinhole", 0.0, 512, 512, focal) == 0.0


def _world_up_step(lens, k1, width, height, focal, roll, pitch, x, y):
    """The image direction (unit) in which the point seen at pixel (x, y) moves when it is
    moved up in the world: projected through the lens, by finite differences."""
    point = np.array([(x - width / 2) / focal, (y - height / 2) / focal])
    ray = np.append(undistort(point[None], lens, k1)[0][0], 1.0)
    moved = ray + 1e-7 * gravity_in_camera(roll, pitch)
    step = distort(moved[None, :2] / moved[2], lens, k1)[0] - point
    return step / np.linalg.norm(step)


def test_up_field_of_a_distorted_camera_is_where_world_up_moves_a_point_in_the_image():
    roll, pitch, vfov = 10 * DEG, 20 * DEG, 60 * DEG
    for lens, k1, width, height, focal in _known_cameras():
        vfov = 2 * math.atan(height / (2 * focal))
        up = up_field(roll, pitch, vfov, width, height, lens=lens, k1=k1)
        for x, y in ((0, 0), (width - 1, 0), (0, height - 1), (width - 1, height - 1)):
            expected = _world_up_step(lens, k1, width, height, focal, roll, pitch, x, y)
            np.testing.assert_allclose(up[y, x], expected, atol=1e-6)


def test_latitude_of_a_distorted_camera_is_that_of_its_undistorted_world_ray():
    roll, pitch, yaw = -0.3, 0.4, 1.0
    for lens, k1, width, height, focal in _known_cameras():
        vfov = 2 * math.atan(height / (2 * focal))
        rays = pixel_rays(width, height, focal, lens, k1) @ camera_to_world(roll, pitch, yaw).T
        expected = np.arcsin(-rays[..., 1] / np.linalg.norm(rays, axis=-1))
        latitude = latitude_field(roll, pitch, vfov, width, height, lens=lens, k1=k1)
        np.testing.assert_allclose(latitude, expected, atol=1e-12)


def test_distorted_field_reference_values_at_the_corners():
    """512 x 512, vfov 60, roll 10, pitch 20 degrees, simple_radial k1_hat = -0.2 (k1 =
    -0.2 (f/h)^2 = -0.15): the corner (0, 0) at r_d = 0.8165 looks along the ray of
    r = 0.9418 (30-digit root), whose latitude and up vector follow from the ray alone."""
    width = height = 512
    focal = float(focal_from_vfov(60 * DEG, height))
    k1 = float(k1_from_hat(-0.2, focal, height))
    assert k1 == pytest.approx(-0.15)
    r_d = math.hypot(256, 256) / focal
    r = float(mpmath.findroot(lambda t: t + k1 * t**3 - r_d, r_d, tol=mpmath.mpf(10) ** -30))
    point = np.array([-256.0, -256.0]) / focal * (r / r_d)
    g = gravity_in_camera(10 * DEG, 20 * DEG)
    ray = np.append(point, 1.0)
    expected_latitude = math.asin(ray @ g / np.linalg.norm(ray))
    jacobian = (1 + k1 * r * r) * np.eye(2) + 2 * k1 * np.outer(point, point)
    expected_up = jacobian @ (g[:2] - g[2] * point)
    expected_up /= np.linalg.norm(expected_up)
    lat = latitude_field(10 * DEG, 20 * DEG, 60 * DEG, width, height, lens="simple_radial", k1=k1)
    up = up_field(10 * DEG, 20 * DEG, 60 * DEG, width, height, lens="simple_radial", k1=k1)
    assert lat[0, 0] == pytest.approx(expected_latitude, abs=1e-12)
    np.testing.assert_allclose(up[0, 0], expected_up, atol=1e-12)
    assert math.degrees(lat[0, 0]) == pytest.approx(50.9619, abs=1e-4)
    np.testing.assert_allclose(up[0, 0], [0.2601, -0.9656], atol=1e-4)
    # the principal point is undistorted: the pinhole reference values hold there
    assert math.degrees(lat[256, 256]) == pytest.approx(20.0, abs=1e-9)
    np.testing.assert_allclose(up[256, 256], [-0.173648, -0.984808], atol=1e-6)


@pytest.mark.parametrize("lens", DISTORTED)
def test_up_field_is_geocalibs_formula_evaluated_at_the_undistorted_point(lens):
    roll, pitch, vfov, width, height = 0.3, -0.5, 80 * DEG, 48, 36
    focal = float(focal_from_vfov(vfov, height))
    k1 = float(k1_from_hat(0.8 * k1_hat_limits(lens, width, height)[0], focal, height))
    g = gravity_in_camera(roll, pitch)
    u, v = undistorted_grid(width, height, focal, lens, k1)
    at_rays = geocalib.get_up_field(
        g, width, height, focal, lens, k1, uv=np.stack([u, v], axis=-1).reshape(-1, 2)
    )
    np.testing.assert_allclose(
        up_field(roll, pitch, vfov, width, height, lens=lens, k1=k1), at_rays, atol=1e-12
    )


def test_divisional_latitude_is_geocalibs():
    roll, pitch, vfov, width, height = 0.2, 0.3, 70 * DEG, 64, 48
    focal = float(focal_from_vfov(vfov, height))
    g = gravity_in_camera(roll, pitch)
    np.testing.assert_allclose(
        latitude_field(roll, pitch, vfov, width, height, lens="simple_divisional", k1=-0.2),
        geocalib.get_latitude_field(g, width, height, focal, "simple_divisional", -0.2),
        atol=1e-12,
    )


def test_geocalibs_first_order_fields_differ_from_the_exact_ones_as_documented():
    """simple_radial k1_hat = -0.1 over roll and pitch in [-45, 45] and vfov in [20, 105] deg
    (the table in perspective_fields): GeoCalib's up field is off by a median of 0.06 deg, a
    99th percentile of 2.1 and up to 8.5 deg, its latitude by up to 0.25 deg; they agree at
    the principal point."""
    width = height = 128
    up_errors, lat_errors = [], []
    for vfov in np.radians([20, 40, 60, 80, 105]):
        focal = float(focal_from_vfov(vfov, height))
        k1 = float(k1_from_hat(-0.1, focal, height))
        for roll in np.radians([-45, -20, 0, 20, 45]):
            for pitch in np.radians([-45, -20, 0, 20, 45]):
                g = gravity_in_camera(roll, pitch)
                args = (roll, pitch, vfov, width, height)
                up = up_field(*args, lens="simple_radial", k1=k1)
                lat = latitude_field(*args, lens="simple_radial", k1=k1)
                up_first = geocalib.get_up_field(g, width, height, focal, "simple_radial", k1)
                lat_first = geocalib.get_latitude_field(
                    g, width, height, focal, "simple_radial", k1
                )
                cosine = np.clip(np.sum(up * up_first, axis=-1), -1, 1)
                up_error, lat_error = (
                    np.degrees(np.arccos(cosine)),
                    np.degrees(np.abs(lat - lat_first)),
                )
                assert up_error[64, 64] < 1e-6 and lat_error[64, 64] < 1e-9
                away = np.abs(lat) < np.radians(80)  # the up vector is undefined at the zenith
                up_errors.append(up_error[away])
                lat_errors.append(lat_error[away])
    up_errors, lat_errors = np.concatenate(up_errors), np.concatenate(lat_errors)
    assert np.median(up_errors) == pytest.approx(0.06, abs=0.01)
    assert np.percentile(up_errors, 99) == pytest.approx(2.1, abs=0.1)
    assert up_errors.max() == pytest.approx(8.5, abs=0.1)
    assert lat_errors.max() == pytest.approx(0.25, abs=0.01)


def test_pinhole_fields_are_unchanged_by_the_lens_arguments():
    args = (10 * DEG, 20 * DEG, 60 * DEG, 96, 64)
    np.testing.assert_array_equal(up_field(*args), up_field(*args, lens="pinhole", k1=0.0))
    np.testing.assert_array_equal(camera_map(*args), camera_map(*args, lens="pinhole"))


def _smooth_panorama(width=1024, height=512):
    """Low-frequency colour patterns (no aliasing at any crop scale), uint8 RGB."""
    lon = np.linspace(-np.pi, np.pi, width, endpoint=False)[None, :]
    lat = np.linspace(np.pi / 2, -np.pi / 2, height)[:, None]
    channels = [
        np.sin(3 * lon + 2 * lat),
        np.cos(2 * lon - 3 * lat),
        np.sin(lon + 5 * lat) * np.cos(lat),
    ]
    return np.dstack([np.broadcast_to(127.5 + 120 * c, (height, width)) for c in channels]).astype(
        np.uint8
    )


def test_a_distorted_crop_undistorted_by_the_lens_is_the_pinhole_crop():
    """Resampling the simple_radial render at distort(p) for every pinhole pixel p gives the
    pinhole render of the same camera (and not that of a camera turned by one degree)."""
    size = 128
    vfov = 70 * DEG
    focal = float(focal_from_vfov(vfov, size))
    k1 = float(k1_from_hat(-0.2, focal, size))
    cameras = [
        Camera(0.2, 0.3, 1.0, vfov, size, size),
        Camera(0.2, 0.3, 1.0, vfov, size, size, lens="simple_radial", k1=k1),
        Camera(0.2, 0.3, 1.0 + DEG, vfov, size, size),
    ]
    pinhole, distorted, turned = (
        view.astype(float) for view in render_views(_smooth_panorama(), cameras)
    )
    u, v = undistorted_grid(size, size, focal)
    where = distort(np.stack([u, v], axis=-1), "simple_radial", k1) * focal + size / 2
    resampled = cv2.remap(
        distorted.astype(np.float32),
        where[..., 0].astype(np.float32),
        where[..., 1].astype(np.float32),
        cv2.INTER_LINEAR,
    )
    inner = (slice(4, -4), slice(4, -4))
    error = np.abs(resampled - pinhole)[inner].mean()
    assert error < 1.5
    assert np.abs(turned - pinhole)[inner].mean() > 4 * error


def test_pinhole_footprint_is_the_root_solid_angle_and_a_barrel_lens_grows_it_outwards():
    """A narrow barrel view squeezes most at its corners: its largest footprint is there, not at
    the centre (so the renderer takes the level range from the whole view)."""
    camera = Camera(0.1, 0.2, 0.3, 25 * DEG, 96, 64)
    np.testing.assert_array_equal(
        camera.footprint_log2(), -(np.float32(0.75) * np.log2(camera.ray_norms_squared()))
    )
    assert camera.footprint_peak_log2() == 0.0 == camera.footprint_log2()[32, 48]
    k1_hat = 0.9 * k1_hat_limits("simple_divisional", 96, 64)[0]
    barrel = Camera(
        0.1,
        0.2,
        0.3,
        25 * DEG,
        96,
        64,
        lens="simple_divisional",
        k1=float(k1_from_hat(k1_hat, camera.focal, 64)),
    )
    footprint = barrel.footprint_log2()
    assert footprint[32, 48] == 0.0 < footprint[0, 0]
    assert barrel.footprint_peak_log2() == float(footprint.max()) == pytest.approx(1.0, abs=0.3)


def test_distorted_equirect_coordinates_follow_the_undistorted_rays():
    camera = Camera(0.3, -0.2, 2.0, 80 * DEG, 48, 32, lens="simple_radial", k1=-0.05)
    u, v = camera.equirect_coordinates(2048, 1024)
    expected = direction_to_equirect(camera.world_rays(), 2048, 1024)
    np.testing.assert_allclose(u, expected[0], atol=1e-3)
    np.testing.assert_allclose(v, expected[1], atol=1e-3)
