"""WebDataset tar shards: one set of shards per task set, with indexes, statistics and a card.

Layout of the shards folder:
  single-000000.tar ...            samples shuffled across panoramas by a seeded permutation,
                                   members of a sample adjacent, keys without dots
  single-000000.index.parquet ...  per shard: key, byte offset and size in the tar, camera
  single.wids.json                 the dataset index (wids form): shards with sample counts
  single.plan.json                 what the shards were cut from (a changed plan rewrites them)
  stats.json, README.md            statistics and the dataset card
With size buckets (`[render] sizes`) the single views are sharded per bucket instead, as
single_<width>x<height>-000000.tar ... with their own index and plan, so that a loader batches
by size. Camera trajectories go to sequence-000000.tar ..., one sample per sequence with its
views as 00.jpg, 01.jpg, ...

Shard boundaries are planned up front from file sizes (count and byte targets), so every shard
is an independent work item, written aside and renamed: a killed run resumes where it stopped
and the bytes are the same for any executor.
"""

from __future__ import annotations

import functools
import hashlib
import io
import json
import math
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from puffin4m.engine import tables
from puffin4m.engine.atomic import remove_temporaries, write_bytes
from puffin4m.engine.config import ShardsConfig
from puffin4m.engine.executor import Executor
from puffin4m.engine.layout import Layout
from puffin4m.geometry.camera import row_lens
from puffin4m.geometry.perspective_fields import camera_map
from puffin4m.geometry.sampling import seeded_rng
from puffin4m.outputs.dataset import TASK_SETS, TASKS, Dataset, TaskSet
from puffin4m.outputs.tar import shard_name, shard_paths, tar_member_bytes, wids_index, write_shard
from puffin4m.text.passes import OFFLINE_SCORER, scorer_measures

_JSON_ESTIMATE = 2048  # bytes planned for a sample's json member (they are about 1-1.5 KB)


@dataclass(frozen=True)
class ShardSpec:
    task: str  # name of its TaskSet
    index: int
    rows: tuple  # label rows (dicts), in shard order
    group: str = ""  # the shards' name: the task's, or the task and a size bucket

    @property
    def name(self) -> str:
        return shard_name(self.group or self.task, self.index)


def _encoded(document: dict) -> bytes:
    return json.dumps(document, sort_keys=True, ensure_ascii=False).encode()


def _npy_bytes(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array)
    return buffer.getvalue()


def _map_bytes(height: int, width: int, dtype: str) -> int:
    return len(_npy_bytes(np.zeros((3, height, width), dtype)))


def sample_members(
    task: TaskSet,
    row: dict,
    render_folder: Path,
    panorama: dict,
    captions: dict | None,
    with_maps: bool,
    map_dtype: str,
) -> dict[str, bytes]:
    """The members of one sample: its images, its json, optionally the main view's map."""
    members = {
        "__key__": row[task.key],
        **{name: (render_folder / file).read_bytes() for name, file in task.image_files(row)},
        "json": _encoded(task.document(row, panorama, captions)),
    }
    if with_maps:
        members["camera.npy"] = _npy_bytes(
            camera_map(
                row["roll"],
                row["pitch"],
                row["vfov"],
                row["width"],
                row["height"],
                dtype=np.dtype(map_dtype),
                **row_lens(row),
            )
        )
    return members


def write_one(
    spec: ShardSpec,
    folder: Path,
    layout: Layout,
    panoramas: Mapping[str, dict],
    with_maps: bool,
    map_dtype: str,
) -> tuple[str, int, int]:
    """Write one shard and its index into folder; returns (file name, samples, bytes)."""
    task = TASKS[spec.task]
    name = spec.name
    captions = layout.captions([row[task.key] for row in spec.rows])
    members = (
        sample_members(
            task,
            row,
            layout.render_dir,
            panoramas[row["pano_id"]],
            captions.get(row[task.key]),
            with_maps,
            map_dtype,
        )
        for row in spec.rows
    )
    spans = write_shard(folder / name, members)
    index_rows = [
        {
            **span,
            "shard": name,
            "pano_id": row["pano_id"],
            "roll": row["roll"],
            "pitch": row["pitch"],
            "yaw": row["yaw"],
            "vfov": row["vfov"],
        }
        for span, row in zip(spans, spec.rows)
    ]
    tables.write_table(
        folder / name.replace(".tar", ".index.parquet"), index_rows, tables.SHARD_INDEX
    )
    return name, len(spans), (folder / name).stat().st_size


