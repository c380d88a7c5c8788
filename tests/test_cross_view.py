"""Cross-view pairs and photography groups from the render stage."""

import math

import numpy as np
import pytest

from puffin4m.engine.config import PipelineConfig, RenderConfig, RunConfig
from puffin4m.engine.stage import Inputs
from puffin4m.engine.tables import read_table
from puffin4m.geometry.sampling import sample_cross_view, sample_photography
from puffin4m.imaging import synth
from puffin4m.imaging.panorama_io import write_image
from puffin4m.pipeline import run_stage
from puffin4m.text import formats

CONFIG = PipelineConfig(
    pipeline=RunConfig(chunk_digits=1),
    render=RenderConfig(
        width=64,
        height=48,
        min_views=4,
        max_views=4,
        cross_view_targets=6,
        photography_groups=2,
        photography_neighbours=5,
    ),
)


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    folder = tmp_path_factory.mktemp("panos")
    for seed in range(3):
        write_image(folder / f"room_{seed}.jpg", synth.to_srgb8(synth.room(256, seed)))
    out = tmp_path_factory.mktemp("out")
    run_stage("ingest", out, CONFIG, inputs=Inputs(folder))
    run_stage("render", out, CONFIG)
    return out


def test_pairs_come_from_one_panorama_with_a_level_initial_view(out):
    pairs = read_table(out / "render" / "cross_view.parquet").to_pylist()
    assert len(pairs) == 3 * 6
    for pair in pairs:
        assert (pair["init_roll"], pair["init_pitch"], pair["init_yaw"]) == (0.0, 0.0, 0.0)
        assert pair["pair_id"].startswith(pair["pano_id"]) and "." not in pair["pair_id"]
        chunk = f"chunks/{pair['pano_id'][:1]}/"
        assert pair["init_file"].startswith(chunk) and pair["file"].startswith(chunk)
        assert (out / "render" / pair["init_file"]).is_file()
        assert 0.0 <= pair["yaw_deviation"] < 2 * math.pi
        assert pair["yaw_deviation"] == pytest.approx(
            formats.wrap_yaw(pair["yaw"] - pair["init_yaw"])
        )
        numbers, deviation = formats.parse_cross_view_target(
            formats.cross_view_target(
                pair["roll"], pair["pitch"], pair["vfov"], pair["yaw_deviation"]
            )
        )
        assert numbers == pytest.approx((pair["roll"], pair["pitch"], pair["vfov"]), abs=5e-5)
        assert deviation == pytest.approx(pair["yaw_deviation"], abs=5e-5)
    assert len({p["init_file"] for p in pairs}) == 3  # one initial view per panorama


def test_yaw_deviation_wraps_across_the_meridian():
    assert formats.yaw_deviation(6.0, 0.5) == pytest.approx(0.5 + 2 * math.pi - 6.0)
    assert formats.yaw_deviation(0.5, 6.0) == pytest.approx(5.5)
    assert formats.yaw_deviation(1.0, 1.0) == 0.0


def test_photography_offsets_are_differences_of_the_stored_cameras(out):
    members = read_table(out / "render" / "photography.parquet").to_pylist()
    groups = {}
    for row in members:
        groups.setdefault(row["group_id"], []).append(row)
    assert len(groups) == 3 * 2 and all(len(g) == 6 for g in groups.values())
    limit = math.radians(20) + 1e-12
    for group in groups.values():
        initial = next(r for r in group if r["member"] == 0)
        assert initial["roll"] == 0.0 and abs(initial["pitch"]) <= limit
        for row in group:
            assert row["pitch_offset"] == pytest.approx(row["pitch"] - initial["pitch"])
            turned = math.remainder(row["yaw"] - initial["yaw"], 2 * math.pi)
            assert row["yaw_offset"] == pytest.approx(turned)
            assert abs(row["pitch_offset"]) <= limit and abs(row["yaw_offset"]) <= limit
            assert (row["vfov"], row["roll"]) == (initial["vfov"], 0.0)


def test_pair_and_group_cameras_are_seeded_per_panorama_and_purpose():
    settings = CONFIG.render
    assert sample_cross_view(0, "ab" * 8, settings) == sample_cross_view(0, "ab" * 8, settings)
    assert sample_cross_view(0, "ab" * 8, settings) != sample_cross_view(0, "ac" * 8, settings)
    groups = sample_photography(0, "ab" * 8, settings)
    assert len(groups) == 2 and all(len(g) == 6 for g in groups)
    assert sample_cross_view(0, "ab" * 8, RenderConfig(cross_view_targets=0)) == []


def test_status_counts_pairs_and_groups(out):
    status = read_table(out / "render" / "status.parquet").to_pylist()
    assert all((r["pairs"], r["groups"], r["sets_invalid"]) == (6, 2, 0) for r in status)
    views = np.array([r["views"] for r in status])
    assert np.all(views == 4)
