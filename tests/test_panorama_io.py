"""Tests for puffin4m.imaging.panorama_io: every format round trip, conversions, masks, and bad inputs."""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import cv2
import numpy as np
import pytest

from puffin4m.engine.config import TONE_CURVE_NAMES
from puffin4m.imaging.panorama_io import (
    TONE_CURVES,
    PanoramaError,
    PanoramaLimits,
    ToneMap,
    encode_jpeg,
    encode_png,
    exposure_scale,
    exposure_statistics,
    find_panoramas,
    mask_path_for,
    probe,
    read_linear,
    read_panorama,
    tonemap_to_srgb8,
    write_image,
)

H, W = 128, 256


def gradient_rgb(h: int = H, w: int = W) -> np.ndarray:
    """Smooth uint8 RGB test image whose three channels differ (to catch channel swaps)."""
    y, x = np.mgrid[0:h, 0:w]
    r = 255 * x / (w - 1)
    g = 255 * y / (h - 1)
    b = 127.5 + 100 * np.sin(2 * np.pi * x / w) * np.cos(np.pi * y / h)
    return np.rint(np.stack([r, g, b], axis=-1)).astype(np.uint8)


def radiance(h: int = H, w: int = W) -> np.ndarray:
    """Linear float32 RGB spanning about four decades of luminance, tinted per channel."""
    y, x = np.mgrid[0:h, 0:w]
    lum = 10.0 ** (-2 + 4 * x / (w - 1)) * (0.5 + 0.5 * y / (h - 1))
    return (lum[..., None] * np.array([1.0, 0.8, 0.6])).astype(np.float32)


def assert_rgb8(pano, h: int = H, w: int = W) -> None:
    assert pano.rgb.shape == (h, w, 3)
    assert pano.rgb.dtype == np.uint8
    assert pano.rgb.flags["C_CONTIGUOUS"]


# --- round trips ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "ext, fmt, max_error, mean_error",
    [
        ("png", "png", 0, 0),
        ("tif", "tiff", 0, 0),
        ("jpg", "jpeg", 12, 1.5),
        ("webp", "webp", 12, 1.5),
    ],
)
def test_8bit_round_trip(tmp_path, ext, fmt, max_error, mean_error):
    image = gradient_rgb()
    path = tmp_path / f"pano.{ext}"
    write_image(path, image)
    pano = read_panorama(path)
    assert_rgb8(pano)
    assert pano.valid is None
    assert (pano.info.format, pano.info.bit_depth, pano.info.is_float) == (fmt, 8, False)
    assert (pano.info.width, pano.info.height, pano.info.channels) == (W, H, 3)
    error = np.abs(pano.rgb.astype(int) - image)
    assert error.max() <= max_error
    assert error.mean() <= mean_error


