"""Tests of the synthetic panoramas: formats, determinism, conventions (via puffin4m.geometry.camera) and
the structure the renderer and gravity-alignment tests rely on."""

import numpy as np
import pytest

from puffin4m.geometry import camera
from puffin4m.imaging import synth

W, H = 512, 256


def luminance(x: np.ndarray) -> np.ndarray:
    return x @ np.array([0.2126, 0.7152, 0.0722], np.float32)


@pytest.fixture(scope="module")
def tilt() -> np.ndarray:
    return synth.demo_tilts(0)[synth.TILTED]


@pytest.mark.parametrize("scene", [synth.room, synth.outdoor])
def test_shape_dtype_and_determinism(scene):
    a = scene(W, seed=3)
    assert a.shape == (H, W, 3) and a.dtype == np.float32 and np.isfinite(a).all()
    np.testing.assert_array_equal(a, scene(W, seed=3))
    assert np.abs(a - scene(W, seed=4)).mean() > 0.01


def test_room_is_ldr_with_bright_ceiling_over_darker_floor():
    for seed in range(4):
        a = synth.room(256, seed)
        assert a.min() >= 0 and a.max() <= 1
        zenith, nadir = luminance(a[:6]).mean(), luminance(a[-6:]).mean()
        assert zenith > nadir + 0.1, (seed, zenith, nadir)


def test_outdoor_is_hdr_only_at_the_sun_with_blue_sky_up():
    for seed in range(3):
        a = synth.outdoor(256, seed)
        assert a.min() >= 0
        assert a.max() > 10 and (a > 1).mean() < 0.005  # only the sun region is above 1
        zenith = a[:16].reshape(-1, 3).mean(0)
        assert zenith[2] > 1.2 * zenith[0]  # blue sky up


def test_invalid_width():
    with pytest.raises(ValueError):
        synth.room(101)


@pytest.mark.parametrize("scene", [synth.room, synth.outdoor])
def test_tilt_resamples_the_upright_scene(scene, tilt):
    """room(tilt=R)[pixel with own-frame direction d_P] == room()[pixel nearest to R @ d_P]."""
    upright, tilted = scene(W, seed=1), scene(W, seed=1, tilt=tilt)
    rng = np.random.default_rng(0)
    v, u = rng.integers(0, H, 400), rng.integers(0, W, 400)
    d_p = camera.equirect_to_direction(u, v, W, H)

    def mismatch(r):
        uu, vv = camera.direction_to_equirect(d_p @ r.T, W, H)
        uu, vv = np.round(uu).astype(int) % W, np.clip(np.round(vv).astype(int), 0, H - 1)
        return (np.abs(tilted[v, u] - upright[vv, uu]).max(-1) > 0.05).mean()

    assert mismatch(tilt) < 0.1  # nearest-pixel lookup differs only at edges
    assert mismatch(tilt.T) > 0.25  # the inverse convention is clearly wrong


def test_upright_room_verticals_are_columns(tilt):
    """World-vertical edges map to panorama columns: the horizontal-gradient profiles of two wall
    rows 6 degrees apart agree when upright, not when tilted."""
    rows = np.round(H / 2 - 0.5 + np.array([-3, 3]) / 180 * H).astype(int)  # latitude +-3 deg

    def agreement(image):
        g = np.abs(np.diff(luminance(image[rows]), axis=1))
        return np.corrcoef(g)[0, 1]

    for seed in range(3):
        assert agreement(synth.room(W, seed)) > 0.9
        assert agreement(synth.room(W, seed, tilt)) < 0.5


def test_room_textures_are_band_limited():
    """Patterns are box-filtered over each pixel's footprint, so halving the resolution equals
    averaging 2 x 2 pixels (up to point-sampled silhouettes): no aliasing in the fixtures."""
    fine, coarse = synth.room(1024, seed=2), synth.room(512, seed=2)
    err = np.abs(fine.reshape(H, 2, W, 2, 3).mean((1, 3)) - coarse).max(-1)
    assert err.mean() < 0.005 and (err > 0.05).mean() < 0.01


def test_direction_panorama():
    d = synth.direction_panorama(W)
    assert d.shape == (H, W, 3) and d.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1, atol=1e-6)
    for u, v in [(0, 0), (W // 2, H // 2), (W - 1, H - 1), (37, 201)]:
        np.testing.assert_allclose(d[v, u], camera.equirect_to_direction(u, v, W, H), atol=1e-6)
    u, v = camera.direction_to_equirect(d[100, 300], W, H)
    np.testing.assert_allclose([u, v], [300, 100], atol=1e-3)


def test_checkerboard_period():
    c = synth.checkerboard(W, 8)
    assert c.shape == (H, W, 3) and c.dtype == np.uint8
    assert set(np.unique(c)) == {0, 255} and (c == c[..., :1]).all()
    row = c[0, :32, 0]
    np.testing.assert_array_equal(row, np.repeat([0, 255, 0, 255], 8))
    np.testing.assert_array_equal(np.roll(c, 8, axis=1), 255 - c)
    np.testing.assert_array_equal(np.roll(c, 8, axis=0), 255 - c)
    assert synth.checkerboard(W, 4, np.float32).dtype == np.float32


def test_srgb_encoding():
    x = np.array([-1.0, 0.0, 0.0031308, 0.5, 1.0, 30.0], np.float32)
    np.testing.assert_array_equal(synth.to_srgb8(x), [0, 0, 10, 188, 255, 255])
    assert synth.to_srgb8(x).dtype == np.uint8
    np.testing.assert_array_equal(synth.to_srgb16(x)[[0, 4, 5]], [0, 65535, 65535])


def test_demo_tilts_are_pure_roll_and_pitch():
    tilts = synth.demo_tilts(0)
    assert tilts.keys() == {synth.TILTED}
    np.testing.assert_array_equal(tilts[synth.TILTED], synth.demo_tilts(0)[synth.TILTED])
    for seed in range(5):
        r = synth.demo_tilts(seed)[synth.TILTED]
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1)
        roll, pitch = camera.roll_pitch_from_gravity(r.T @ camera.WORLD_UP)  # world up in P
        assert 5 <= abs(np.rad2deg(roll)) <= 15 and 5 <= abs(np.rad2deg(pitch)) <= 15


def test_demo_set():
    items = synth.demo_set(256, seed=0)
    expected = {
        "synth_room_00.jpg": (np.uint8, 3),
        "synth_outdoor_00.png": (np.uint16, 3),
        "synth_outdoor_01.exr": (np.float32, 3),
        synth.TILTED: (np.uint8, 3),
        "synth_room_02_missing.png": (np.uint8, 4),
    }
    assert {name: (a.dtype, a.shape) for name, a in items} == {
        name: (np.dtype(dtype), (128, 256, c)) for name, (dtype, c) in expected.items()
    }
    assert all(name.count(".") == 1 for name, _ in items)
    items = dict(items)
    assert items["synth_outdoor_01.exr"].max() > 1  # HDR kept linear
    assert set(synth.demo_tilts(0)) <= set(items)
    alpha = items["synth_room_02_missing.png"][..., 3]
    assert set(np.unique(alpha)) == {0, 255} and 0.01 <= (alpha == 0).mean() <= 0.05
    assert (alpha[-2:] == 0).all() and (alpha[:96] == 255).all()  # a hole around the nadir only
