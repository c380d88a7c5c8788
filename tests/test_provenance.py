"""Provenance: the models asked for and served per pass, the templates and their hashes, the
tool version, config hash and seed, the panoramas' sources and licences; photography labels
from the offline heuristic only on request, named wherever they go."""

import csv
import dataclasses
import fnmatch
import json
import re
import shutil
import subprocess
import sys
import tarfile
from pathlib import Path

import pytest

import puffin4m
from puffin4m import pipeline
from puffin4m.engine import tables
from puffin4m.engine.config import AestheticConfig, PipelineConfig, load_config
from puffin4m.engine.executor import Executor
from puffin4m.engine.layout import Layout
from puffin4m.engine.stage import Inputs
from puffin4m.imaging import synth
from puffin4m.imaging.panorama_io import write_image
from puffin4m.inspect import report
from puffin4m.outputs import provenance
from puffin4m.pipeline import run_stage
from puffin4m.stages import aesthetic
from puffin4m.text.passes import OFFLINE_MEASURES
from puffin4m.text.prompts import load_prompt

SHARED = Path(__file__).resolve().parents[2] / "shared" / "panoramas"


def test_models_are_counted_per_pass_as_asked_for_and_as_served(tmp_path):
    rows = [
        {
            "view_id": f"v{i}",
            "pass": "caption",
            "status": "ok",
            "text": "A room.",
            "model": "qwen-vl-7b",
            "served_model": "Qwen/Qwen2.5-VL-7B-Instruct",
            "template": "caption",
            "template_hash": "abc123abc123",
        }
        for i in range(3)
    ]
    rows.append({"view_id": "v3", "pass": "caption", "status": "failed", "model": "qwen-vl-7b"})
    rows.append(
        {
            "view_id": "v0",
            "pass": "distill",
            "status": "ok",
            "text": "A room.",
            "model": "qwen-7b",
            "served_model": "qwen-7b",
            "template": "distill",
            "template_hash": "def456def456",
        }
    )
    layout = Layout(tmp_path)
    tables.write_table(layout.captions_table, rows, tables.CAPTIONS)
    scores = [
        {
            "view_id": "v0",
            "group_id": "g0",
            "member": 0,
            "criterion": "subject_emphasis",
            "status": "ok",
            "score": 5,
            "scorer": aesthetic.OFFLINE_SCORER,
            "via": "offline",
        }
    ]
    tables.write_table(layout.aesthetic_scores, scores, tables.AESTHETIC_SCORES)
    assert provenance.model_use(layout) == [
        {
            "stage": "aesthetic",
            "pass": "subject_emphasis",
            "requested": aesthetic.OFFLINE_SCORER,
            "served": None,
            "answers": 1,
        },
        {
            "stage": "caption",
            "pass": "caption",
            "requested": "qwen-vl-7b",
            "served": "Qwen/Qwen2.5-VL-7B-Instruct",
            "answers": 3,
        },
        {
            "stage": "caption",
            "pass": "distill",
            "requested": "qwen-7b",
            "served": "qwen-7b",
            "answers": 1,
        },
    ]
    templates = provenance.template_use(layout)
    assert templates["caption"] == "abc123abc123" and templates["distill"] == "def456def456"
    assert templates["chat_generation"] == load_prompt("chat_generation").hash


def test_the_block_names_the_tool_version_config_hash_and_seed(tmp_path):
    config = PipelineConfig(seed=3)
    block = provenance.provenance(Layout(tmp_path), config)
    assert block["tool"] == {"name": "puffin4m", "version": puffin4m.__version__}
    assert block["config"]["seed"] == 3 and len(block["config"]["hash"]) == 12
    assert block["config"]["hash"] == provenance.config_hash(PipelineConfig(seed=3))
    assert block["config"]["hash"] != provenance.config_hash(dataclasses.replace(config, seed=4))
    assert block["models"] == []


