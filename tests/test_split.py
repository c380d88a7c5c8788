"""The held-out split: near-duplicate signatures, near-duplicate groups, seeded sides, the stage."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from puffin4m.engine.config import PipelineConfig, SplitConfig
from puffin4m.engine.layout import Layout
from puffin4m.engine.stage import Inputs
from puffin4m.imaging.panorama_io import read_panorama, write_image
from puffin4m.pipeline import run_stage
from puffin4m.stages import split
from puffin4m.stages import split as split_stage

SHARED = Path(__file__).resolve().parents[2] / "shared" / "panoramas"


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
            np.array([split.panorama_signature(a)], np.uint64),
            np.array([split.panorama_signature(b)], np.uint64),
        )[0, 0]
    )


def turned(rgb: np.ndarray, degrees: float) -> np.ndarray:
    """The panorama with its heading turned: its columns shifted circularly."""
    return np.roll(rgb, round(rgb.shape[1] * degrees / 360.0), axis=1)


def copies(rgb: np.ndarray) -> dict[str, np.ndarray]:
    """Near duplicates of a panorama: other headings, the mirror image, re-encoded, resized and
    re-exposed versions, and all of these at once."""
    half = cv2.resize(rgb, (rgb.shape[1] // 2, rgb.shape[0] // 2), interpolation=cv2.INTER_AREA)
    jpeg = cv2.imdecode(cv2.imencode(".jpg", half, [cv2.IMWRITE_JPEG_QUALITY, 40])[1], 1)
    found = {f"heading +{d}": turned(rgb, d) for d in (10, 45, 90, 180, 233)}
    found |= {
        "mirrored": rgb[:, ::-1],
        "half size, JPEG q40": jpeg,
        "brighter": np.clip(rgb * 1.2 + 10, 0, 255).astype(np.uint8),
        "darker": (rgb * 0.6).astype(np.uint8),
        "gamma 0.7": (255 * (rgb / 255.0) ** 0.7).astype(np.uint8),
        "turned, mirrored, JPEG": cv2.imdecode(
            cv2.imencode(".jpg", turned(half, 37)[:, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 50])[1], 1
        ),
    }
    return found


def test_signature_is_exactly_the_same_for_whole_thumbnail_turns_and_the_mirror_image():
    image = scene(1, 1024)  # 8 panorama columns per thumbnail column
    for degrees in (45, 90, 180, 360 * 8 / 1024 * 5):
        assert split.panorama_signature(turned(image, degrees)) == split.panorama_signature(image)
    assert split.panorama_signature(image[:, ::-1]) == split.panorama_signature(image)


def test_signature_sees_through_headings_mirroring_resizing_compression_and_exposure():
    image = scene(1, 1024)
    distances = {name: bits_apart(image, copy) for name, copy in copies(image).items()}
    assert max(distances.values()) <= 6, distances  # joined at the default of 8 bits
    assert min(bits_apart(image, scene(seed, 1024)) for seed in range(2, 30)) > 12


@pytest.mark.skipif(not SHARED.is_dir(), reason="the shared panoramas are not here")
def test_real_panoramas_group_with_their_copies_and_never_with_each_other():
    config = PipelineConfig()
    panoramas = {}
    for path in sorted(SHARED.iterdir()):
        if path.suffix.lower() in (".jpg", ".png", ".hdr"):
            rgb = read_panorama(path, config.limits, config.tonemap).rgb
            panoramas[path.name] = cv2.resize(rgb, (2048, 1024), interpolation=cv2.INTER_AREA)
    bits = config.split.near_duplicate_bits
    for name, rgb in panoramas.items():
        distances = {copy: bits_apart(rgb, image) for copy, image in copies(rgb).items()}
        assert max(distances.values()) <= bits, (name, distances)
    names = sorted(panoramas)
    signatures = np.array([split.panorama_signature(panoramas[n]) for n in names], np.uint64)
    apart = split.hamming_distances(signatures, signatures)[np.triu_indices(len(names), 1)]
    assert apart.min() > bits + 2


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


def test_a_panorama_without_signature_is_its_own_group():
    pano_ids = ids(3)
    sides = split.assign_split(pano_ids, [7, None, 7], seed=0, heldout_fraction=0.5, max_bits=0)
    assert sides[1] == (pano_ids[1], side_of(pano_ids[1], 0, 0.5))
    assert sides[0][0] == sides[2][0] == min(pano_ids[0], pano_ids[2])


@pytest.fixture
def ingested(tmp_path):
    """Six panoramas; the first also saved re-encoded, and with its heading turned by 10, 45,
    90 and 180 degrees."""
    folder = tmp_path / "panos"
    for seed in range(6):
        write_image(folder / f"pano_{seed}.png", scene(seed))
    write_image(folder / "pano_0_copy.jpg", scene(0), quality=60)
    for degrees in (10, 45, 90, 180):
        write_image(folder / f"pano_0_turned_{degrees}.png", turned(scene(0), degrees))
    out = tmp_path / "out"
    config = PipelineConfig(split=SplitConfig(heldout_fraction=0.5))
    run_stage("ingest", out, config, inputs=Inputs(folder))
    return out, config


def test_split_stage_groups_near_duplicates_and_partitions(ingested):
    out, config = ingested
    summary = run_stage("split", out, config)
    assert summary["panoramas"] == 11 and summary["near_duplicates"] == 5
    table = split_stage.tables.read_table(Layout(out).split_table).to_pylist()
    paths = {item.pano_id: item.path for item in Layout(out).panoramas()}
    originals = {paths[r["pano_id"]].rsplit("/", 1)[-1]: r for r in table}
    same = [r for name, r in originals.items() if name.startswith("pano_0")]
    assert len(same) == 6
    assert {r["group"] for r in same} == {min(r["pano_id"] for r in same)}
    assert len({r["split"] for r in same}) == 1
    others = [r for name, r in originals.items() if not name.startswith("pano_0")]
    assert len({r["group"] for r in others}) == 5
    heldout, train = Layout(out).heldout_ids(), Layout(out).train_ids()
    assert heldout and train and not heldout & train
    assert heldout | train == set(paths)


def test_split_stage_rerun_reuses_signatures_and_is_identical(ingested, monkeypatch):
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
