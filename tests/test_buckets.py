"""Size buckets: single views drawn in the configured sizes by weight, each with the focal
length and principal point of its own size, and sharded per size so that a loader batches by
size; a config without buckets samples and shards as it always did."""

import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import webdataset as wds
from conftest import run_on_synthetic_panoramas

from puffin4m.engine.config import RenderConfig, load_config
from puffin4m.engine.tables import read_table
from puffin4m.geometry.camera import focal_from_vfov
from puffin4m.geometry.sampling import sample_cameras
from puffin4m.inspect.report import camera_section, gather, render_html
from puffin4m.outputs.reader import camera_map_from_sample

SCHEMA = Path(__file__).resolve().parents[1] / "schemas" / "sample.schema.json"
SIZES = ((96, 64), (64, 96), (80, 80))
CONFIG = """
seed = 5
[pipeline]
chunk_digits = 1
[ingest]
min_height = 64
[render]
width = 80
height = 80
min_views = 12
max_views = 12
sizes = [[96, 64], [64, 96], [80, 80]]
size_weights = [2.0, 1.0, 1.0]
[split]
heldout_fraction = 0.0
[shards]
max_samples = 4
with_camera_maps = true
map_dtype = "float32"
"""


def test_sizes_are_drawn_by_weight_and_an_unbucketed_config_is_unchanged():
    config = RenderConfig(sizes=SIZES, size_weights=(2.0, 1.0, 1.0))
    cameras = [c for pano in range(40) for c in sample_cameras(0, f"{pano:016x}", 4096, config)]
    shares = Counter((c.width, c.height) for c in cameras)
    assert set(shares) == set(SIZES)
    assert shares[(96, 64)] / len(cameras) == pytest.approx(0.5, abs=0.05)
    plain = sample_cameras(0, "0123456789abcdef", 4096, RenderConfig())
    assert (
        sample_cameras(0, "0123456789abcdef", 4096, RenderConfig(sizes=(), size_weights=()))
        == plain
    )
    one = sample_cameras(
        0, "0123456789abcdef", 4096, RenderConfig(sizes=((640, 480),), size_weights=(1,))
    )
    assert [(c.roll, c.vfov) for c in one] == [(c.roll, c.vfov) for c in plain]
    assert {(c.width, c.height) for c in one} == {(640, 480)}


def test_size_settings_are_validated():
    with pytest.raises(ValueError, match="one weight"):
        RenderConfig(sizes=((640, 480),), size_weights=())
    with pytest.raises(ValueError, match="pairs of positive integers"):
        RenderConfig(sizes=((640,),), size_weights=(1.0,))
    with pytest.raises(ValueError, match="each size once"):
        RenderConfig(sizes=((64, 64), (64, 64)), size_weights=(1.0, 1.0))


@pytest.fixture(scope="module")
def bucketed_run(tmp_path_factory):
    return run_on_synthetic_panoramas(tmp_path_factory, CONFIG, (6, 7))


def test_a_bucketed_run_reads_back_by_size(bucketed_run):
    jsonschema = pytest.importorskip("jsonschema")
    schema = json.loads(SCHEMA.read_text())
    labels = read_table(bucketed_run / "render" / "labels.parquet").to_pylist()
    by_size = Counter((row["width"], row["height"]) for row in labels)
    assert sum(by_size.values()) == 24 and len(by_size) == 3
    folder = bucketed_run / "shards"
    assert not list(folder.glob("single-*.tar"))
    for width, height in SIZES:
        urls = [str(p) for p in sorted(folder.glob(f"single_{width}x{height}-*.tar"))]
        samples = list(wds.WebDataset(urls, shardshuffle=False).decode("rgb"))
        assert len(samples) == by_size[(width, height)]
        for sample in samples:
            camera = sample["json"]["camera"]
            jsonschema.validate(sample["json"], schema)
            assert sample["jpg"].shape == (height, width, 3)
            assert (camera["width"], camera["height"]) == (width, height)
            assert (camera["cx"], camera["cy"]) == (width / 2, height / 2)
            assert camera["focal"] == pytest.approx(float(focal_from_vfov(camera["vfov"], height)))
            assert sample["camera.npy"].shape == (3, height, width)
            np.testing.assert_array_equal(sample["camera.npy"], camera_map_from_sample(sample))
        index = json.loads((folder / f"single_{width}x{height}.wids.json").read_text())
        assert sum(s["nsamples"] for s in index["shardlist"]) == by_size[(width, height)]
    assert {p.name for p in folder.glob("cross_view-*.tar")}  # the other tasks keep one group


def test_the_report_counts_the_size_buckets(bucketed_run, tmp_path):
    (tmp_path / "buckets.toml").write_text(CONFIG)
    config = load_config(tmp_path / "buckets.toml")
    labels = read_table(bucketed_run / "render" / "labels.parquet").to_pylist()
    sizes = camera_section(labels, config)["sizes"]
    assert [s["size"] for s in sizes] == ["96x64", "64x96", "80x80"]
    assert sum(s["views"] for s in sizes) == 24 and sizes[0]["expected"] == 12.0
    assert "96x64" in render_html(gather(bucketed_run, config, count=4))
