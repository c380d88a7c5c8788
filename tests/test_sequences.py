"""Camera trajectories: K views of one panorama along a smooth path, each with its absolute
camera and its pose relative to the view before, cross-view-style texts, written as one shard
sample per sequence; a config without sequences writes nothing of them."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
import webdataset as wds
from conftest import run_on_synthetic_panoramas

from puffin4m import pipeline
from puffin4m.engine.config import RenderConfig, load_config
from puffin4m.engine.executor import Executor
from puffin4m.engine.stage import Inputs
from puffin4m.engine.tables import read_table
from puffin4m.geometry.camera import camera_to_world, relative_rotation
from puffin4m.geometry.sampling import sample_sequences
from puffin4m.imaging import synth
from puffin4m.imaging.panorama_io import write_image
from puffin4m.inspect.preview import contact_sheets
from puffin4m.text import formats

SCHEMA = Path(__file__).resolve().parents[1] / "schemas" / "sample.schema.json"
DEG = math.pi / 180.0
CONFIG = """
seed = 2
[pipeline]
chunk_digits = 1
[ingest]
min_height = 64
[render]
width = 64
height = 48
min_views = 4
max_views = 4
sequences = 2
sequence_views = 5
sequence_yaw_step_deg = [10.0, 20.0]
sequence_pitch_step_deg = [-4.0, 4.0]
sequence_roll_step_deg = [-2.0, 2.0]
[split]
heldout_fraction = 0.0
"""


def test_a_trajectory_moves_by_constant_steps_from_a_level_start():
    config = RenderConfig(sequences=3, sequence_views=6, sequence_roll_step_deg=(1.0, 2.0))
    for path in sample_sequences(0, "0123456789abcdef", config):
        assert len(path) == 6 and path[0].roll == 0.0
        assert len({c.vfov for c in path}) == 1 and len({(c.width, c.height) for c in path}) == 1
        yaw_steps = [formats.yaw_offset(a.yaw, b.yaw) for a, b in zip(path, path[1:])]
        pitch_steps = [b.pitch - a.pitch for a, b in zip(path, path[1:])]
        roll_steps = [b.roll - a.roll for a, b in zip(path, path[1:])]
        for steps in (yaw_steps, pitch_steps, roll_steps):
            np.testing.assert_allclose(steps, steps[0], atol=1e-12)
        assert 5 * DEG <= abs(yaw_steps[0]) <= 20 * DEG and 1 * DEG <= roll_steps[0] <= 2 * DEG
    assert sample_sequences(0, "0123456789abcdef", RenderConfig()) == []


def test_relative_rotation_takes_the_current_view_into_the_previous_one():
    config = RenderConfig(sequences=1, sequence_views=3, sequence_roll_step_deg=(3.0, 3.0))
    a, b, _ = sample_sequences(1, "fedcba9876543210", config)[0]
    rel = relative_rotation(a, b)
    np.testing.assert_allclose(a.rotation @ rel, b.rotation, atol=1e-12)
    # a pure yaw turn of a level camera is a rotation about the camera's vertical axis
    level = [camera_to_world(0.0, 0.0, y) for y in (0.3, 0.5)]
    np.testing.assert_allclose(level[0].T @ level[1], camera_to_world(0.0, 0.0, 0.2), atol=1e-12)


@pytest.fixture(scope="module")
def trajectory_run(tmp_path_factory):
    return run_on_synthetic_panoramas(tmp_path_factory, CONFIG, (8, 9))


def test_a_trajectory_sample_reads_back_with_every_view_and_its_relative_pose(trajectory_run):
    jsonschema = pytest.importorskip("jsonschema")
    schema = json.loads(SCHEMA.read_text())
    rows = read_table(trajectory_run / "render" / "sequences.parquet").to_pylist()
    assert len({row["sequence_id"] for row in rows}) == 4 and len(rows) == 20
    urls = [str(p) for p in sorted((trajectory_run / "shards").glob("sequence-*.tar"))]
    samples = list(wds.WebDataset(urls, shardshuffle=False))
    assert len(samples) == 4
    for sample in samples:
        document = json.loads(sample["json"])
        jsonschema.validate(document, schema)
        steps = document["steps"]
        assert sorted(k for k in sample if k.endswith(".jpg")) == [f"{k:02d}.jpg" for k in range(5)]
        assert all(sample[step["image"]][:3] == b"\xff\xd8\xff" for step in steps)  # JPEGs
        for previous, step in zip(steps, steps[1:]):
            a, b = previous["camera"], step["camera"]
            relative = np.reshape(step["relative"]["rotation"], (3, 3))
            r_a = camera_to_world(a["roll"], a["pitch"], a["yaw"])
            r_b = camera_to_world(b["roll"], b["pitch"], b["yaw"])
            np.testing.assert_allclose(r_a @ relative, r_b, atol=1e-9)
            assert step["relative"]["pitch"] == pytest.approx(b["pitch"] - a["pitch"])
            camera, yaw = formats.parse_cross_view_target(step["text"])
            assert camera == tuple(round(b[k], 4) for k in ("roll", "pitch", "vfov"))
            assert yaw == round(formats.wrap_yaw(b["yaw"] - a["yaw"]), 4)
        assert steps[0]["text"] == formats.camera_sentence(
            steps[0]["camera"]["roll"], steps[0]["camera"]["pitch"], steps[0]["camera"]["vfov"]
        )
        np.testing.assert_allclose(
            np.reshape(steps[0]["relative"]["rotation"], (3, 3)), np.eye(3), atol=1e-12
        )


def test_the_preview_has_a_trajectory_sheet(trajectory_run):
    sheets = contact_sheets(trajectory_run, count=10)
    assert "sequences" in sheets and sheets["sequences"].shape[1] > 5 * 64


def test_a_run_without_sequences_writes_none_of_their_files(tmp_path):
    panos = tmp_path / "panoramas"
    panos.mkdir()
    write_image(panos / "room.jpg", synth.to_srgb8(synth.room(512, 8)))
    (tmp_path / "plain.toml").write_text(CONFIG.replace("sequences = 2\n", ""))
    config = load_config(tmp_path / "plain.toml")
    pipeline.run(
        pipeline.context(
            tmp_path / "out", config, executor=Executor("local", 1), inputs=Inputs(panos)
        )
    )
    assert not list((tmp_path / "out").rglob("sequence*"))
