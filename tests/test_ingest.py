"""Ingest: content ids, duplicates, metadata columns, reuse of unchanged rows."""

import os

import numpy as np

from puffin4m.engine.config import PipelineConfig
from puffin4m.engine.layout import Layout
from puffin4m.engine.stage import Inputs
from puffin4m.engine.tables import read_table
from puffin4m.imaging.panorama_io import write_image
from puffin4m.pipeline import run_stage
from puffin4m.stages import ingest


def gradient(seed):
    rng = np.random.default_rng(seed)
    return rng.integers(0, 255, (128, 256, 3), dtype=np.uint8)


def test_ingest_table_with_metadata_and_duplicates(tmp_path):
    folder = tmp_path / "panos"
    write_image(folder / "a.png", gradient(0))
    write_image(folder / "b.png", gradient(1))
    (folder / "nested").mkdir()
    (folder / "nested" / "a_again.png").write_bytes((folder / "a.png").read_bytes())
    meta = tmp_path / "meta.csv"
    meta.write_text("file,scene,location\na.png,indoor,Paris\nb.png,outdoor,Oslo\n")
    summary = run_stage(
        "ingest",
        tmp_path / "out",
        PipelineConfig(),
        inputs=Inputs(folder, source="unit-test", license="CC0-1.0", meta=meta),
    )
    assert summary == {"panoramas": {"ok": 2, "failed": 0}, "duplicates": 1}
    rows = {
        os.path.basename(r["path"]): r
        for r in read_table(Layout(tmp_path / "out").panoramas_table).to_pylist()
    }
    assert set(rows) == {"a.png", "b.png"}
    a = rows["a.png"]
    assert a["duplicates"] == [str(folder / "nested" / "a_again.png")]
    assert (a["scene"], a["location"], a["source"], a["license"]) == (
        "indoor",
        "Paris",
        "unit-test",
        "CC0-1.0",
    )
    assert a["pano_id"] == a["sha256"][:16] and (a["width"], a["height"]) == (256, 128)
    assert (a["format"], a["bit_depth"], a["channels"]) == ("png", 8, 3)


def test_unchanged_files_are_not_hashed_again(tmp_path, monkeypatch):
    folder = tmp_path / "panos"
    write_image(folder / "a.png", gradient(0))
    run_stage("ingest", tmp_path / "out", PipelineConfig(), inputs=Inputs(folder))
    write_image(folder / "b.png", gradient(1))
    described = []
    original = ingest.describe
    monkeypatch.setattr(
        ingest,
        "describe",
        lambda path, limits: (described.append(path.name), original(path, limits))[1],
    )
    run_stage("ingest", tmp_path / "out", PipelineConfig(), inputs=Inputs(folder))
    assert described == ["b.png"]
    assert len(Layout(tmp_path / "out").panoramas()) == 2
