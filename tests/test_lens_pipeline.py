"""Lens distortion through the pipeline: sampled lenses within their limits, labels with the
lens columns, the extended camera sentence, lens-aware camera maps in the shards and in the
perspective-field stage, distortion terms, and preview tiles with the curved horizon."""

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
import webdataset as wds
from conftest import cli, run_on_synthetic_panoramas

from puffin4m.engine.config import RenderConfig, load_config
from puffin4m.engine.errors import ConfigError
from puffin4m.engine.tables import read_table
from puffin4m.geometry.camera import corner_distortion, gravity_in_camera, k1_hat_limits, undistort
from puffin4m.geometry.perspective_fields import camera_map, horizon_polylines, perspective_field
from puffin4m.geometry.sampling import check_lenses, sample_cameras
from puffin4m.geometry.terms import load_vocabulary
from puffin4m.imaging import synth
from puffin4m.imaging.panorama_io import write_image
from puffin4m.inspect.preview import read_rgb, view_tile, write_sheets
from puffin4m.inspect.report import camera_section, gather, render_html
from puffin4m.outputs.reader import camera_map_from_sample
from puffin4m.text import formats as texts

LENS_COLUMNS = ("lens", "k1", "corner_distortion", "distortion_term")
SCHEMA = Path(__file__).resolve().parents[1] / "schemas" / "sample.schema.json"
LENSES = ("pinhole", "simple_radial", "simple_divisional")
CONFIG = """
seed = 3
[pipeline]
chunk_digits = 1
[ingest]
min_height = 64
[render]
width = 96
height = 64
min_views = 6
max_views = 6
lens_models = ["pinhole", "simple_radial", "simple_divisional"]
lens_weights = [1.0, 2.0, 2.0]
k1_hat = [-0.3, 0.3]
[perspective_field]
store = true
dtype = "float32"
[split]
heldout_fraction = 0.0
[shards]
with_camera_maps = true
map_dtype = "float32"
"""


def test_a_pinhole_only_config_samples_the_cameras_it_always_did():
    plain = sample_cameras(0, "0123456789abcdef", 4096, RenderConfig())
    assert all(c.lens == "pinhole" and c.k1 == 0.0 for c in plain)
    with_default_lens = RenderConfig(
        lens_models=("pinhole",), lens_weights=(3.0,), k1_hat=(-0.1, 0.1)
    )
    assert sample_cameras(0, "0123456789abcdef", 4096, with_default_lens) == plain


def test_sampled_lenses_stay_within_their_limits_and_the_configured_range():
    config = RenderConfig(
        width=768, height=432, lens_models=LENSES, lens_weights=(1, 1, 1), k1_hat=(-0.3, 0.3)
    )
    cameras = [c for pano in range(20) for c in sample_cameras(1, f"{pano:016x}", 4096, config)]
    assert {c.lens for c in cameras} == set(LENSES)
    for camera in cameras:
        if camera.lens == "pinhole":
            assert camera.k1 == 0.0
            continue
        k1_hat = camera.k1 * (camera.height / camera.focal) ** 2
        low, high = k1_hat_limits(camera.lens, 768, 432)
        assert max(-0.3, low) - 1e-12 <= k1_hat <= min(0.3, high) + 1e-12
        camera.camera_rays()  # every pixel has a ray


def test_lens_settings_are_validated():
    with pytest.raises(ConfigError, match="unknown"):
        check_lenses(RenderConfig(lens_models=("fisheye",), lens_weights=(1.0,)))
    with pytest.raises(ValueError, match="one weight"):
        RenderConfig(lens_models=("pinhole", "simple_radial"), lens_weights=(1.0,))
    limits = RenderConfig(lens_models=("simple_radial",), lens_weights=(1.0,), k1_hat=(-0.9, -0.5))
    with pytest.raises(ConfigError, match="outside the simple_radial limits"):
        check_lenses(limits)
    check_lenses(RenderConfig(lens_models=LENSES, lens_weights=(1, 1, 1)))


def test_distortion_terms_follow_the_corner_distortion():
    words = load_vocabulary("paper")
    assert words.distortion_term(0.0) == "no visible distortion"
    assert words.distortion_term(-0.03) == "slight barrel distortion"
    assert words.distortion_term(-0.05) == "slight barrel distortion"  # [-5, -1)
    assert words.distortion_term(-0.06) == "strong barrel distortion"
    assert words.distortion_term(-0.4) == "fisheye-like distortion"
    assert words.distortion_term(0.02) == "slight pincushion distortion"
    assert words.distortion_term(2.0) == "strong pincushion distortion"  # past the table
    assert load_vocabulary("content").distortion_term(-0.2) == "fisheye-like distortion"


