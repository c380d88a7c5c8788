"""Puffin-Und and Puffin-Gen builders: stratification over the term cells, held-out panoramas
only (near duplicates included), shortfall reported, identical bytes for the same seed."""

import csv
import dataclasses
import json
import math
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_same_tree
from test_split import scene

from puffin4m.benchmarks import build
from puffin4m.engine import tables
from puffin4m.engine.config import PipelineConfig, RenderConfig, SplitConfig
from puffin4m.engine.errors import MissingExtra
from puffin4m.engine.layout import Layout
from puffin4m.engine.stage import Inputs
from puffin4m.geometry.camera import Camera
from puffin4m.geometry.perspective_fields import perspective_field
from puffin4m.geometry.terms import load_vocabulary
from puffin4m.imaging.panorama_io import mask_path_for, write_image
from puffin4m.pipeline import run_stage
from puffin4m.text import formats

CONFIG = PipelineConfig(
    seed=5, render=RenderConfig(width=48, height=32), split=SplitConfig(heldout_fraction=0.5)
)
VOCABULARY = load_vocabulary("paper")


def make_out(
    folder: Path, count: int, config: PipelineConfig = CONFIG, mask_all: bool = False
) -> Path:
    """Ingested and split panoramas (scene types from a metadata CSV); the first one is also
    saved re-encoded, a near duplicate."""
    panos = folder / "panos"
    rows = []
    for seed in range(count):
        write_image(panos / f"p{seed:02d}.png", scene(100 + seed))
        rows.append((f"p{seed:02d}.png", "indoor" if seed % 3 == 0 else "outdoor"))
        if mask_all:  # every pixel missing
            write_image(mask_path_for(panos / f"p{seed:02d}.png"), np.zeros((128, 256), np.uint8))
    write_image(panos / "p00_copy.jpg", scene(100), quality=70)
    if mask_all:
        write_image(mask_path_for(panos / "p00_copy.jpg"), np.zeros((128, 256), np.uint8))
    rows.append(("p00_copy.jpg", "indoor"))
    meta = folder / "meta.csv"
    meta.write_text("file,scene\n" + "".join(f"{name},{kind}\n" for name, kind in rows))
    out = folder / "out"
    run_stage("ingest", out, config, inputs=Inputs(pano_dir=panos, meta=meta))
    run_stage("split", out, config)
    return out


@pytest.fixture(scope="module")
def out(tmp_path_factory) -> Path:
    return make_out(tmp_path_factory.mktemp("bench"), 12)


@pytest.fixture(scope="module")
def und(out, tmp_path_factory) -> Path:
    dest = tmp_path_factory.mktemp("und") / "und"
    build.build(out, dest, "und", 130, CONFIG)
    return dest


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def test_term_cells_cover_the_table_clipped_to_the_ranges():
    cells = build.term_cells(VOCABULARY, RenderConfig().ranges)
    assert len(cells) == 100 and len({c.terms for c in cells}) == 100
    assert not any(c.empty for c in cells)
    narrow = dataclasses.replace(RenderConfig(), roll_deg=(-10.0, 10.0)).ranges
    clipped = build.term_cells(VOCABULARY, narrow)
    assert sum(c.empty for c in clipped) == 40  # the two large Dutch-angle rolls
    assert all(b[0][0] >= math.radians(-10) - 1e-12 for b in (c.bounds for c in clipped))


def test_cell_counts_spread_the_remainder():
    counts = build.cell_counts(650, 100, np.random.default_rng(0))
    assert counts.sum() == 650 and set(counts) == {6, 7} and (counts == 7).sum() == 50


def test_planned_cameras_have_their_cells_terms():
    cells = build.term_cells(VOCABULARY, RenderConfig().ranges)
    rng = np.random.default_rng(1)
    samples = build.plan_samples(
        cells, build.cell_counts(1000, 100, rng), 64, 64, (0.0, 2 * math.pi), rng
    )
    assert len(samples) == 1000 and len({s.stem for s in samples}) == 1000
    for sample in samples:
        c = sample.camera
        assert tuple(VOCABULARY.terms(c.roll, c.pitch, c.vfov).values()) == sample.cell.terms
        assert 0.0 <= c.yaw < 2 * math.pi


def test_round_robin_balances_scene_types():
    rotation = build.scene_rotation(
        {"a1": "indoor", "b1": "outdoor", "b2": "outdoor", "b3": "outdoor"},
        np.random.default_rng(0),
    )
    picks = [build.candidate(rotation, i) for i in range(12)]
    assert Counter(p[0] for p in picks) == {"a": 6, "b": 6}
    assert Counter(p for p in picks if p[0] == "b") == {"b1": 2, "b2": 2, "b3": 2}


