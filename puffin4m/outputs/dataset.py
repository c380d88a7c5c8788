"""What every dataset writer takes: the training samples of one OUT, by task set.

A task set says what a sample of it is (its key column, its image members, its json
document); `Dataset` holds the rows of each task set (training panoramas only, in key order),
the ingest rows they come from, and the output folder to read crops and captions from. The
shards stage builds it; a writer (`puffin4m.outputs.WRITERS`) turns it into one format.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from puffin4m.engine.config import ShardsConfig
from puffin4m.engine.executor import Executor
from puffin4m.engine.layout import Layout
from puffin4m.outputs import samples


@dataclass(frozen=True)
class TaskSet:
    """A task set's samples: the key column, the image members (member name, file column) and
    the json document of a row. The main image is `jpg`; its camera is the row's roll, pitch,
    yaw, vfov, width and height."""

    name: str
    key: str
    images: tuple[tuple[str, str], ...]
    document: Callable[[dict, dict, dict | None], dict]
    # more image members, (member, file) per row, for samples of several views
    more_images: Callable[[dict], list[tuple[str, str]]] = lambda row: []

    def image_files(self, row: dict) -> list[tuple[str, str]]:
        """(member name, file relative to the render folder) of every image of a sample."""
        return [(name, row[column]) for name, column in self.images] + self.more_images(row)


TASK_SETS = (
    TaskSet("single", "view_id", (("jpg", "file"),), samples.single_view),
    TaskSet(
        "cross_view", "pair_id", (("init.jpg", "init_file"), ("jpg", "file")), samples.cross_view
    ),
    TaskSet(
        "photography", "group_id", (("jpg", "file"), ("best.jpg", "best_file")), samples.photography
    ),
    TaskSet(
        "sequence",
        "sequence_id",
        (),
        samples.sequence,
        more_images=lambda row: [(f"{k:02d}.jpg", file) for k, file in enumerate(row["files"])],
    ),
)
TASKS = {task.name: task for task in TASK_SETS}


@dataclass(frozen=True)
class Dataset:
    """The samples of every task set of one OUT, as the writers take them."""

    layout: Layout
    rows: Mapping[str, list[dict]]  # task name -> rows in key order (the tasks the run made)
    panoramas: Mapping[str, dict]  # ingest rows by pano_id
    seed: int
    provenance: Mapping | None = None  # what made it (puffin4m.outputs.provenance)
    sizes: tuple[tuple[int, int], ...] = ()  # the single views' size buckets, if any

    def image(self, row: dict, column: str) -> Path:
        """The crop a row's file column names."""
        return self.layout.render_dir / row[column]

    def groups(self, task: TaskSet) -> list[tuple[str, list[dict]]]:
        """A task's sample groups: for the single views of a run with size buckets, one per
        bucket, named <task>_<width>x<height> (so that a loader batches by size); else the
        task alone."""
        rows = self.rows[task.name]
        if task.name != "single" or not self.sizes:
            return [(task.name, rows)]
        return [
            (f"{task.name}_{w}x{h}", [r for r in rows if (r["width"], r["height"]) == (w, h)])
            for w, h in self.sizes
        ]


class DatasetWriter(Protocol):
    """Writes a dataset in one format into DEST; returns a summary of what it wrote."""

    name: str

    def write(
        self, dataset: Dataset, dest: Path, settings: ShardsConfig, executor: Executor
    ) -> dict: ...