def plan_shards(
    rows: list[dict],
    task: str,
    seed: int,
    max_samples: int,
    max_bytes: int,
    sizes: list[int],
    group: str = "",
) -> list[ShardSpec]:
    """Shuffle rows (in key order) by a seeded permutation (one per shard group), then cut into
    shards by count and estimated bytes."""
    order = seeded_rng(seed, "shards", group or task).permutation(len(rows))
    specs, current, current_bytes = [], [], 0
    for position in order:
        if current and (len(current) >= max_samples or current_bytes + sizes[position] > max_bytes):
            specs.append(ShardSpec(task, len(specs), tuple(current), group))
            current, current_bytes = [], 0
        current.append(rows[position])
        current_bytes += sizes[position]
    if current:
        specs.append(ShardSpec(task, len(specs), tuple(current), group))
    return specs


_FILE_FACTS = ("bytes", "mtime_ns", "inode", "ctime_ns", "limits")  # in no sample
VERSION = 1  # of what a shard holds, given its rows: raised when the code changes it


def _plan_digest(
    task: TaskSet,
    specs: list[ShardSpec],
    with_maps: bool,
    map_dtype: str,
    layout: Layout,
    panoramas: dict[str, dict],
) -> str:
    """What the shards are made of: the rows of each shard (every column), maps, the captions'
    bytes, the ingest rows of their panoramas (source, licence, metadata columns) and VERSION."""
    digest = hashlib.sha256(f"{VERSION}:{with_maps}:{map_dtype}".encode())
    if layout.captions_table.exists():
        digest.update(layout.captions_table.read_bytes())
    used = sorted({row["pano_id"] for spec in specs for row in spec.rows})
    sources = [{k: v for k, v in panoramas[p].items() if k not in _FILE_FACTS} for p in used]
    digest.update(json.dumps(sources, sort_keys=True, default=str).encode())
    for spec in specs:
        digest.update(f"|{spec.index}:".encode())
        digest.update(json.dumps(spec.rows, sort_keys=True, default=str).encode())
    return digest.hexdigest()


def write(dataset: Dataset, folder: Path, settings: ShardsConfig, executor: Executor) -> dict:
    """Write the shards of every task set whose plan is not written yet into folder, with
    their indexes, statistics and the dataset card. A shard whose worker died is named in the
    summary ("failed"); its group's index, the statistics and the card wait for a run that
    writes it."""
    folder.mkdir(parents=True, exist_ok=True)
    remove_temporaries(folder)
    summary = {}
    for task in (task for task in TASK_SETS if task.name in dataset.rows):
        for group, rows in dataset.groups(task):
            summary[group] = _write_group(dataset, folder, settings, executor, task, group, rows)
    if any("failed" in facts for facts in summary.values()):
        return summary
    stats = statistics(
        dataset.rows[TASK_SETS[0].name],
        list(dataset.panoramas.values()),
        summary,
        guidance=dataset.rows.get("photography", []),
        provenance=dataset.provenance,
    )
    write_bytes(
        folder / "stats.json", (json.dumps(stats, indent=1, sort_keys=True) + "\n").encode()
    )
    write_bytes(folder / "README.md", dataset_card(stats).encode())
    return summary


def _write_group(
    dataset: Dataset,
    folder: Path,
    settings: ShardsConfig,
    executor: Executor,
    task: TaskSet,
    group: str,
    rows: list[dict],
) -> dict:
    """Plan and write the shards of one group of a task (those not written yet) and its wids
    index; its sample and shard counts."""
    with_maps = settings.with_camera_maps
    map_size = (
        tar_member_bytes(_map_bytes(rows[0]["height"], rows[0]["width"], settings.map_dtype))
        if with_maps and rows
        else 0
    )
    sizes = [
        sum(
            tar_member_bytes((dataset.layout.render_dir / file).stat().st_size)
            for _, file in task.image_files(row)
        )
        + tar_member_bytes(_JSON_ESTIMATE)
        + map_size
        for row in rows
    ]
    specs = plan_shards(
        rows, task.name, dataset.seed, settings.max_samples, settings.max_bytes, sizes, group
    )
    digest = _plan_digest(
        task, specs, with_maps, settings.map_dtype, dataset.layout, dataset.panoramas
    )
    todo = _reset_if_replanned(folder, group, specs, digest)
    work = functools.partial(
        write_one,
        folder=folder,
        layout=dataset.layout,
        panoramas=dataset.panoramas,
        with_maps=with_maps,
        map_dtype=settings.map_dtype,
    )
    failed = lambda spec, reason: f"{spec.name}: {reason}"
    results = executor.map(work, todo, desc=f"shards {group}", unit="shard", on_failure=failed)
    failures = [result for result in results if isinstance(result, str)]
    if failures:  # the group stays pending; the next run writes the missing shards
        return {"samples": len(rows), "shards": len(specs), "failed": failures}
    shards = [
        (p.name, len(spec.rows), p.stat().st_size)
        for p, spec in zip(shard_paths(folder, group), specs)
    ]
    index = wids_index(f"puffin4m-{group}", shards)
    write_bytes(folder / f"{group}.wids.json", (json.dumps(index, indent=1) + "\n").encode())
    return {"samples": len(rows), "shards": len(specs)}