@pytest.mark.parametrize("ext", ["png", "tif"])
def test_16bit_rounds_every_value_to_nearest_8bit(tmp_path, ext):
    values = np.arange(2 * 65536, dtype=np.uint32) % 65536
    plane = values.reshape(256, 512).astype(np.uint16)
    image = np.stack([plane, 65535 - plane, plane[::-1]], axis=-1)
    path = tmp_path / f"pano16.{ext}"
    write_image(path, image)
    pano = read_panorama(path)
    assert_rgb8(pano, 256, 512)
    assert pano.info.bit_depth == 16 and not pano.info.is_float
    expected = ((image.astype(np.uint32) + 128) // 257).astype(np.uint8)  # round(x / 257)
    np.testing.assert_array_equal(pano.rgb, expected)


def test_grey_becomes_rgb(tmp_path):
    grey = gradient_rgb()[..., 0]
    path = tmp_path / "grey.png"
    write_image(path, grey)
    pano = read_panorama(path)
    assert_rgb8(pano)
    assert pano.info.channels == 1 and pano.valid is None
    for c in range(3):
        np.testing.assert_array_equal(pano.rgb[..., c], grey)


def test_rgba_alpha_becomes_valid_and_colour_is_kept(tmp_path):
    image = gradient_rgb()
    alpha = np.full((H, W), 255, np.uint8)
    alpha[:, :40] = 0  # transparent band
    alpha[100, 100], alpha[100, 101] = 127, 128  # just below and at alpha = 0.5
    path = tmp_path / "rgba.png"
    write_image(path, np.dstack([image, alpha]))
    pano = read_panorama(path)
    assert_rgb8(pano)
    assert pano.info.has_alpha and pano.info.channels == 4
    np.testing.assert_array_equal(pano.valid, alpha >= 128)
    np.testing.assert_array_equal(pano.rgb, image)  # straight alpha: not premultiplied


@pytest.mark.parametrize(
    "ext, dtype, fmt, bits, tolerance",
    [
        ("exr", np.float32, "openexr", 32, 0),
        ("exr", np.float16, "openexr", 16, 1),
        ("hdr", np.float32, "hdr", 32, 2),  # RGBE keeps 8 mantissa bits
        ("tif", np.float32, "tiff", 32, 0),
    ],
)
def test_float_inputs_are_tone_mapped(tmp_path, ext, dtype, fmt, bits, tolerance):
    linear = radiance()
    path = tmp_path / f"pano.{ext}"
    write_image(path, linear.astype(dtype))
    pano = read_panorama(path)
    assert_rgb8(pano)
    assert (pano.info.format, pano.info.bit_depth, pano.info.is_float) == (fmt, bits, True)
    error = np.abs(pano.rgb.astype(int) - tonemap_to_srgb8(linear))
    assert error.max() <= tolerance


def test_float_rgba_alpha_threshold(tmp_path):
    rgba = np.dstack([radiance(), np.ones((H, W), np.float32)])
    rgba[:, 200:, 3] = 0.49
    rgba[:, 100:110, 3] = 0.5
    path = tmp_path / "rgba.exr"
    write_image(path, rgba)
    pano = read_panorama(path)
    np.testing.assert_array_equal(pano.valid, rgba[..., 3] >= 0.5)


# --- tone mapping ---------------------------------------------------------------------------


def test_tonemap_is_monotonic_and_maps_peak_to_white():
    ramp = np.geomspace(1e-4, 1e4, 2048, dtype=np.float32)
    out = tonemap_to_srgb8(np.broadcast_to(ramp[None, :, None], (4, 2048, 3)))[0, :, 0]
    assert np.all(np.diff(out.astype(int)) >= 0)
    assert out[0] < 10 and out[-1] == 255
    assert len(np.unique(out)) > 200  # the whole 8-bit range is used, not a few levels


def test_key_exposure_ignores_input_scale(tmp_path):
    """Reinhard's automatic exposure: the same picture at any input scale."""
    linear = radiance()
    tonemap = ToneMap(curve="reinhard", exposure="key")
    dim = tonemap_to_srgb8(linear, tonemap)
    bright = tonemap_to_srgb8(linear * np.float32(100.0), tonemap)
    diff = np.abs(dim.astype(int) - bright)
    assert diff.max() <= 1 and (diff == 0).mean() > 0.99  # only the log delta and rounding differ


def sphere_mean_and_std(rgb8):
    """Mean and standard deviation of the 8-bit luma over the sphere (rows weighted by cos lat)."""
    luma = rgb8.astype(np.float64) @ np.array([0.2126, 0.7152, 0.0722])
    weights = np.cos((0.5 - (np.arange(luma.shape[0]) + 0.5) / luma.shape[0]) * np.pi)[:, None]
    weights = np.broadcast_to(weights, luma.shape)
    mean = np.average(luma, weights=weights)
    return mean, np.sqrt(np.average((luma - mean) ** 2, weights=weights))


def stored_exposure(linear):
    """The linear values as stored, clipped and sRGB-encoded: what the file shows at exposure 1."""
    return tonemap_to_srgb8(linear, ToneMap(curve="clip", exposure=1.0))


def test_stored_exposure_keeps_values_below_the_knee_as_stored():
    linear = radiance() * np.float32(0.01)  # 1e-4 .. 1: well exposed, nothing clips
    out = tonemap_to_srgb8(linear).astype(int)
    below = (linear < 0.6).all(axis=2)
    assert below.mean() > 0.5
    np.testing.assert_array_equal(out[below], stored_exposure(linear)[below])
    assert (out[~below] <= stored_exposure(linear)[~below]).all()  # the shoulder rolls off


def test_a_night_stays_a_night():
    """A dark scene with a few lights is shown at its stored exposure; Reinhard's key exposure
    would lift it to the same mean grey as a day."""
    rng = np.random.default_rng(0)
    linear = rng.uniform(0.001, 0.05, (H, W, 3)).astype(np.float32)
    linear[::16, ::16] = 40.0  # lamps
    mean, _ = sphere_mean_and_std(tonemap_to_srgb8(linear))
    stored, _ = sphere_mean_and_std(stored_exposure(linear))
    lifted, _ = sphere_mean_and_std(
        tonemap_to_srgb8(linear, ToneMap(curve="reinhard", exposure="key"))
    )
    assert abs(mean / stored - 1) < 0.02 and lifted > 1.5 * stored


def test_an_over_exposed_scene_is_scaled_until_max_clipped_of_the_sphere_clips():
    linear = radiance() * np.float32(0.5)  # 0.005 .. 50: most of it above 1
    tonemap = ToneMap(curve="clip", max_clipped=0.2)
    out = tonemap_to_srgb8(linear, tonemap)
    weights = np.cos((0.5 - (np.arange(H) + 0.5) / H) * np.pi)[:, None] * np.ones((H, W))
    clipped = np.average((out == 255).any(axis=2), weights=weights)
    assert 0.2 * 0.9 < clipped <= 0.2 * 1.1


def test_a_badly_under_exposed_scene_is_lifted_to_dark_stops_below_white():
    linear = radiance() * np.float32(2.0**-20)
    stats = exposure_statistics(linear, 0.1)
    scale = exposure_scale(stats, ToneMap(dark_stops=6.0))
    assert abs(np.log2(stats.quantile * scale) + 6.0) < 1e-6
    well = radiance() * np.float32(0.01)
    assert exposure_scale(exposure_statistics(well, 0.1), ToneMap()) == 1.0


def test_knee_curve_is_continuous_with_slope_one_and_reaches_white_at_white():
    x = np.array([[[0.6 - 1e-4] * 3, [0.6 + 1e-4] * 3, [4.0] * 3, [0.3] * 3]], np.float32)
    y = TONE_CURVES["knee"](x, white=4.0, knee=0.6)[0, :, 0]
    assert abs((y[1] - y[0]) / 2e-4 - 1.0) < 1e-2
    assert abs(y[2] - 1.0) < 1e-6 and y[3] == np.float32(0.3)


def test_the_config_names_the_tone_curves_implemented():
    assert set(TONE_CURVES) == set(TONE_CURVE_NAMES)


@pytest.mark.parametrize("curve", TONE_CURVES)
def test_every_curve_is_monotonic(curve):
    ramp = np.geomspace(1e-4, 1e3, 4096, dtype=np.float32)
    out = tonemap_to_srgb8(
        np.broadcast_to(ramp[None, :, None], (4, 4096, 3)), ToneMap(curve=curve)
    )[0, :, 0]
    assert np.all(np.diff(out.astype(int)) >= 0)


HDRS = sorted((Path("/work/shared/panoramas")).glob("*.hdr"))


@pytest.mark.skipif(not HDRS, reason="shared panoramas absent")
def test_well_exposed_shared_hdrs_keep_their_key_and_contrast():
    """Files with at most max_clipped of the sphere clipped at their stored exposure render
    within 15% of its mean luma and with at least 0.85 of its contrast (luma std)."""
    checked = 0
    for path in HDRS:
        linear = read_linear(path)
        stats = exposure_statistics(linear, ToneMap().max_clipped)
        if stats.quantile > 1.0:
            continue  # over-exposed as stored: the exposure rule rescales it
        mean, std = sphere_mean_and_std(read_panorama(path).rgb)
        stored_mean, stored_std = sphere_mean_and_std(stored_exposure(linear))
        assert abs(mean / stored_mean - 1) <= 0.15 and std >= 0.85 * stored_std, path.name
        checked += 1
    assert checked >= 2


@pytest.mark.parametrize(
    "tonemap",
    [
        {"key": 0.0},
        {"key": -1.0},
        {"white": 0.0},
        {"curve": "filmic"},
        {"exposure": "auto"},
        {"knee": 1.0},
        {"max_clipped": 0.0},
        {"dark_stops": 0.0},
        {"exposure": 0.0},
    ],
)
def test_tonemap_rejects_bad_parameters(tonemap):
    with pytest.raises(ValueError, match="ToneMap"):
        ToneMap(**tonemap)


def test_tonemap_treats_nan_inf_and_negative_as_black():
    linear = radiance()
    bad = linear.copy()
    bad[0, :3] = [[np.nan] * 3, [np.inf] * 3, [-5.0] * 3]
    out = tonemap_to_srgb8(bad)
    np.testing.assert_array_equal(out[0, :3], 0)
    assert np.abs(out[1:].astype(int) - tonemap_to_srgb8(linear)[1:]).max() <= 1


def test_tonemap_rejects_non_float_or_non_rgb():
    with pytest.raises(ValueError, match="float RGB"):
        tonemap_to_srgb8(gradient_rgb())
    with pytest.raises(ValueError, match="float RGB"):
        tonemap_to_srgb8(radiance()[..., 0])


# --- masks ----------------------------------------------------------------------------------


def test_mask_path_for(tmp_path):
    assert mask_path_for(tmp_path / "a" / "room.01.jpg") == tmp_path / "a" / "room.01.mask.png"


def test_mask_file_becomes_valid(tmp_path):
    path = tmp_path / "pano.jpg"
    write_image(path, gradient_rgb())
    mask = np.full((H, W), 255, np.uint8)
    mask[H - 20 :] = 0  # e.g. the tripod
    mask[5, 5] = 1  # any nonzero value is valid
    write_image(mask_path_for(path), mask)
    np.testing.assert_array_equal(read_panorama(path).valid, mask != 0)


def test_mask_file_and_alpha_combine(tmp_path):
    alpha = np.full((H, W), 255, np.uint8)
    alpha[:, :50] = 0
    mask = np.full((H, W), 255, np.uint8)
    mask[:30] = 0
    path = tmp_path / "pano.png"
    write_image(path, np.dstack([gradient_rgb(), alpha]))
    write_image(mask_path_for(path), mask)
    np.testing.assert_array_equal(read_panorama(path).valid, (alpha > 0) & (mask > 0))


# --- bad inputs -----------------------------------------------------------------------------


def _truncated(tmp_path, ext):
    """A real encoded panorama cut in half."""
    whole = tmp_path / f"whole.{ext}"
    write_image(whole, gradient_rgb())
    path = tmp_path / f"cut.{ext}"
    data = whole.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    return path


def _bad_input(tmp_path, case):
    """(path, limits, words expected in the reason) for each kind of broken input."""
    limits = PanoramaLimits()
    if case == "missing":
        return tmp_path / "nope.jpg", limits, "no such file"
    if case == "empty":
        (tmp_path / "empty.jpg").touch()
        return tmp_path / "empty.jpg", limits, "empty file"
    if case == "text":
        (tmp_path / "text.jpg").write_text("not an image at all\n")
        return tmp_path / "text.jpg", limits, "not a readable image"
    if case in ("truncated_jpg", "truncated_png"):
        return _truncated(tmp_path, case[-3:]), limits, "cannot decode"
    if case == "aspect":
        write_image(tmp_path / "wide.png", gradient_rgb(128, 300))
        return tmp_path / "wide.png", limits, "2:1"
    if case == "small":
        write_image(tmp_path / "small.png", gradient_rgb(64, 128))
        return tmp_path / "small.png", limits, "below the minimum of 128"
    if case == "pixels":
        write_image(tmp_path / "big.png", gradient_rgb())
        return tmp_path / "big.png", PanoramaLimits(max_pixels=W * H - 1), "exceeds the limit"
    if case == "mask_size":
        write_image(tmp_path / "pano.png", gradient_rgb())
        write_image(tmp_path / "pano.mask.png", np.zeros((64, 128), np.uint8))
        return tmp_path / "pano.png", limits, "is 128x64, expected 256x128"
    if case == "truncated_mask":
        write_image(tmp_path / "pano.png", gradient_rgb())
        mask = _truncated(tmp_path, "png")
        os.replace(mask, tmp_path / "pano.mask.png")
        return tmp_path / "pano.png", limits, "mask"
    raise AssertionError(case)


BAD_CASES = [
    "missing",
    "empty",
    "text",
    "truncated_jpg",
    "truncated_png",
    "aspect",
    "small",
    "pixels",
    "mask_size",
    "truncated_mask",
]
HEADER_CASES = ["missing", "empty", "text", "aspect", "small", "pixels"]


@pytest.mark.parametrize("case", BAD_CASES)
def test_bad_input_raises_with_path_and_reason(tmp_path, case):
    path, limits, words = _bad_input(tmp_path, case)
    with pytest.raises(PanoramaError) as caught:
        read_panorama(path, limits)
    err = caught.value
    assert err.path == str(path)
    assert str(err).startswith(f"{path}: ")
    assert words in err.reason


@pytest.mark.parametrize("case", HEADER_CASES)
def test_probe_rejects_bad_headers(tmp_path, case):
    path, limits, words = _bad_input(tmp_path, case)
    with pytest.raises(PanoramaError, match=words):
        probe(path, limits)


def test_truncated_jpeg_passes_probe_but_not_decode(tmp_path):
    path = _truncated(tmp_path, "jpg")
    assert probe(path).width == W  # the header is intact: only decoding can tell
    with pytest.raises(PanoramaError, match="Premature end of JPEG file"):
        read_panorama(path)


def test_aspect_slack(tmp_path):
    path = tmp_path / "almost.png"
    write_image(path, gradient_rgb(128, 257))
    assert probe(path).width == 257
    with pytest.raises(PanoramaError, match="2:1"):
        probe(path, PanoramaLimits(aspect_slack=0))


def test_panorama_error_pickles():
    err = pickle.loads(pickle.dumps(PanoramaError("/data/a.jpg", "empty file")))
    assert (err.path, err.reason) == ("/data/a.jpg", "empty file")
    assert str(err) == "/data/a.jpg: empty file"


# --- discovery ------------------------------------------------------------------------------


def test_find_panoramas_skips_masks_and_non_images(tmp_path):
    (tmp_path / "sub" / "deeper").mkdir(parents=True)
    (tmp_path / "odd.jpg").mkdir()  # a directory with an image extension
    for name in [
        "b.jpg",
        "a.EXR",
        "a.mask.png",
        "notes.txt",
        "sub/c.PNG",
        "sub/c.mask.png",
        "sub/deeper/d.webp",
        "sub/deeper/readme",
    ]:
        (tmp_path / name).write_bytes(b"x")
    found = find_panoramas(tmp_path)
    assert found == [
        tmp_path / "a.EXR",
        tmp_path / "b.jpg",
        tmp_path / "sub" / "c.PNG",
        tmp_path / "sub" / "deeper" / "d.webp",
    ]


def test_find_panoramas_needs_a_directory(tmp_path):
    with pytest.raises(NotADirectoryError, match="missing"):
        find_panoramas(tmp_path / "missing")


# --- writing and encoding -------------------------------------------------------------------


def test_write_image_is_atomic_and_overwrites(tmp_path):
    path = tmp_path / "out.png"
    write_image(path, np.zeros((8, 16, 3), np.uint8))
    write_image(path, gradient_rgb())
    assert os.listdir(tmp_path) == ["out.png"]  # no temporary file left behind
    np.testing.assert_array_equal(read_panorama(path).rgb, gradient_rgb())


def test_write_image_failure_leaves_nothing(tmp_path):
    with pytest.raises(ValueError, match="out.xyz"):
        write_image(tmp_path / "out.xyz", gradient_rgb())
    (tmp_path / "a_file").write_text("not a folder")
    with pytest.raises(OSError):
        write_image(tmp_path / "a_file" / "out.png", gradient_rgb())
    assert os.listdir(tmp_path) == ["a_file"]


def test_write_image_creates_missing_folders(tmp_path):
    write_image(tmp_path / "new" / "out.png", gradient_rgb())
    assert read_panorama(tmp_path / "new" / "out.png").rgb.shape == (H, W, 3)


def test_write_image_jpeg_quality_is_honoured(tmp_path):
    noise = np.random.default_rng(0).integers(0, 256, (H, W, 3), dtype=np.uint8)
    write_image(tmp_path / "low.jpg", noise, quality=20)
    write_image(tmp_path / "high.jpg", noise, quality=95)
    assert (tmp_path / "low.jpg").stat().st_size < 0.5 * (tmp_path / "high.jpg").stat().st_size


@pytest.mark.parametrize(
    "array",
    [np.zeros((8, 8, 2), np.uint8), np.zeros((8, 8, 3), np.int32), np.zeros((8,), np.uint8)],
    ids=["two_channels", "int32", "one_dim"],
)
def test_write_image_rejects_bad_arrays(tmp_path, array):
    with pytest.raises(ValueError, match="bad.png"):
        write_image(tmp_path / "bad.png", array)


def test_encode_jpeg_keeps_rgb_order():
    image = gradient_rgb()
    bgr = cv2.imdecode(np.frombuffer(encode_jpeg(image), np.uint8), cv2.IMREAD_COLOR)
    decoded = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    assert np.abs(decoded.astype(int) - image).mean() < 1.5
    with pytest.raises(ValueError, match="encode_jpeg"):
        encode_jpeg(image.astype(np.float32))


@pytest.mark.parametrize(
    "image",
    [
        gradient_rgb(),
        gradient_rgb()[..., 0],
        np.dstack([gradient_rgb(), gradient_rgb()[..., 1]]),
        gradient_rgb().astype(np.uint16) * 257 + 3,
    ],
    ids=["rgb8", "grey8", "rgba8", "rgb16"],
)
def test_encode_png_is_lossless(image):
    decoded = cv2.imdecode(np.frombuffer(encode_png(image), np.uint8), cv2.IMREAD_UNCHANGED)
    if image.ndim == 3:
        code = cv2.COLOR_BGR2RGB if image.shape[2] == 3 else cv2.COLOR_BGRA2RGBA
        decoded = cv2.cvtColor(decoded, code)
    assert decoded.dtype == image.dtype
    np.testing.assert_array_equal(decoded, image)


@pytest.mark.parametrize("ext", [".exr", ".tif"])
def test_written_images_carry_no_timestamp(tmp_path, ext):
    """The same pixels give the same bytes: no write-time date in the header, so the demo
    panoramas (and every image the tool writes) are reproducible byte for byte."""
    import OpenImageIO as oiio

    path = tmp_path / f"image{ext}"
    write_image(path, np.full((4, 8, 3), 0.5, np.float32))
    assert oiio.ImageInput.open(str(path)).spec().getattribute("DateTime") is None


# --- data windows ---------------------------------------------------------------------------


def write_exr_window(path, pixels, x, y, display=(W, H)):
    """An OpenEXR file whose data window (the pixels) sits at (x, y) of the display window."""
    import OpenImageIO as oiio

    spec = oiio.ImageSpec(pixels.shape[1], pixels.shape[0], pixels.shape[2], "float")
    spec.x, spec.y = x, y
    spec.full_x, spec.full_y, spec.full_width, spec.full_height = 0, 0, *display
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec) and out.write_image(pixels) and out.close()