def test_a_vocabulary_without_distortion_terms_says_so(tmp_path):
    path = tmp_path / "angles_only.toml"
    text = (
        Path(__file__).resolve().parents[1] / "puffin4m" / "data" / "terms" / "paper.toml"
    ).read_text()
    path.write_text(text[: text.index("# Lens distortion")])
    with pytest.raises(ValueError, match="no distortion terms"):
        load_vocabulary(str(path)).distortion_term(-0.1)


def test_the_camera_sentence_of_a_distorted_view_adds_the_lens_and_a_pinhole_keeps_its_own():
    assert texts.camera_text(0.1745, 0.3491, 1.0472) == (
        "The camera parameters (roll, pitch, and field-of-view) are: 0.1745, 0.3491, 1.0472."
    )
    text = texts.camera_text(0.1745, 0.3491, 1.0472, "simple_radial", -0.15)
    assert text == (
        "The lens distortion (model and k1) is: simple_radial, -0.1500. The camera parameters "
        "(roll, pitch, and field-of-view) are: 0.1745, 0.3491, 1.0472."
    )
    assert texts.parse_camera_sentence(text) == (0.1745, 0.3491, 1.0472)
    assert texts.parse_lens_sentence(text) == ("simple_radial", -0.15)
    assert texts.parse_lens_sentence(texts.camera_sentence(0.1, 0.2, 0.3)) == ("pinhole", 0.0)


def puffin_parse_camera_params(text: str) -> tuple[float, float, float]:
    """Puffin's `parse_camera_params` in its 'base' mode, copied faithfully
    (KangLiao929/Puffin, scripts/camera/utils/text.py at 6a0ae61b5e79caa1d2119a31311ece7170022cc7):
    the three numbers after `are:` at the end of the text."""
    pat_base = re.compile(
        r"are:\s*([+-]?\d+(?:\.\d+)?)\s*,\s*"
        r"([+-]?\d+(?:\.\d+)?)\s*,\s*"
        r"([+-]?\d+(?:\.\d+)?)[\.\s]*$"
    )
    m = pat_base.search(text)
    if not m:
        raise ValueError("No camera parameters found using mode 'base'.")
    return float(m.group(1)), float(m.group(2)), float(m.group(3))


def test_puffins_parser_reads_the_camera_numbers_of_a_distorted_view():
    for lens, k1 in (("pinhole", 0.0), ("simple_radial", -0.15), ("simple_divisional", 0.2)):
        text = "A room with a window. " + texts.camera_text(0.1745, -0.3491, 1.0472, lens, k1)
        assert puffin_parse_camera_params(text) == (0.1745, -0.3491, 1.0472)


@pytest.fixture(scope="module")
def distorted_run(tmp_path_factory):
    return run_on_synthetic_panoramas(tmp_path_factory, CONFIG, (4, 5))


def test_labels_carry_the_lens_and_its_terms(distorted_run):
    labels = read_table(distorted_run / "render" / "labels.parquet").to_pylist()
    assert len(labels) == 12 and {row["lens"] for row in labels} == set(LENSES)
    words = load_vocabulary("paper")
    for row in labels:
        corner = corner_distortion(
            row["lens"], row["k1"], row["width"], row["height"], row["focal"]
        )
        assert row["corner_distortion"] == pytest.approx(corner)
        assert row["distortion_term"] == words.distortion_term(corner)
        assert (row["k1"] == 0.0) == (row["lens"] == "pinhole")


def test_distorted_shards_read_back_with_lens_maps_and_sentences(distorted_run):
    jsonschema = pytest.importorskip("jsonschema")
    schema = json.loads(SCHEMA.read_text())
    urls = [str(p) for p in sorted((distorted_run / "shards").glob("single-*.tar"))]
    lenses = set()
    for sample in wds.WebDataset(urls, shardshuffle=False).decode("rgb"):
        document = sample["json"]
        jsonschema.validate(document, schema)
        camera = document["camera"]
        lens, k1 = camera["lens"]["model"], camera["lens"]["k1"]
        lenses.add(lens)
        sentence = document["texts"]["camera_sentence"]
        assert texts.parse_lens_sentence(sentence) == (lens, round(k1, 4))
        assert ("lens distortion" in sentence) == (lens != "pinhole")
        assert document["terms"]["distortion"]
        expected = camera_map(
            camera["roll"],
            camera["pitch"],
            camera["vfov"],
            camera["width"],
            camera["height"],
            dtype=np.float32,
            lens=lens,
            k1=k1,
        )
        np.testing.assert_array_equal(sample["camera.npy"], expected)
        np.testing.assert_array_equal(camera_map_from_sample(sample), expected)
        stored = distorted_run / "perspective_field" / "chunks"
        [map_file] = stored.glob(f"*/{document['view_id']}.npy")
        np.testing.assert_array_equal(np.load(map_file), expected)
    assert lenses == set(LENSES)