def _reset_if_replanned(
    folder: Path, task: str, specs: list[ShardSpec], digest: str
) -> list[ShardSpec]:
    """Shards still to write; everything of the task is removed first if the plan changed."""
    plan_file = folder / f"{task}.plan.json"
    previous = json.loads(plan_file.read_text())["digest"] if plan_file.exists() else None
    if previous != digest:
        for path in shard_paths(folder, task) + sorted(folder.glob(f"{task}-*.index.parquet")):
            path.unlink()
        write_bytes(plan_file, json.dumps({"digest": digest, "shards": len(specs)}).encode())
    done = {p.name for p in folder.glob(f"{task}-*.index.parquet")}
    return [
        s for s in specs if shard_name(task, s.index).replace(".tar", ".index.parquet") not in done
    ]


def _histogram(values_deg: np.ndarray, low: float, high: float, width: float) -> dict:
    edges = np.arange(low, high + width, width)
    counts, _ = np.histogram(values_deg, bins=edges)
    return {"edges_deg": edges.tolist(), "counts": counts.tolist()}


NOT_GIVEN = "not given"  # a panorama ingested without a source or licence


def photography_facts(guidance: Sequence[dict]) -> dict:
    """Groups of the photography shards by scorer, and what each scorer's labels measure."""
    scorers = Counter(row["scorer"] for row in guidance)
    return {
        "groups": len(guidance),
        "scorers": dict(sorted(scorers.items())),
        "measures": {scorer: scorer_measures(scorer) for scorer in sorted(scorers)},
    }


def statistics(
    rows: list[dict],
    panoramas: list[dict],
    summary: dict,
    guidance: Sequence[dict] = (),
    provenance: Mapping | None = None,
) -> dict:
    """Counts, camera distributions, term cells, sources and licences of what was sharded, who
    labelled the photography groups, and what made the dataset."""
    used = {row["pano_id"] for row in rows}
    angles = {k: np.degrees([row[k] for row in rows]) for k in ("roll", "pitch", "vfov", "yaw")}
    ranges = {"roll": (-90, 90, 5), "pitch": (-90, 90, 5), "vfov": (0, 180, 5), "yaw": (0, 360, 15)}
    cells = Counter(f"{r['roll_term']} | {r['pitch_term']} | {r['vfov_term']}" for r in rows)
    return {
        "tasks": summary,
        "panoramas": len(used),
        "views": len(rows),
        "histograms": {k: _histogram(angles[k], *ranges[k]) for k in angles},
        "term_cells": dict(sorted(cells.items())),
        "terms": {
            p: dict(Counter(r[f"{p}_term"] for r in rows)) for p in ("roll", "pitch", "vfov")
        },
        "sources": dict(
            Counter(p["source"] or NOT_GIVEN for p in panoramas if p["pano_id"] in used)
        ),
        "licenses": dict(
            Counter(p["license"] or NOT_GIVEN for p in panoramas if p["pano_id"] in used)
        ),
        "photography": photography_facts(guidance),
        "provenance": dict(provenance) if provenance is not None else None,
        "upsampling_factor_median": float(np.median([r["upsampling_factor"] for r in rows]))
        if rows
        else math.nan,
    }


def _shard_range(task: str, shards: int) -> str:
    """The brace pattern of a task's shard files, as WebDataset expands it."""
    return f"{task}-{{{0:06d}..{shards - 1:06d}}}.tar"


def photography_card(facts: dict) -> str:
    """The card's paragraph on who labelled the photography groups and what that measures."""
    if not facts["groups"]:
        return (
            "No photography shards: no model scored the photography groups. The offline "
            f"heuristic `{OFFLINE_SCORER}` is used only when asked for "
            "(`[aesthetic] offline = true`), because it measures image statistics, not "
            "aesthetics."
        )
    lines = [
        f"- {count} groups labelled by `{scorer}`: {facts['measures'][scorer]}."
        for scorer, count in facts["scorers"].items()
    ]
    if OFFLINE_SCORER in facts["scorers"]:
        lines.append(
            "- The offline heuristic's labels are image statistics, not aesthetic judgements: "
            "score with a vision-language model for labels to train on."
        )
    return "The best view of each group was chosen by:\n\n" + "\n".join(lines)


