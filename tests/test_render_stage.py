"""The render stage: labels agree with the crops and the conventions; missing pixels; one decode."""

import math

import numpy as np
import pytest

from puffin4m.engine.config import PipelineConfig, RenderConfig, RunConfig
from puffin4m.engine.stage import Inputs
from puffin4m.engine.tables import read_table
from puffin4m.geometry.camera import focal_from_vfov
from puffin4m.geometry.sampling import crop_count, panorama_settings, sample_cameras
from puffin4m.geometry.terms import photographic_terms
from puffin4m.imaging import synth
from puffin4m.imaging.panorama_io import write_image
from puffin4m.pipeline import run_stage
from puffin4m.stages import render

CONFIG = PipelineConfig(
    pipeline=RunConfig(chunk_digits=1),
    render=RenderConfig(width=64, height=48, min_views=12, max_views=12),
)


def render_folder(folder, out, config=CONFIG):
    run_stage("ingest", out, config, inputs=Inputs(folder))
    return run_stage("render", out, config)


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    folder = tmp_path_factory.mktemp("panos")
    write_image(folder / "room.jpg", synth.to_srgb8(synth.room(512, 1)))
    rgba = np.dstack([synth.to_srgb8(synth.room(512, 2)), np.full((256, 512), 255, np.uint8)])
    rgba[128:, :, 3] = 0  # the whole lower hemisphere is missing
    write_image(folder / "holey.png", rgba)
    out = tmp_path_factory.mktemp("out")
    summary = render_folder(folder, out)
    return out, summary


def test_labels_follow_the_conventions(rendered):
    out, _ = rendered
    labels = read_table(out / "render" / "labels.parquet").to_pylist()
    assert labels
    for row in labels:
        assert "." not in row["view_id"] and row["view_id"].startswith(row["pano_id"])
        assert -math.pi / 4 <= row["roll"] <= math.pi / 4
        assert -math.pi / 4 <= row["pitch"] <= math.pi / 4
        assert math.radians(20) <= row["vfov"] <= math.radians(105)
        assert 0 <= row["yaw"] < 2 * math.pi
        assert row["focal"] == pytest.approx(focal_from_vfov(row["vfov"], 48))
        assert row["upsampling_factor"] == pytest.approx(256 / (math.pi * row["focal"]))
        terms = photographic_terms(row["roll"], row["pitch"], row["vfov"])
        assert (row["roll_term"], row["pitch_term"], row["vfov_term"]) == tuple(terms.values())
        assert (out / "render" / row["file"]).read_bytes()[:2] == b"\xff\xd8"


def test_views_with_missing_pixels_are_counted_not_written(rendered):
    out, summary = rendered
    status = {
        r["path"].split("/")[-1]: r
        for r in read_table(out / "render" / "status.parquet").to_pylist()
    }
    holey = status["holey.png"]
    assert holey["views_invalid"] > 0 and holey["views"] + holey["views_invalid"] == 12
    assert status["room.jpg"]["views_invalid"] == 0 and status["room.jpg"]["views"] == 12
    labels = read_table(out / "render" / "labels.parquet").to_pylist()
    assert all(r["invalid_fraction"] <= 0.01 for r in labels)
    assert summary["views_invalid"] == holey["views_invalid"]


def test_dark_scenes_are_not_invalid(tmp_path):
    write_image(tmp_path / "night.png", np.zeros((128, 256, 3), np.uint8))
    summary = render_folder(tmp_path, tmp_path / "out")
    assert summary["views"] == 12 and summary["views_invalid"] == 0


def test_each_panorama_is_decoded_once(tmp_path, monkeypatch):
    write_image(tmp_path / "a.jpg", synth.to_srgb8(synth.outdoor(256, 0)))
    calls = []
    original = render.read_panorama
    monkeypatch.setattr(
        render, "read_panorama", lambda *a, **k: (calls.append(a[0]), original(*a, **k))[1]
    )
    render_folder(tmp_path, tmp_path / "out")
    assert len(calls) == 1


def test_cameras_depend_on_content_and_seed_only():
    settings = RenderConfig()
    a = sample_cameras(0, "00ff00ff00ff00ff", 4096, settings)
    assert a == sample_cameras(0, "00ff00ff00ff00ff", 4096, settings)
    assert a != sample_cameras(1, "00ff00ff00ff00ff", 4096, settings)
    assert a != sample_cameras(0, "00ff00ff00ff00fe", 4096, settings)


