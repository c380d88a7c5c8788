"""Stage `shards`: every training sample joined into WebDataset tar shards per task set.

The samples are the rows of the render stage's tables (single views, cross-view pairs, camera
trajectories when it drew them) and the aesthetic stage's labelled groups, from training panoramas only: the split is an
allow-list (no split, no shards), so a held-out or later-ingested panorama never leaks into
training. The format is `puffin4m.outputs.webdataset`; `dataset(ctx)` is what every writer
(`puffin4m export --layout NAME`) takes.
"""

from __future__ import annotations

import json
from pathlib import Path

from puffin4m.engine.atomic import write_bytes
from puffin4m.engine.layout import Layout
from puffin4m.engine.lease import STATE_DIR
from puffin4m.engine.stage import Context, Stage
from puffin4m.outputs import WRITERS, provenance
from puffin4m.outputs.dataset import TASK_SETS, Dataset, TaskSet

_INITIAL_TERMS = ("roll_term", "pitch_term", "vfov_term", "vocabulary")


def guidance_rows(layout: Layout) -> list[dict]:
    """Photography samples of the groups the aesthetic stage labelled (none before it ran),
    with the photographic terms of their initial views."""
    initial = {
        row["group_id"]: row for row in layout.render_rows("photography") if row["member"] == 0
    }
    return [
        {**{k: initial[row["group_id"]][k] for k in _INITIAL_TERMS}, **row}
        for row in layout.guidance_rows()
    ]


def sequence_rows(layout: Layout) -> list[dict]:
    """One row per camera trajectory: the first view's camera, the files and every view's row."""
    sequences: dict[str, list[dict]] = {}
    for row in layout.render_rows("sequences"):
        sequences.setdefault(row["sequence_id"], []).append(row)
    camera = ("roll", "pitch", "yaw", "vfov", "width", "height", "focal")
    rows = []
    for sequence_id, views in sequences.items():
        steps = sorted(views, key=lambda row: row["member"])
        rows.append(
            {
                "sequence_id": sequence_id,
                "pano_id": steps[0]["pano_id"],
                **{k: steps[0][k] for k in camera},
                "files": [step["file"] for step in steps],
                "steps": steps,
            }
        )
    return rows


RENDER_TABLES = {"single": "labels", "cross_view": "cross_view"}  # task set -> render table


def task_rows(layout: Layout, task: TaskSet) -> list[dict]:
    """Every row of a task set, any panorama."""
    if task.name == "photography":
        return guidance_rows(layout)
    if task.name == "sequence":
        return sequence_rows(layout)
    return layout.render_rows(RENDER_TABLES[task.name])


def made(layout: Layout, task: TaskSet) -> bool:
    """Whether the run makes samples of a task: camera trajectories only when render drew them."""
    return task.name != "sequence" or layout.render_table("sequences").is_file()


def training_rows(layout: Layout, task: TaskSet = TASK_SETS[0]) -> list[dict]:
    """A task's rows from training panoramas only, in key order."""
    train = layout.train_ids()
    rows = (row for row in task_rows(layout, task) if row["pano_id"] in train)
    return sorted(rows, key=lambda row: row[task.key])


def dataset(ctx: Context) -> Dataset:
    """The training samples of OUT, for any writer."""
    ingested = ctx.layout.ingest_table().to_pylist()
    return Dataset(
        ctx.layout,
        {
            task.name: training_rows(ctx.layout, task)
            for task in TASK_SETS
            if made(ctx.layout, task)
        },
        {row["pano_id"]: row for row in ingested},
        ctx.config.seed,
        provenance.provenance(ctx.layout, ctx.config),
        ctx.config.render.sizes,
    )


class Shards(Stage):
    name = "shards"
    reads = ("ingest", "split", "render", "caption", "aesthetic")

    def run(self, ctx: Context) -> dict:
        """Write the shards of every task set whose plan is not written yet; when all are
        written, the completion record (every task set's plan digest) last."""
        writer = WRITERS["webdataset"]
        summary = writer.write(dataset(ctx), ctx.layout.shards_dir, ctx.config.shards, ctx.executor)
        if not any("failed" in facts for facts in summary.values()):
            record = {"plans": _plan_digests(ctx.layout), "tasks": summary}
            write_bytes(_completion_path(ctx.layout), json.dumps(record, sort_keys=True).encode())
        return summary

    def status(self, ctx: Context) -> dict:
        """done, with the samples of each shard group, when the last completion record names
        every group's current plan; else pending (a run stopped part-way, or a plan changed)."""
        try:
            record = json.loads(_completion_path(ctx.layout).read_text())
        except (OSError, ValueError):
            return {"state": "pending"}
        current = _plan_digests(ctx.layout)
        finished = [g for g, digest in current.items() if record["plans"].get(g) == digest]
        counts = {g: record["tasks"][g]["samples"] for g in finished if g in record["tasks"]}
        done = bool(current) and len(finished) == len(current) == len(record["plans"])
        return {"state": "done" if done else "pending", **counts}


def _completion_path(layout: Layout) -> Path:
    return layout.root / STATE_DIR / "shards.done.json"


def _plan_digests(layout: Layout) -> dict[str, str]:
    """The plan digest of every shard group (a task set, or a task set and a size bucket)."""
    return {
        plan.name.removesuffix(".plan.json"): json.loads(plan.read_text())["digest"]
        for plan in sorted(layout.shards_dir.glob("*.plan.json"))
    }


STAGE = Shards()
