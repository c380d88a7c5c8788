"""The renderer against the properties the dataset depends on: image and label agree, no seam,
no aliasing, no blur, one pyramid per panorama."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from puffin4m.geometry.camera import Camera, direction_to_equirect, equirect_directions
from puffin4m.geometry.perspective_fields import latitude_field
from puffin4m.imaging import renderer
from puffin4m.imaging.panorama_io import read_panorama
from puffin4m.imaging.renderer import render_views

DEG = np.pi / 180.0


def random_cameras(rng, count, width=512, height=512):
    draws = rng.uniform([-45, -45, 0, 20], [45, 45, 360, 105], (count, 4)) * DEG
    return [Camera(r, p, y, f, width, height) for r, p, y, f in draws]


def rendered_latitude(view):
    direction = view.astype(np.float64)
    return np.arcsin(np.clip(-direction[..., 1] / np.linalg.norm(direction, axis=-1), -1, 1))


def test_rendered_directions_reproduce_the_label_latitude():
    """A panorama whose pixels hold their own direction, through render_views."""
    rng = np.random.default_rng(0)
    cameras = random_cameras(rng, 24)
    cameras += [
        Camera(0.1, 0.2, np.pi, 90 * DEG, 512, 512),  # straddles the 0/360 meridian
        Camera(-0.3, -0.1, 2 * np.pi - 0.05, 40 * DEG, 640, 360),  # seam, not square
        Camera(0.2, 45 * DEG, 1.0, 105 * DEG, 512, 512),  # contains the north pole
        Camera(-0.4, -45 * DEG, 4.0, 100 * DEG, 512, 384),  # contains the south pole
        Camera(0.0, 80 * DEG, 0.0, 60 * DEG, 512, 512),  # centred near the pole
    ]
    image = equirect_directions(2048, 1024).astype(np.float32)
    worst = 0.0
    for camera, view in zip(cameras, render_views(image, cameras)):
        expected = latitude_field(
            camera.roll, camera.pitch, camera.vfov, camera.width, camera.height
        )
        worst = max(worst, np.abs(rendered_latitude(view) - expected).max())
    assert np.rad2deg(worst) < 0.01


def test_no_seam_at_the_panorama_edge():
    rng = np.random.default_rng(1)
    noise = rng.uniform(0, 255, (1024, 2048, 3)).astype(np.float32)
    image = np.clip(cv2.GaussianBlur(noise, (0, 0), 1.5) * 3 - 255, 0, 255).astype(np.uint8)
    for pitch, vfov in ((0.3, 90 * DEG), (1.2, 30 * DEG), (0.0, 20 * DEG)):
        at_edge = Camera(0.2, pitch, np.pi, vfov, 400, 300)
        centred = Camera(0.2, pitch, 0.0, vfov, 400, 300)
        (a,) = render_views(image.copy(), [at_edge])
        (b,) = render_views(np.roll(image, image.shape[1] // 2, axis=1), [centred])
        assert np.abs(a.astype(int) - b.astype(int)).max() <= 1


def checkerboard(width, square):
    rows = (np.arange(width // 2) // square)[:, None]
    cols = (np.arange(width) // square)[None, :]
    return np.repeat((((rows + cols) % 2) * 255).astype(np.uint8)[..., None], 3, axis=2)


@pytest.fixture(scope="module")
def fine_checker():
    return checkerboard(8192, 2)


@pytest.mark.parametrize("pitch", [0.0, 60 * DEG])
def test_fine_checkerboard_does_not_alias(fine_checker, pitch):
    camera = Camera(0.0, pitch, 0.3, 60 * DEG, 512, 512)
    (view,) = render_views(fine_checker.copy(), [camera])
    assert view.std() <= 8.0
    u, v = camera.equirect_coordinates(8192, 4096)  # plain bilinear: what the test guards against
    plain = cv2.remap(fine_checker, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    assert plain.std() > 60.0


@pytest.mark.parametrize("pitch", [0.0, 60 * DEG])
def test_coarse_checkerboard_keeps_its_contrast(pitch):
    (view,) = render_views(checkerboard(8192, 64), [Camera(0.0, pitch, 0.3, 60 * DEG, 512, 512)])
    low, high = np.percentile(view[..., 0], [5, 95])
    assert (high - low) >= 0.9 * 255


def test_filter_is_anisotropic_towards_the_poles():
    """Near a pole, equirectangular rows stretch: columns blur away, rows stay sharp."""
    height, width = 2048, 4096
    stripes_x = np.zeros((height, width, 1), np.uint8)
    stripes_x[:, 1::2] = 255  # 1-px vertical stripes
    stripes_y = np.zeros((height, width, 1), np.uint8)
    stripes_y[(np.arange(height) // 8) % 2 == 1] = 255  # 8-px horizontal stripes (lat circles)
    camera = Camera(0.0, 70 * DEG, 0.0, 40 * DEG, 256, 256)  # footprint ~1 pano px vertically
    (x_view,), (y_view,) = render_views(stripes_x, [camera]), render_views(stripes_y, [camera])
    assert x_view.std() < 8.0  # columns at lat 50-90 are sub-pixel on the sphere: averaged
    low, high = np.percentile(y_view, [5, 95])
    assert high - low > 0.8 * 255  # latitude circles are resolved: not blurred by the x filter


def test_one_pyramid_per_panorama(monkeypatch):
    calls = []
    original = renderer.Pyramid.__init__
    monkeypatch.setattr(
        renderer.Pyramid,
        "__init__",
        lambda self, *a, **k: (calls.append(1), original(self, *a, **k))[1],
    )
    image = checkerboard(1024, 4)
    views = list(render_views(image, random_cameras(np.random.default_rng(2), 12, 64, 64)))
    assert len(views) == 12 and len(calls) == 1


def test_odd_sized_panorama_is_resampled_once_and_rendered():
    image = np.full((511, 1023, 3), 100, np.uint8)  # 2:1 within a pixel, not pyramid-friendly
    (view,) = render_views(image, [Camera(0.1, 0.2, 0.3, 1.0, 100, 80)])
    assert view.shape == (80, 100, 3) and np.all(view == 100)


def test_channels_and_dtypes_are_kept():
    rgba = np.dstack([checkerboard(512, 8), np.full((256, 512), 255, np.uint8)])
    (view,) = render_views(rgba, [Camera(0.0, 0.0, 0.0, 1.0, 32, 16)])
    assert view.shape == (16, 32, 4) and view.dtype == np.uint8 and np.all(view[..., 3] == 255)


PHOTO = Path("/work/shared/panoramas/threejs_2294472375_hut_indoor.jpg")  # 4096 x 2048


def psnr(view, reference):
    return 10 * np.log10(255.0**2 / np.mean((view.astype(np.float64) - reference) ** 2))


@pytest.mark.skipif(not PHOTO.is_file(), reason="shared panoramas absent")
@pytest.mark.parametrize("minification", [1.75, 2.5, 3.25])
def test_recipe_views_of_a_photo_are_closer_to_the_sensor_reference_than_area_resize(minification):
    """Against the 8x8 supersampled box, three recipe cameras (roll, pitch U[-45, 45] deg) at the
    recipe's geometry (512-pixel crops of 4096 x 2048, here halved: 256 of 2048 x 1024), ours
    beats GeoCalib's area resize; plain bilinear is compared in `make bench`."""
    image = cv2.resize(read_panorama(PHOTO).rgb, (2048, 1024), interpolation=cv2.INTER_AREA)
    height, size = image.shape[0], 256
    vfov = 2 * np.arctan(minification * np.pi * size / (2 * height))
    rng = np.random.default_rng(3)
    cameras = [
        Camera(*(rng.uniform(-45, 45, 2) * DEG), rng.uniform(0, 2 * np.pi), vfov, size, size)
        for _ in range(3)
    ]
    target = int(round(np.pi * cameras[0].focal))  # area resize: 1 pixel per crop pixel
    small = cv2.resize(image, (2 * target, target), interpolation=cv2.INTER_AREA)
    ours = list(render_views(image.copy(), cameras))
    area = [
        renderer.bilinear_equirect(small, *c.equirect_coordinates(2 * target, target))
        for c in cameras
    ]
    reference = [renderer.supersampled_view(image, c) for c in cameras]
    ours_db = np.mean([psnr(v, r) for v, r in zip(ours, reference)])
    area_db = np.mean([psnr(v, r) for v, r in zip(area, reference)])
    assert ours_db >= area_db + 1.0, (ours_db, area_db)