@pytest.mark.parametrize(
    "width, expected", [(512, 4), (2048, 10), (4096, 20), (8192, 40), (16384, 40)]
)
def test_crop_count_grows_with_resolution(width, expected):
    assert crop_count(width, RenderConfig()) == expected


@pytest.mark.parametrize("pano_width", [1024, 2048, 4096])
def test_no_view_magnifies_its_panorama_more_than_max_magnification(pano_width):
    settings = panorama_settings(pano_width // 2, RenderConfig())
    cameras = sample_cameras(0, "00ff00ff00ff00ff", pano_width, settings)
    factors = [c.upsampling_factor(pano_width // 2) for c in cameras]
    assert min(factors) >= 1 / 2.0 - 1e-9 and len(cameras) == crop_count(pano_width, settings)
    assert settings.vfov_deg[1] == 105.0


def test_the_vfov_range_narrows_only_where_needed():
    assert panorama_settings(4096, RenderConfig()) == RenderConfig()  # 8192 x 4096
    low = panorama_settings(512, RenderConfig()).vfov_deg[0]  # 1024 x 512
    assert abs(low - math.degrees(2 * math.atan(math.pi * 512 / (2 * 2.0 * 512)))) < 1e-9


def test_panoramas_too_small_for_any_view_are_skipped_with_the_reason(tmp_path):
    folder = tmp_path / "panos"
    folder.mkdir()
    write_image(folder / "tiny.png", synth.to_srgb8(synth.room(256)))  # 256 x 128
    config = PipelineConfig(render=RenderConfig(width=512, height=512))
    render_folder(folder, tmp_path / "out", config)
    (row,) = read_table(tmp_path / "out" / "render" / "status.parquet").to_pylist()
    assert row["status"] == "skipped" and "render.max_magnification" in row["reason"]


def test_status_records_the_vfov_range_sampled(rendered):
    status = read_table(rendered[0] / "render" / "status.parquet").to_pylist()
    ok = [row for row in status if row["status"] == "ok"]
    assert ok and all(row["vfov_min"] >= math.radians(20.0) for row in ok)


def test_rerun_skips_done_chunks(rendered):
    out, _ = rendered
    assert run_stage("render", out, CONFIG)["chunks_run"] == 0


def test_tilted_panoramas_are_rendered_upright_through_their_alignment(tmp_path):
    """Labels are world-frame cameras: a tilted capture, aligned, gives the crops of the upright
    scene (one resampling of the captured file through R_align)."""
    from puffin4m.geometry import camera as cam
    from puffin4m.imaging.panorama_io import PanoramaLimits, read_panorama
    from puffin4m.imaging.renderer import render_views

    tilt = cam.camera_to_world(math.radians(12), math.radians(-9))
    write_image(tmp_path / "tilted.png", synth.to_srgb8(synth.room(1024, 5, tilt=tilt)))
    upright = synth.to_srgb8(synth.room(1024, 5))
    config = PipelineConfig(
        pipeline=RunConfig(chunk_digits=1),
        render=RenderConfig(width=96, height=96, min_views=6, max_views=6),
    )
    out = tmp_path / "out"
    run_stage("ingest", out, config, inputs=Inputs(tmp_path))
    assert run_stage("align", out, config)["panoramas"] == {"ok": 1}
    run_stage("render", out, config)
    labels = read_table(out / "render" / "labels.parquet").to_pylist()
    any_image = PanoramaLimits(min_height=1, aspect_slack=10**6)
    errors = []
    for row in labels:
        crop = read_panorama(out / "render" / row["file"], any_image).rgb.astype(float)
        camera = render.camera_from_label(row)
        (expected,) = render_views(upright.copy(), [camera])
        (as_captured,) = render_views(synth.to_srgb8(synth.room(1024, 5, tilt=tilt)), [camera])
        errors.append([np.abs(crop - other).mean() for other in (expected, as_captured)])
    aligned, captured = np.array(errors).T
    assert np.all(aligned < captured)  # every crop is closer to the upright scene
    assert aligned.mean() < 0.4 * captured.mean()