def test_und_fills_every_cell_from_heldout_panoramas_only(out, und):
    report = json.loads((und / "benchmark.json").read_text())
    assert report["written"] == 130 and report["shortfall"] == 0
    assert all(c["filled"] == c["requested"] in (1, 2) for c in report["cells"])
    rows = read_csv(und / "cameras.csv")
    assert list(rows[0]) == list(build.CAMERA_COLUMNS)
    cells = {c["cell"]: (c["roll"], c["pitch"], c["vfov"]) for c in report["cells"]}
    for row, sample in zip(rows, report["samples"]):
        assert row["fname"] == sample["fname"]
        terms = VOCABULARY.terms(float(row["roll"]), float(row["pitch"]), float(row["vfov"]))
        assert tuple(terms.values()) == cells[sample["cell"]]
        assert (und / "images" / row["fname"]).is_file()
    assert sorted(p.name for p in (und / "images").iterdir()) == [r["fname"] for r in rows]
    assert (und / "images.csv").read_bytes() == (und / "cameras.csv").read_bytes()


def test_no_benchmark_panorama_or_near_duplicate_is_trained_on(out, und):
    used = {s["pano_id"] for s in json.loads((und / "benchmark.json").read_text())["samples"]}
    heldout, train = Layout(out).heldout_ids(), Layout(out).train_ids()
    assert used and used <= heldout and not used & train
    split_rows = tables.read_table(Layout(out).split_table).to_pylist()
    group_of = {r["pano_id"]: r["group"] for r in split_rows}
    used_groups = {group_of[p] for p in used}
    assert not {p for p in train if group_of[p] in used_groups}
    assert len(used) == len(heldout)  # round robin: every held-out panorama is used


def test_samples_are_balanced_over_scene_types(out, und):
    scene_of = build.heldout_scenes(Layout(out))
    samples = json.loads((und / "benchmark.json").read_text())["samples"]
    counts = Counter(scene_of[s["pano_id"]] for s in samples)
    assert set(counts) == {"indoor", "outdoor"} and abs(counts["indoor"] - counts["outdoor"]) <= 1


def test_building_twice_gives_identical_bytes(out, und, tmp_path):
    build.build(out, tmp_path / "again", "und", 130, CONFIG)
    assert_same_tree(tmp_path / "again", und)
    build.build(out, tmp_path / "other", "und", 130, dataclasses.replace(CONFIG, seed=6))
    assert read_csv(tmp_path / "other" / "cameras.csv") != read_csv(und / "cameras.csv")


def test_gen_names_sort_alike_and_carry_the_camera(out, tmp_path):
    import torch

    dest = tmp_path / "gen"
    summary = build.build(out, dest, "gen", 65, CONFIG)
    assert summary["written"] == 65 and summary["shortfall"] == 0
    rows, images = read_csv(dest / "cameras.csv"), read_csv(dest / "images.csv")
    stems = [Path(r["fname"]).stem for r in rows]
    assert [r["fname"] for r in rows] == [s + ".png" for s in stems]  # what generation writes
    assert [r["fname"] for r in images] == [s + ".jpg" for s in stems]  # what images/ holds
    for folder, suffix in (
        ("caption/caption_src", ".json"),
        ("camera", ".pt"),
        ("images", ".jpg"),
    ):
        assert sorted(p.name for p in (dest / folder).iterdir()) == [s + suffix for s in stems]
    for row, stem in zip(rows, stems):
        angles = [float(row[k]) for k in ("roll", "pitch", "vfov")]
        document = json.loads((dest / "caption" / "caption_src" / f"{stem}.json").read_text())
        assert document["caption"] == formats.camera_sentence(*angles)
        assert document["caption_absent"] is True
        field = torch.load(dest / "camera" / f"{stem}.pt")
        assert field.dtype == torch.float32
        np.testing.assert_array_equal(
            field.numpy(),
            perspective_field(*angles, int(row["width"]), int(row["height"])).astype(np.float32),
        )


def test_gen_without_torch_stops_before_writing_and_names_the_extra(out, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "torch", None)  # `import torch` raises ImportError
    with pytest.raises(MissingExtra, match=r"pip install 'puffin4m\[puffin\]'"):
        build.build(out, tmp_path / "gen", "gen", 10, CONFIG)
    assert not (tmp_path / "gen").exists()


