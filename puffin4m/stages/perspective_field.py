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
from puffin4m.engine.errors import MissingInput
from puffin4m.engine.layout import Layout
from puffin4m.engine.stage import Context, Stage, chunk_status
from puffin4m.geometry.camera import row_lens
from puffin4m.geometry.perspective_fields import camera_map


def map_chunk(chunk: chunks.Chunk, layout: Layout, dtype: str) -> None:
    labels = tables.read_rows(layout.chunks_dir("render") / chunk.chunk_id / "labels.parquet")

    def fill(folder: Path) -> None:
        for row in labels:
            cmap = camera_map(
                row["roll"],
                row["pitch"],
                row["vfov"],
                row["width"],
                row["height"],
                dtype=np.dtype(dtype),
                **row_lens(row),
            )
            np.save(folder / f"{row['view_id']}.npy", cmap)

    chunks.write_chunk(layout.chunks_dir("perspective_field"), chunk, fill)


def plan(ctx: Context) -> list[chunks.Chunk]:
    """One chunk per render chunk of this shard, fingerprinted by that chunk's labels and the
    map type (no labels: a render chunk whose worker died)."""
    planned = []
    render_chunks = chunks.panorama_chunks(ctx.layout, ctx.config)
    render_dir = ctx.layout.chunks_dir("render")
    for chunk in chunks.select_shard(render_chunks, ctx.shard):
        if not (render_dir / chunk.chunk_id / chunks.MANIFEST).is_file():
            raise MissingInput(f"render chunk {chunk.chunk_id} is not done: run render first")
        labels = render_dir / chunk.chunk_id / "labels.parquet"
        fingerprint = chunks.fingerprint(ctx.config.perspective_field.dtype, labels)
        planned.append(chunks.Chunk(chunk.chunk_id, chunk.pano_ids, (), fingerprint))
    return planned


class PerspectiveField(Stage):
    """Stored maps, only when [perspective_field] store is on."""

    name = "perspective_field"
    reads = ("render",)
    chunked = True

    def enabled(self, ctx: Context) -> bool:
        return ctx.config.perspective_field.store

    def run(self, ctx: Context) -> dict:
        """Maps for every rendered view whose chunk is not mapped yet."""
        planned = plan(ctx)
        work = functools.partial(
            map_chunk, layout=ctx.layout, dtype=ctx.config.perspective_field.dtype
        )
        folder = ctx.layout.chunks_dir(self.name)
        ran = chunks.run_chunks(folder, planned, work, ctx.executor, "perspective-field")
        return {"chunks": len(planned), "chunks_run": ran}

    def status(self, ctx: Context) -> dict:
        if not self.enabled(ctx):
            return {"state": "not run"}
        planned = chunks.panorama_chunks(ctx.layout, ctx.config)
        return chunk_status(ctx.layout.chunks_dir(self.name), planned)


STAGE = PerspectiveField()
