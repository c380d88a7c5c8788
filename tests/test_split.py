"""The held-out split: perceptual hashes, near-duplicate groups, seeded sides, the stage."""

import cv2
import numpy as np
import pytest

from puffin4m.engine.config import PipelineConfig, SplitConfig
from puffin4m.engine.layout import Layout
from puffin4m.engine.stage import Inputs
from puffin4m.imaging.panorama_io import write_image
from puffin4m.pipeline import run_stage
from puffin4m.stages import split
from puffin4m.stages import split as split_stage


def scene(seed: int, width: int = 256) -> np.ndarray:
    """A smooth random RGB panorama (coarse noise, upsampled)."""
    coarse = np.random.default_rng(seed).uniform(0, 255, (6, 12, 3)).astype(np.float32)
    return (
        cv2.resize(coarse, (width, width // 2), interpolation=cv2.INTER_CUBIC)
        .clip(0, 255)
        .astype(np.uint8)
    )


def bits_apart(a: np.ndarray, b: np.ndarray) -> int:
    return int(
        split.hamming_distances(
            np.array([split.perceptual_hash(a)], np.uint64),
            np.array([split.perceptual_hash(b)], np.uint64),
        )[0, 0]
    )


def test_phash_sees_through_resizing_compression_and_exposure():
    image = scene(1, 1024)
    smaller = cv2.resize(image, (512, 256), interpolation=cv2.INTER_AREA)
    jpeg = cv2.imdecode(cv2.imencode(".jpg", smaller, [cv2.IMWRITE_JPEG_QUALITY, 40])[1], 1)
    brighter = np.clip(image * 1.2 + 10, 0, 255).astype(np.uint8)
    assert bits_apart(image, jpeg) <= 4
    assert bits_apart(image, brighter) <= 4
    assert min(bits_apart(image, scene(seed)) for seed in range(2, 8)) > 12


def test_hamming_distances():
    a = np.array([0, 0b1011, 2**64 - 1], np.uint64)
    np.testing.assert_array_equal(
        split.hamming_distances(a, a), [[0, 3, 64], [3, 0, 61], [64, 61, 0]]
    )


def test_near_duplicate_pairs_across_row_blocks():
    hashes = np.random.default_rng(0).integers(0, 2**63, 1500, dtype=np.int64).astype(np.uint64)
    hashes[1200] = hashes[3] ^ np.uint64(0b101)  # 2 bits from item 3, in another row block
    first, second = split.near_duplicate_pairs(hashes, 2)
    assert list(zip(first, second)) == [(3, 1200)]
    assert len(split.near_duplicate_pairs(hashes[:0], 8)[0]) == 0


def test_connected_components_label_the_smallest_member():
    labels = split.connected_components(7, np.array([5, 5, 3, 6]), np.array([0, 2, 4, 2]))
    np.testing.assert_array_equal(labels, [0, 1, 0, 3, 3, 0, 0])


def ids(count: int) -> list[str]:
    return [f"{i * 2654435761 % 2**64:016x}" for i in range(1, count + 1)]


def test_sides_follow_the_seeded_hash_and_fraction():
    pano_ids = ids(2000)
    hashes = [i * 0x9E3779B97F4A7C15 % 2**64 for i in range(1, 2001)]  # all far apart
    sides = split.assign_split(pano_ids, hashes, seed=3, heldout_fraction=0.1, max_bits=0)
    held = {pano_id for pano_id, (_, side) in zip(pano_ids, sides) if side == split.HELDOUT}
    assert 0.08 < len(held) / 2000 < 0.12
    assert all(group == pano_id for pano_id, (group, _) in zip(pano_ids, sides))
    # the same decision whatever the order, and for a panorama whatever else is there
    reordered = split.assign_split(pano_ids[::-1], hashes[::-1], 3, 0.1, 0)
    assert reordered[::-1] == sides
    assert split.assign_split(pano_ids[:100], hashes[:100], 3, 0.1, 0) == sides[:100]
    other_seed = split.assign_split(pano_ids, hashes, 4, 0.1, 0)
    assert other_seed != sides
    assert {s for _, s in split.assign_split(pano_ids, hashes, 3, 0.0, 0)} == {split.TRAIN}
    assert {s for _, s in split.assign_split(pano_ids, hashes, 3, 1.0, 0)} == {split.HELDOUT}


def side_of(group: str, seed: int, fraction: float) -> str:
    return split.HELDOUT if split.heldout_score(seed, group) < fraction else split.TRAIN


def test_near_duplicates_share_the_side_of_their_smallest_id():
    pano_ids = ids(600)
    hashes = [i * 0x9E3779B97F4A7C15 % 2**64 for i in range(1, 601)]
    for k in range(0, 600, 3):
        hashes[k + 1] = hashes[k] ^ 0b11  # 2 bits from k
        hashes[k + 2] = hashes[k + 1] ^ 0b1100  # 4 bits from k: joined through k + 1
    sides = split.assign_split(pano_ids, hashes, seed=0, heldout_fraction=0.5, max_bits=2)
    for k in range(0, 600, 3):
        group = min(pano_ids[k : k + 3])
        assert sides[k : k + 3] == [(group, side_of(group, 0, 0.5))] * 3
    assert {side for _, side in sides} == {split.HELDOUT, split.TRAIN}


def test_a_panorama_without_hash_is_its_own_group():
    pano_ids = ids(3)
    sides = split.assign_split(pano_ids, [7, None, 7], seed=0, heldout_fraction=0.5, max_bits=0)
    assert sides[1] == (pano_ids[1], side_of(pano_ids[1], 0, 0.5))
    assert sides[0][0] == sides[2][0] == min(pano_ids[0], pano_ids[2])


@pytest.fixture
def ingested(tmp_path):
    """Six panoramas, one of them also saved as a re-encoded near duplicate."""
    folder = tmp_path / "panos"
    for seed in range(6):
        write_image(folder / f"pano_{seed}.png", scene(seed))
    write_image(folder / "pano_0_copy.jpg", scene(0), quality=60)
    out = tmp_path / "out"
    config = PipelineConfig(split=SplitConfig(heldout_fraction=0.5))
    run_stage("ingest", out, config, inputs=Inputs(folder))
    return out, config


def test_split_stage_groups_near_duplicates_and_partitions(ingested):
    out, config = ingested
    summary = run_stage("split", out, config)
    assert summary["panoramas"] == 7 and summary["near_duplicates"] == 1
    table = split_stage.tables.read_table(Layout(out).split_table).to_pylist()
    paths = {item.pano_id: item.path for item in Layout(out).panoramas()}
    originals = {paths[r["pano_id"]].rsplit("/", 1)[-1]: r for r in table}
    pair = originals["pano_0.png"], originals["pano_0_copy.jpg"]
    assert pair[0]["group"] == pair[1]["group"] == min(r["pano_id"] for r in pair)
    assert pair[0]["split"] == pair[1]["split"]
    heldout, train = Layout(out).heldout_ids(), Layout(out).train_ids()
    assert heldout and train and not heldout & train
    assert heldout | train == set(paths)


def test_split_stage_rerun_reuses_hashes_and_is_identical(ingested, monkeypatch):
    out, config = ingested
    run_stage("split", out, config)
    first = Layout(out).split_table.read_bytes()
    monkeypatch.setattr(
        split_stage,
        "read_panorama",
        lambda *args: pytest.fail("a known panorama was decoded again"),
    )
    run_stage("split", out, config)
    assert Layout(out).split_table.read_bytes() == first


def test_ids_without_a_split_say_what_to_run(tmp_path):
    with pytest.raises(FileNotFoundError, match="puffin4m split"):
        Layout(tmp_path).heldout_ids()
