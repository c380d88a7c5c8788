"""The shards load in the readers training code uses: Hugging Face `datasets` and a torch
`DataLoader` over `webdataset` with several workers, every member of every sample decoded, the
camera map computed on the fly from each sample's json; and the dataset card's reading snippets
run as written."""

from __future__ import annotations

import io
import json
import os
import re
import subprocess
import sys
import tarfile
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from puffin4m import pipeline
from puffin4m.engine.config import load_config
from puffin4m.engine.executor import Executor
from puffin4m.engine.stage import Inputs
from puffin4m.imaging import synth
from puffin4m.imaging.panorama_io import write_image
from puffin4m.outputs.reader import camera_map_from_sample, with_camera_map

REPO = Path(__file__).resolve().parents[1]
CONFIG = """
seed = 3
[pipeline]
chunk_digits = 1
[ingest]
min_height = 64
[render]
width = 96
height = 64
min_views = 4
max_views = 4
[split]
heldout_fraction = 0.0
[shards]
max_samples = 5
with_camera_maps = true
[aesthetic]
offline = true
"""
TASKS = ("single", "cross_view", "photography")
IMAGES = {"single": ("jpg",), "cross_view": ("jpg", "init.jpg"), "photography": ("jpg", "best.jpg")}


@pytest.fixture(scope="module")
def shards(tmp_path_factory) -> Path:
    """The shards folder of a run over six small synthetic panoramas (five single shards)."""
    work = tmp_path_factory.mktemp("readers")
    panoramas = work / "panoramas"
    panoramas.mkdir()
    for seed in range(3):
        write_image(panoramas / f"room_{seed}.jpg", synth.to_srgb8(synth.room(256, seed)))
        write_image(panoramas / f"outdoor_{seed}.jpg", synth.to_srgb8(synth.outdoor(256, seed)))
    (work / "run.toml").write_text(CONFIG)
    ctx = pipeline.context(
        work / "out",
        load_config(work / "run.toml"),
        executor=Executor("local", 1),
        inputs=Inputs(panoramas),
    )
    pipeline.run(ctx)
    return work / "out" / "shards"


def members(folder: Path, task: str) -> dict[str, dict[str, bytes]]:
    """key -> {member name: bytes} of every sample of a task, read with tarfile."""
    samples: dict[str, dict[str, bytes]] = defaultdict(dict)
    for path in sorted(folder.glob(f"{task}-*.tar")):
        with tarfile.open(path) as tar:
            for info in tar.getmembers():
                key, _, name = info.name.partition(".")
                samples[key][name] = tar.extractfile(info).read()
    return dict(samples)


def without_nulls(value):
    """A json document without null fields (a table reader fills absent fields with null)."""
    if isinstance(value, dict):
        return {k: without_nulls(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [without_nulls(v) for v in value]
    return value


def test_hugging_face_datasets_loads_every_task_with_every_member_decoded(shards, tmp_path):
    datasets = pytest.importorskip("datasets")
    for task in TASKS:
        raw = members(shards, task)
        loaded = datasets.load_dataset(
            "webdataset",
            data_files={"train": str(shards / f"{task}-*.tar")},
            split="train",
            cache_dir=str(tmp_path / "hf"),
        )
        assert len(loaded) == len(raw) and len(raw) == {"photography": 6}.get(task, 24)
        for sample in loaded:
            stored = raw[sample["__key__"]]
            assert {k for k in sample if not k.startswith("__")} == set(stored)
            document = json.loads(stored["json"])
            assert without_nulls(sample["json"]) == without_nulls(document)
            camera = document["camera"]
            for name in IMAGES[task]:
                assert sample[name].size == (camera["width"], camera["height"])
                assert sample[name].tobytes()  # decoded pixels
            field = np.load(io.BytesIO(stored["camera.npy"]))
            assert np.array_equal(np.asarray(sample["camera.npy"], field.dtype), field)
            assert np.array_equal(camera_map_from_sample(sample, field.dtype), field)


def test_a_torch_dataloader_with_two_workers_streams_every_sample_once_with_its_camera_map(
    shards,
):
    torch = pytest.importorskip("torch")
    wds = pytest.importorskip("webdataset")
    raw = members(shards, "single")

    def worker(sample: dict) -> dict:
        sample["worker"] = torch.utils.data.get_worker_info().id
        return sample

    dataset = (
        wds.WebDataset(sorted(str(p) for p in shards.glob("single-*.tar")), shardshuffle=False)
        .decode("rgb")
        .map(with_camera_map)
        .map(worker)
    )
    loader = torch.utils.data.DataLoader(dataset, batch_size=None, num_workers=2)
    keys, workers = [], set()
    for sample in loader:
        keys.append(sample["__key__"])
        workers.add(sample["worker"])
        labels = sample["json"]
        assert labels == json.loads(raw[sample["__key__"]]["json"])
        camera = labels["camera"]
        assert tuple(sample["jpg"].shape) == (camera["height"], camera["width"], 3)
        assert sample["jpg"].dtype == torch.float32 and 0 <= sample["jpg"].min() <= 1
        stored = sample["camera.npy"].numpy()
        assert sample["camera_map"].dtype == torch.float32
        assert np.allclose(sample["camera_map"].numpy(), stored, rtol=0, atol=2**-10)
        assert np.array_equal(camera_map_from_sample(labels, stored.dtype), stored)
    assert sorted(keys) == sorted(raw) and len(keys) == 24
    assert workers == {0, 1}


CARD_CHECK = """
import json, runpy, sys
names = runpy.run_path(sys.argv[1])
found = {}
if "loader" in names:
    found["keys"] = sorted(sample["__key__"] for sample in names["loader"])
if "camera_map" in names:
    found["camera_map"] = [str(names["camera_map"].dtype), *names["camera_map"].shape]
if "sample" in names:
    labels = names["sample"].get("json", names["sample"].get(".json"))
    found["view_id"] = labels["view_id"]
print(json.dumps(found))
"""


def test_the_dataset_card_reading_snippets_run_as_written(shards, tmp_path):
    pytest.importorskip("datasets")
    pytest.importorskip("torch")
    card = (shards / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", card, re.S)
    assert len(blocks) == 3
    assert "load_dataset(" in blocks[0] and "DataLoader(" in blocks[1]
    environment = {
        **os.environ,
        "PYTHONPATH": str(REPO),
        "HF_HOME": str(tmp_path / "hf"),
        "HF_DATASETS_OFFLINE": "1",
    }
    keys = sorted(members(shards, "single"))
    results = []
    for index, block in enumerate(blocks):
        script = tmp_path / f"block_{index}.py"
        script.write_text(block)
        run = subprocess.run(
            [sys.executable, "-c", CARD_CHECK, str(script)],
            cwd=shards,
            env=environment,
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert run.returncode == 0, f"block {index}:\n{block}\n{run.stderr[-3000:]}"
        results.append(json.loads(run.stdout.strip().splitlines()[-1]))
    hugging_face, streamed, random_access = results
    assert hugging_face["camera_map"] == ["float32", 3, 64, 96]
    assert hugging_face["view_id"] in keys
    assert streamed["keys"] == keys and streamed["camera_map"][1:] == [3, 64, 96]
    assert random_access["view_id"] in keys