# ---- a run: photography labels only on request, provenance in the card, stats and report ----

CONFIG = """
seed = 7
[pipeline]
chunk_digits = 1
[ingest]
min_height = 64
[render]
width = 96
height = 64
min_views = 4
max_views = 4
photography_groups = 1
photography_neighbours = 2
[split]
heldout_fraction = 0.0
[shards]
max_samples = 5
"""


def write_demo(folder: Path) -> None:
    """Three small synthetic panoramas and the metadata.csv `puffin4m synth` writes."""
    names = ["synth_room_00.jpg", "synth_outdoor_00.png", "synth_room_01.jpg"]
    for seed, name in enumerate(names):
        scene = synth.room if "_room_" in name else synth.outdoor
        write_image(folder / name, synth.to_srgb8(scene(256, seed)))
    with open(folder / "metadata.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, synth.METADATA_COLUMNS)
        writer.writeheader()
        writer.writerows(synth.demo_metadata(names))


@pytest.fixture(scope="module")
def plain_run(tmp_path_factory):
    """`run` without a model and without asking for the offline heuristic."""
    folder = tmp_path_factory.mktemp("run")
    write_demo(folder / "panos")
    (folder / "test.toml").write_text(CONFIG)
    config = load_config(folder / "test.toml")
    inputs = Inputs(folder / "panos", meta=folder / "panos" / "metadata.csv")
    summary = pipeline.run(
        pipeline.context(folder / "out", config, executor=Executor("local", 1), inputs=inputs)
    )
    return folder / "out", config, summary


def samples_of(out: Path, task: str) -> list[dict]:
    found = []
    for shard in sorted((out / "shards").glob(f"{task}-*.tar")):
        with tarfile.open(shard) as archive:
            found += [
                json.load(archive.extractfile(m))
                for m in archive.getmembers()
                if m.name.endswith(".json")
            ]
    return found


def test_without_a_model_no_photography_shards_unless_asked(plain_run):
    out, _, summary = plain_run
    assert summary["aesthetic"] == {"skipped": aesthetic.NO_MODEL}
    assert not list((out / "shards").glob("photography-*.tar"))
    stats = json.loads((out / "shards" / "stats.json").read_text())
    assert stats["photography"] == {"groups": 0, "scorers": {}, "measures": {}}
    card = (out / "shards" / "README.md").read_text()
    assert "No photography shards: no model scored the photography groups" in card
    assert "measures image statistics, not aesthetics" in card


def test_the_offline_heuristic_when_asked_is_named_everywhere(plain_run, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(plain_run[0], out)
    config = dataclasses.replace(plain_run[1], aesthetic=AestheticConfig(offline=True))
    run_stage("aesthetic", out, config)
    run_stage("shards", out, config)
    found = samples_of(out, "photography")
    assert len(found) == 3  # one group per panorama
    for sample in found:
        assert sample["guidance"]["scorer"] == aesthetic.OFFLINE_SCORER
        assert sample["guidance"]["measures"] == OFFLINE_MEASURES
        assert sample["guidance"]["measures"].endswith("not aesthetics")
    stats = json.loads((out / "shards" / "stats.json").read_text())
    assert stats["photography"]["scorers"] == {aesthetic.OFFLINE_SCORER: 3}
    assert stats["photography"]["measures"][aesthetic.OFFLINE_SCORER].endswith("not aesthetics")
    card = (out / "shards" / "README.md").read_text()
    assert f"3 groups labelled by `{aesthetic.OFFLINE_SCORER}`: image statistics" in card
    assert "are image statistics, not aesthetic judgements" in card
    page = report.render_html(report.gather(out, config, count=4))
    assert aesthetic.OFFLINE_SCORER in page and "image statistics, not aesthetic judgements" in page


def test_the_card_names_tool_config_seed_templates_sources_and_licences(plain_run):
    out, config, _ = plain_run
    stats = json.loads((out / "shards" / "stats.json").read_text())
    block = stats["provenance"]
    assert block["tool"]["version"] == puffin4m.__version__
    assert block["config"] == {"hash": provenance.config_hash(config), "seed": 7}
    assert stats["sources"] == {synth.DEMO_SOURCE: 3}
    assert stats["licenses"] == {synth.DEMO_LICENSE: 3}
    card = (out / "shards" / "README.md").read_text()
    assert f"puffin4m {puffin4m.__version__}" in card and f"`{block['config']['hash']}`" in card
    assert "seed 7" in card and "| None |" not in card  # no source or licence unknown
    assert f"| {synth.DEMO_SOURCE} | 3 |" in card and f"| {synth.DEMO_LICENSE} | 3 |" in card
    assert f"| chat_generation | {load_prompt('chat_generation').hash} |" in card
    assert "none: no model answered" in card
    page = report.render_html(report.gather(out, config, count=4))
    assert block["config"]["hash"] in page and synth.DEMO_SOURCE in page


def test_the_cards_reading_example_names_the_shards_there_are(plain_run):
    out = plain_run[0]
    card = (out / "shards" / "README.md").read_text()
    first, last = re.search(r'"single-\{(\d{6})\.\.(\d{6})\}\.tar"', card).groups()
    named = {f"single-{i:06d}.tar" for i in range(int(first), int(last) + 1)}
    assert named == {p.name for p in (out / "shards").glob("single-*.tar")}


def test_every_sample_carries_its_panoramas_source_and_licence(plain_run):
    for sample in samples_of(plain_run[0], "single"):
        assert sample["panorama"]["source"] == synth.DEMO_SOURCE
        assert sample["panorama"]["license"] == synth.DEMO_LICENSE


def shared_sources() -> dict[str, tuple[str, str]]:
    """file pattern -> (origin, licence), from the table of the shared panoramas' SOURCES.md."""
    found = {}
    for line in (SHARED / "SOURCES.md").read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 6 and cells[0] not in ("file", "---"):
            pattern = cells[0].split(" ")[0]
            found[pattern] = (cells[4], cells[5])
    return found


@pytest.mark.skipif(not SHARED.is_dir(), reason="the shared panoramas are not here")
def test_a_metadata_csv_carries_the_shared_panoramas_sources_and_licences(tmp_path):
    sources = shared_sources()
    names = [
        "horizonnet_demo_aligned_indoor.png",
        "lgtnet_demo_bathroom_indoor.png",
        "polyhaven_quarry_01_1k.hdr",
    ]
    rows = []
    for name in names:
        shutil.copyfile(SHARED / name, tmp_path / name)
        pattern = next(p for p in sources if fnmatch.fnmatch(name, p))
        rows.append({"file": name, "source": sources[pattern][0], "license": sources[pattern][1]})
    with open(tmp_path / "meta.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, ("file", "source", "license"))
        writer.writeheader()
        writer.writerows(rows)
    run_stage("ingest", tmp_path / "out", inputs=Inputs(tmp_path, meta=tmp_path / "meta.csv"))
    ingested = {
        Path(r["path"]).name: r for r in tables.read_rows(Layout(tmp_path / "out").panoramas_table)
    }
    for row in rows:
        assert ingested[row["file"]]["source"] == row["source"]
        assert ingested[row["file"]]["license"] == row["license"]
    assert ingested["polyhaven_quarry_01_1k.hdr"]["license"] == "CC0"


def test_synth_writes_the_demo_metadata(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "puffin4m", "synth", "--out", str(tmp_path), "--width", "128"],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stderr
    with open(tmp_path / "metadata.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert sorted(r["file"] for r in rows) == sorted(
        p.name for p in tmp_path.iterdir() if p.suffix != ".csv"
    )
    assert {(r["source"], r["license"]) for r in rows} == {(synth.DEMO_SOURCE, synth.DEMO_LICENSE)}