def test_distorted_horizon_runs_along_latitude_zero():
    """Every point of the drawn horizon looks along a ray of latitude 0, and through a barrel
    lens the horizon bends away from the pinhole's straight line."""
    roll, pitch, vfov, width, height = 0.2, 0.35, math.radians(90), 96, 64
    focal = height / (2 * math.tan(vfov / 2))
    k1 = -0.15 * (focal / height) ** 2
    [line] = horizon_polylines(roll, pitch, vfov, width, height, "simple_radial", k1)
    assert len(line) > 50 and np.all((line >= -0.5) & (line <= (width - 0.5, height - 0.5)))
    points, valid = undistort((line - (width / 2, height / 2)) / focal, "simple_radial", k1)
    rays = np.concatenate([points, np.ones((len(points), 1))], axis=1)
    latitude = np.arcsin(rays @ gravity_in_camera(roll, pitch) / np.linalg.norm(rays, axis=1))
    assert valid.all() and np.abs(latitude).max() < 1e-12
    [straight] = horizon_polylines(roll, pitch, vfov, width, height)
    along = (straight[1] - straight[0]) / np.linalg.norm(straight[1] - straight[0])
    offset = (line - straight[0]) @ np.array([-along[1], along[0]])  # signed distance
    assert np.ptp(offset) > 1.0  # pixels: bent, not only moved


def test_preview_tiles_and_sheets_of_distorted_crops(distorted_run, tmp_path):
    labels = read_table(distorted_run / "render" / "labels.parquet").to_pylist()
    row = next(r for r in labels if r["lens"] != "pinhole")
    tile = view_tile(read_rgb(distorted_run / "render" / row["file"]), row)
    plain = view_tile(
        read_rgb(distorted_run / "render" / row["file"]), {**row, "lens": None, "k1": 0.0}
    )
    assert tile.shape[0] > plain.shape[0]  # two more lines: the lens and its term
    written = write_sheets(distorted_run, tmp_path / "sheet.jpg", count=12)
    assert written and read_rgb(written[0]).shape[0] > 256


def test_the_report_shows_the_lenses_of_a_distorted_run_only(distorted_run, tmp_path):
    (tmp_path / "lens.toml").write_text(CONFIG)
    config = load_config(tmp_path / "lens.toml")
    labels = read_table(distorted_run / "render" / "labels.parquet").to_pylist()
    lenses = camera_section(labels, config)["lenses"]
    assert lenses["plots"].startswith("data:image/png;base64,") and lenses["k1_hat"] == (-0.3, 0.3)
    pinhole = [{k: v for k, v in row.items() if k not in LENS_COLUMNS} for row in labels]
    assert camera_section(pinhole, config)["lenses"] is None
    html = render_html(gather(distorted_run, config, count=4))
    assert "lens models, k1_hat histograms and distortion terms" in html


def test_the_puffin_export_of_distorted_views_carries_their_lens(distorted_run, tmp_path):
    torch = pytest.importorskip("torch")
    result = cli(
        "export",
        "--layout",
        "puffin",
        distorted_run,
        tmp_path / "puffin",
    )
    assert result.returncode == 0, result.stderr
    labels = {
        row["view_id"]: row
        for row in read_table(distorted_run / "render" / "labels.parquet").to_pylist()
    }
    for record in json.loads((tmp_path / "puffin" / "summary.json").read_text()):
        row = labels[Path(record["image"]).stem]
        caption = json.loads(
            (tmp_path / "puffin" / "cap_folder" / record["annotation"]).read_text()
        )
        assert texts.parse_lens_sentence(caption["caption"]) == (row["lens"], round(row["k1"], 4))
        field = torch.load(tmp_path / "puffin" / "cam_folder" / record["camera"]).numpy()
        expected = perspective_field(
            row["roll"],
            row["pitch"],
            row["vfov"],
            row["width"],
            row["height"],
            row["lens"],
            row["k1"],
        )
        np.testing.assert_allclose(field, expected, atol=1e-6)


def test_an_unknown_lens_is_one_error_line(tmp_path):
    panos = tmp_path / "panoramas"
    panos.mkdir()
    write_image(panos / "room.jpg", synth.to_srgb8(synth.room(256, 1)))
    (tmp_path / "bad.toml").write_text(CONFIG.replace('"simple_divisional"]', '"fisheye"]'))
    result = cli(
        "run",
        "--pano-dir",
        panos,
        "--out",
        tmp_path / "out",
        "--config",
        tmp_path / "bad.toml",
    )
    assert result.returncode == 2
    assert result.stderr.strip().splitlines()[-1].startswith("Error: render.lens_models: unknown")
    assert not (tmp_path / "out").exists()  # refused before any stage ran