def test_gen_uses_a_caption_of_an_overlapping_rendered_view(out, tmp_path):
    dest = tmp_path / "gen"
    build.build(out, dest, "gen", 20, CONFIG)
    samples = json.loads((dest / "benchmark.json").read_text())["samples"]
    first, rows = samples[0], read_csv(dest / "cameras.csv")
    looking_along = {
        "view_id": f"{first['pano_id']}_000",
        "pano_id": first["pano_id"],
        "roll": 0.0,
        "pitch": float(rows[0]["pitch"]),
        "yaw": first["yaw"],
        "vfov": 1.0,
        "width": 48,
        "height": 32,
    }
    looking_away = {
        **looking_along,
        "view_id": f"{first['pano_id']}_001",
        "yaw": first["yaw"] + math.pi,
    }
    tables.write_table(
        Layout(out).render_table("labels"), [looking_along, looking_away], tables.LABELS
    )
    tables.write_table(
        Layout(out).captions_table,
        [
            {
                "view_id": looking_along["view_id"],
                "pass": "caption",
                "status": "ok",
                "text": "A long caption of a lake.",
            },
            {
                "view_id": looking_along["view_id"],
                "pass": "distill",
                "status": "ok",
                "text": "A quiet lake.",
            },
            {
                "view_id": looking_away["view_id"],
                "pass": "distill",
                "status": "ok",
                "text": "A busy road.",
            },
        ],
        tables.CAPTIONS,
    )
    try:
        build.build(out, dest, "gen", 20, CONFIG)
    finally:
        Layout(out).captions_table.unlink()
        Layout(out).render_table("labels").unlink()
    document = json.loads((dest / "caption" / "caption_src" / "0000.json").read_text())
    sentence = formats.camera_sentence(*(float(rows[0][k]) for k in ("roll", "pitch", "vfov")))
    assert document["caption"] == f"A quiet lake. {sentence}"
    assert document["caption_absent"] is False
    assert document["caption_source"] == looking_along["view_id"]


def test_nearest_caption_needs_the_view_axis_inside_the_field_of_view():
    camera = Camera(0.1, 0.2, 1.0, math.radians(40), 64, 64)
    near = ("v1", Camera(0.0, 0.2, 1.0 + math.radians(15), 1.0, 64, 64), "near")
    far = ("v2", Camera(0.0, 0.2, 1.0 + math.radians(30), 1.0, 64, 64), "far")
    assert build.nearest_caption(camera, [far, near]) == ("v1", "near")
    assert build.nearest_caption(camera, [far]) is None
    assert build.nearest_caption(camera, []) is None


def test_shortfall_without_heldout_panoramas(out, tmp_path):
    config = dataclasses.replace(CONFIG, split=SplitConfig(heldout_fraction=0.0))
    run_stage("split", out, config)
    try:
        summary = build.build(out, tmp_path / "empty", "und", 100, config)
    finally:
        run_stage("split", out, CONFIG)
    report = json.loads((tmp_path / "empty" / "benchmark.json").read_text())
    assert summary["shortfall"] == 100 and summary["cells_short"] == 100
    assert report["failures"] == ["no held-out panoramas: raise split.heldout_fraction"]
    assert read_csv(tmp_path / "empty" / "cameras.csv") == []


def test_shortfall_when_panoramas_are_missing_pixels(tmp_path):
    config = dataclasses.replace(CONFIG, split=SplitConfig(heldout_fraction=1.0))
    out = make_out(tmp_path, 2, config, mask_all=True)
    summary = build.build(out, tmp_path / "masked", "und", 100, config)
    report = json.loads((tmp_path / "masked" / "benchmark.json").read_text())
    assert summary["written"] == 0 and summary["shortfall"] == 100
    assert summary["cells_short"] == 100 and all(c["filled"] == 0 for c in report["cells"])
    assert any("missing pixels" in reason for reason in report["failures"])


def test_benchmark_crops_are_rendered_through_the_alignment(out, tmp_path, monkeypatch):
    """Like the render stage, the builders sample each panorama through its R_align."""
    import shutil

    aligned = tmp_path / "aligned"
    shutil.copytree(out, aligned)
    run_stage("align", aligned, CONFIG)
    expected = Layout(aligned).rotations(CONFIG.align.policy)
    used = []
    original = build.render_views
    monkeypatch.setattr(
        build,
        "render_views",
        lambda image, cameras, rotation=None: (
            used.append(rotation),
            original(image, cameras, rotation),
        )[1],
    )
    build.build(aligned, tmp_path / "und", "und", 20, CONFIG)
    assert used and all(r is not None for r in used)
    assert all(any(np.array_equal(r, rotation) for rotation in expected.values()) for r in used)