def recipe_views_and_references(minification, seed, width=2048, size=256):
    """Three recipe cameras (roll, pitch U[-45, 45] deg) at a minification, size-pixel crops of a
    width-pixel copy of PHOTO (by default the recipe's 512 of 4096 x 2048, halved): ours, plain
    bilinear, GeoCalib's area resize and the 8x8 supersampled reference."""
    image = cv2.resize(read_panorama(PHOTO).rgb, (width, width // 2), interpolation=cv2.INTER_AREA)
    height = image.shape[0]
    vfov = 2 * np.arctan(minification * np.pi * size / (2 * height))
    rng = np.random.default_rng(seed)
    cameras = [
        Camera(*(rng.uniform(-45, 45, 2) * DEG), rng.uniform(0, 2 * np.pi), vfov, size, size)
        for _ in range(3)
    ]
    target = int(round(np.pi * cameras[0].focal))  # area resize: 1 pixel per crop pixel
    small = cv2.resize(image, (2 * target, target), interpolation=cv2.INTER_AREA)
    views = {
        "ours": list(render_views(image.copy(), cameras)),
        "bilinear": [
            renderer.bilinear_equirect(image, *c.equirect_coordinates(width, height))
            for c in cameras
        ],
        "area": [
            renderer.bilinear_equirect(small, *c.equirect_coordinates(2 * target, target))
            for c in cameras
        ],
    }
    return views, [renderer.supersampled_view(image, c) for c in cameras]


@pytest.mark.skipif(not PHOTO.is_file(), reason="shared panoramas absent")
@pytest.mark.parametrize("minification", [1.95, 2.55])
def test_wide_recipe_views_of_a_photo_are_closer_to_the_sensor_reference_than_bilinear_and_area(
    minification,
):
    """Views whose corners use pyramid level 0 and whose centres use levels 1 and 2."""
    views, reference = recipe_views_and_references(minification, seed=6)
    db = {
        name: np.mean([psnr(v, r) for v, r in zip(rendered, reference)])
        for name, rendered in views.items()
    }
    assert db["ours"] >= max(db["bilinear"], db["area"]), db


@pytest.mark.skipif(not PHOTO.is_file(), reason="shared panoramas absent")
def test_narrow_views_of_a_sharp_photo_are_closer_to_the_sensor_reference_than_bilinear_and_area():
    """The recipe's geometry at 8192 x 4096 (512-pixel crops), scaled to 96-pixel crops of a
    sharp 1536 x 768 copy: vfov 40 deg, footprints of 1.3-1.9 panorama pixels, where views blend
    the full-resolution level with level 1."""
    views, reference = recipe_views_and_references(1.85, seed=7, width=1536, size=96)
    db = {
        name: np.mean([psnr(v, r) for v, r in zip(rendered, reference)])
        for name, rendered in views.items()
    }
    assert db["ours"] >= max(db["bilinear"], db["area"]) + 1.0, db


def test_supersampled_view_averages_lookups_spread_over_each_pixel():
    image = np.random.default_rng(4).uniform(0, 255, (256, 512, 3)).astype(np.float32)
    camera = Camera(0.1, 0.2, 0.3, 50 * DEG, 24, 16)
    steps = (np.arange(2) + 0.5) / 2 - 0.5
    expected = np.mean(
        [
            renderer.bilinear_equirect(
                image, *camera.equirect_coordinates(512, 256, offset=(dx, dy))
            )
            for dx in steps
            for dy in steps
        ],
        axis=0,
    )
    np.testing.assert_allclose(
        renderer.supersampled_view(image, camera, samples=2), expected, rtol=1e-5
    )
    constant = np.full((256, 512, 3), 77, np.uint8)
    np.testing.assert_allclose(renderer.supersampled_view(constant, camera), 77.0, rtol=1e-6)


def test_sub_pixel_offset_moves_the_rays():
    camera = Camera(0.2, -0.3, 5.0, 70 * DEG, 40, 30)
    u, v = camera.equirect_coordinates(1000, 500, offset=(0.5, -0.25))
    x, y = np.meshgrid(np.arange(40) + 0.5 - 20, np.arange(30) - 0.25 - 15)
    d = np.stack([x / camera.focal, y / camera.focal, np.ones_like(x)], axis=-1) @ camera.rotation.T
    expected_u, expected_v = direction_to_equirect(d, 1000, 500)
    np.testing.assert_allclose(u, expected_u, atol=2e-3)
    np.testing.assert_allclose(v, expected_v, atol=2e-3)


@pytest.mark.parametrize("latitude_deg", [0.0, 35.0, 40.0, 60.0, 90.0])
def test_sampled_level_rises_with_the_footprint_and_is_finer_than_it(latitude_deg):
    footprint = np.linspace(-1.0, 6.0, 7001, dtype=np.float32)
    level = renderer.sharpened_level(footprint, np.cos(latitude_deg * DEG))
    assert np.all(np.diff(level) > 0) and np.all(level < footprint)


def test_a_magnified_view_near_the_equator_is_one_bilinear_lookup_of_the_panorama():
    """Every pixel's footprint is below one panorama pixel and its rows are too close to the
    equator to be latitude-compensated: the view is plain bilinear."""
    image = np.random.default_rng(5).integers(0, 256, (1024, 2048, 3), dtype=np.uint8)
    camera = Camera(0.1, 0.05, 2.0, 20 * DEG, 160, 120)  # 0.4 panorama px per crop px
    (view,) = render_views(image.copy(), [camera])
    expected = renderer.bilinear_equirect(image, *camera.equirect_coordinates(2048, 1024))
    np.testing.assert_array_equal(view, expected)