def provenance_card(block: dict | None) -> str:
    """The card's provenance section: tool, config, models per pass, templates."""
    if block is None:
        return "Not recorded."
    models = "\n".join(
        f"| {m['stage']} | {m['pass']} | {m['requested']} | {m['served'] or '-'} | {m['answers']} |"
        for m in block["models"]
    )
    no_model = "| - | - | none: no model answered (captions absent, never invented) | - | 0 |"
    templates = "\n".join(f"| {name} | {digest} |" for name, digest in block["templates"].items())
    tool, config = block["tool"], block["config"]
    return f"""Made by {tool["name"]} {tool["version"]} with the pipeline config `{config["hash"]}`
(SHA-256 of its values, 12 hex digits) and seed {config["seed"]}.

| stage | pass | model asked for | model that answered | answers |
|---|---|---|---|---|
{models or no_model}

| prompt template | hash |
|---|---|
{templates}"""


def dataset_card(stats: dict) -> str:
    """README.md of the shards folder: what is in it, where it comes from, how to read it."""
    tasks = "\n".join(
        f"| {task} | {facts['samples']} | {facts['shards']} |"
        for task, facts in stats["tasks"].items()
    )
    terms = "\n".join(
        f"| {parameter} | {term} | {count} |"
        for parameter, counts in stats["terms"].items()
        for term, count in sorted(counts.items())
    )
    sources = "\n".join(f"| {source} | {count} |" for source, count in stats["sources"].items())
    licenses = "\n".join(f"| {license} | {count} |" for license, count in stats["licenses"].items())
    task, shards = next(
        ((t, f["shards"]) for t, f in stats["tasks"].items() if f["shards"]), ("single", 1)
    )
    return f"""# puffin4m dataset

Camera-centric samples rendered from {stats["panoramas"]} panoramas ({stats["views"]} views) by
puffin4m, following the Puffin-4M recipe. Each sample has `jpg` (the crop), `json` (camera in
radians and degrees, photographic terms, texts, captions when a model made them, panorama id,
source, licence; layout in `schemas/sample.schema.json`) and optionally `camera.npy` (the
Perspective Field: up_x, up_y, latitude divided by pi/2, channel first).

| task | samples | shards |
|---|---|---|
{tasks}

## Photographic terms

| parameter | term | views |
|---|---|---|
{terms}

Camera histograms (5-degree bins) are in `stats.json`; the median upsampling factor
(panorama pixels per crop pixel at the centre) is {stats["upsampling_factor_median"]:.3f}.

## Photographic guidance

{photography_card(stats["photography"])}

## Sources and licences (panoramas)

| source | panoramas |
|---|---|
{sources}

| licence | panoramas |
|---|---|
{licenses}

## Provenance

{provenance_card(stats["provenance"])}

## Reading

With Hugging Face `datasets` (every member decoded: images as PIL images, json as a dict):

```python
from datasets import load_dataset

from puffin4m.outputs.reader import camera_map_from_sample

dataset = load_dataset("webdataset", data_files={{"train": "{task}-*.tar"}}, split="train")
sample = dataset[0]
image, labels = sample["jpg"], sample["json"]
camera_map = camera_map_from_sample(sample)  # (3, h, w) float32, from the json's camera
```

Streaming into a torch `DataLoader` with `webdataset`, each worker reading its own shards:

```python
import torch
import webdataset as wds

from puffin4m.outputs.reader import with_camera_map

dataset = (
    wds.WebDataset("{_shard_range(task, shards)}", shardshuffle=False)
    .decode("rgb")  # jpg: float (h, w, 3) in [0, 1]; json: dict; camera.npy: array
    .map(with_camera_map)  # adds "camera_map", computed from the json's camera
)
loader = torch.utils.data.DataLoader(dataset, batch_size=None, num_workers=4)
for sample in loader:
    image, camera_map, labels = sample["jpg"], sample["camera_map"], sample["json"]
```

Random access with `wids` (one index per task):

```python
import wids

dataset = wids.ShardListDataset("{task}.wids.json")
sample = dataset[0]  # ".jpg": a PIL image, ".json": a dict
```
"""


class WebDatasetWriter:
    """The shards stage's format: tar shards that webdataset, wids and Hugging Face read."""

    name = "webdataset"

    def write(
        self, dataset: Dataset, dest: Path, settings: ShardsConfig, executor: Executor
    ) -> dict:
        return write(dataset, dest, settings, executor)