def test_exr_data_window_is_placed_in_the_display_window_and_the_rest_is_missing(tmp_path):
    pixels = radiance(64, 128)
    path = tmp_path / "window.exr"
    write_exr_window(path, pixels, -16, 32)  # also 16 columns left of the display window
    info = probe(path)
    assert (info.width, info.height, info.data_window) == (W, H, (-16, 32, 128, 64))
    pano = read_panorama(path, tonemap=ToneMap(exposure=1.0))
    assert_rgb8(pano)
    expected = np.zeros((H, W), bool)
    expected[32:96, :112] = True
    np.testing.assert_array_equal(pano.valid, expected)
    stored = tonemap_to_srgb8(pixels, ToneMap(exposure=1.0))
    np.testing.assert_array_equal(pano.rgb[32:96, :112], stored[:, 16:])
    assert (pano.rgb[~expected] == 0).all()
    linear = read_linear(path)
    np.testing.assert_array_equal(linear[32:96, :112], pixels[:, 16:])
    assert (linear[~expected] == 0).all()


def test_exr_data_window_outside_the_display_window_is_rejected(tmp_path):
    path = tmp_path / "outside.exr"
    write_exr_window(path, radiance(64, 128), W + 10, 0)
    with pytest.raises(PanoramaError, match="lies outside the 256x128 display window"):
        read_panorama(path)


def test_full_data_window_is_not_reported(tmp_path):
    path = tmp_path / "full.exr"
    write_image(path, radiance())
    assert probe(path).data_window is None


def test_read_linear_refuses_integer_images(tmp_path):
    write_image(tmp_path / "eight.png", gradient_rgb())
    with pytest.raises(PanoramaError, match="not a float image"):
        read_linear(tmp_path / "eight.png")
