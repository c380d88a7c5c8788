"""Stage `perspective-field`: the camera map of every rendered view, from its labels alone.

Maps are a pure function of the labels (docs/conventions.md), so this stage is optional: the
shards carry the labels, and training code can compute maps on the fly
(`puffin4m.outputs.reader.camera_map_from_sample`). Layout of OUT/perspective_field/:
chunks/<chunk>/<view_id>.npy, (3, h, w), float16 unless float32 is asked for; chunks as in
`render`, each redone when its render chunk's labels change.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from puffin4m.engine import chunks, tables
from puffin4m.engine.config import PipelineConfig
from puffin4m.engine.executor import Executor
from puffin4m.geometry.perspective_fields import camera_map
from puffin4m.stages import render

STAGE = "perspective_field"


def chunks_dir(out: str | Path) -> Path:
    return Path(out) / STAGE / "chunks"


def map_chunk(chunk: chunks.Chunk, out: Path, dtype: str) -> None:
    labels = tables.read_table(render.chunks_dir(out) / chunk.chunk_id / "labels.parquet")
    columns = ["view_id", "roll", "pitch", "vfov", "width", "height"]

    def fill(folder: Path) -> None:
        for row in labels.select(columns).to_pylist():
            cmap = camera_map(
                row["roll"],
                row["pitch"],
                row["vfov"],
                row["width"],
                row["height"],
                dtype=np.dtype(dtype),
            )
            np.save(folder / f"{row['view_id']}.npy", cmap)

    chunks.write_chunk(chunks_dir(out), chunk, fill)


def plan(
    out: str | Path, config: PipelineConfig, shard: tuple[int, int] | None = None
) -> list[chunks.Chunk]:
    """One chunk per render chunk of this shard, fingerprinted by that chunk's labels."""
    planned = []
    for chunk in chunks.select_shard(render.plan(out, config), shard):
        labels = render.chunks_dir(out) / chunk.chunk_id / "labels.parquet"
        if not labels.is_file():
            raise RuntimeError(f"render chunk {chunk.chunk_id} is not done: run render first")
        planned.append(
            chunks.Chunk(chunk.chunk_id, chunk.pano_ids, (), chunks.fingerprint_files([labels]))
        )
    return planned


def run(
    out: str | Path,
    config: PipelineConfig,
    executor: Executor = Executor(),
    shard: tuple[int, int] | None = None,
    dtype: str = "float16",
) -> dict:
    """Maps for every rendered view whose chunk is not mapped yet."""
    planned = plan(out, config, shard)
    work = functools.partial(map_chunk, out=Path(out), dtype=dtype)
    ran = chunks.run_chunks(chunks_dir(out), planned, work, executor, "perspective-field")
    return {"chunks": len(planned), "chunks_run": ran}
