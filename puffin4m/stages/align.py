"""Stage `align`: the gravity of every panorama (puffin4m.imaging.alignment), and the R_align render uses.

Layout of OUT/align/:
  chunks/<chunk>/alignments.parquet        one row per panorama of the chunk (chunks as in
                                           `render`; each chunk folder appears whole)
  chunks/<chunk>/aligned/<pano_id>.jpg     with --write-aligned: the upright panorama, plus
  chunks/<chunk>/aligned/<pano_id>.mask.png  its validity mask when pixels are missing
  alignments.parquet                       every chunk and ingest's rejections, sorted by pano_id
                                           (written when no --shard is given)

Render reads `Layout.rotations(policy)`; the upright copies are only for people who want them.
A chunk is keyed by its panoramas' content and masks, the config sections alignment reads and
VERSION; a chunk whose worker died has failed rows saying so, done again by --retry-failed.
Failure reasons do not name the file (the row does), so equal problems count together.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from puffin4m.engine import chunks, tables
from puffin4m.engine.config import PipelineConfig
from puffin4m.engine.layout import Layout, PanoramaFile, policy_rotation
from puffin4m.engine.stage import Context, Stage, chunk_status, table_status
from puffin4m.geometry.camera import direction_to_equirect, equirect_to_direction
from puffin4m.imaging import alignment
from puffin4m.imaging.panorama_io import (
    Panorama,
    PanoramaError,
    mask_path_for,
    read_panorama,
    write_image,
)
from puffin4m.imaging.renderer import bilinear_equirect

VERSION = 1  # of what a chunk's outputs are, given its inputs: raised when the code changes them
BLOCK_ROWS = 256  # rows of an upright panorama resampled at once: bounds temporary memory


def upright_panorama(image: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """The panorama as seen in the world frame: pixel d_world samples the captured image (H, W)
    or (H, W, C) at d_pano = R_align^T @ d_world, bilinearly (seam and poles wrap). With
    rotation = T^T this instead tilts an upright panorama into one whose R_align is T."""
    image = np.ascontiguousarray(image)  # grey files decode as a broadcast view
    height, width = image.shape[:2]
    out = np.empty_like(image)
    columns = np.arange(width, dtype=float)[None, :]
    for start in range(0, height, BLOCK_ROWS):
        rows = np.arange(start, min(start + BLOCK_ROWS, height), dtype=float)[:, None]
        world = equirect_to_direction(*np.broadcast_arrays(columns, rows), width, height)
        u, v = direction_to_equirect(world @ rotation, width, height)  # rows of R^T @ d
        block = bilinear_equirect(image, u.astype(np.float32), v.astype(np.float32))
        out[start : start + len(rows)] = block.reshape(out[start : start + len(rows)].shape)
    return out


def _row(pano_id: str, path: str, status: str, reason: str | None = None, **facts) -> dict:
    row = {name: None for name in tables.ALIGNMENTS.names}
    row.update(
        pano_id=pano_id,
        path=path,
        status=status,
        reason=reason,
        confidence=0.0,
        lines=0,
        vertical_lines=0,
        method=alignment.METHOD,
        method_version=alignment.VERSION,
    )
    row.update(facts)
    return row


def gravity_row(pano_id: str, path: str, gravity: alignment.Gravity) -> dict:
    """A row of the alignments table from an estimate."""
    found = gravity.rotation is not None
    return _row(
        pano_id,
        path,
        gravity.status,
        gravity.reason,
        rotation=gravity.rotation.ravel().tolist() if found else None,
        up=gravity.up.tolist() if found else None,
        tilt=gravity.tilt,
        confidence=gravity.confidence,
        uncertainty=gravity.uncertainty,
        lines=gravity.lines,
        vertical_lines=gravity.vertical_lines,
        method=gravity.method,
    )


def measure(
    pano_id: str, path: str, config: PipelineConfig, source: PanoramaFile | None = None
) -> tuple[Panorama | None, dict]:
    """Decode one panorama and estimate its gravity: (the panorama, None if unreadable or
    changed since ingest (`source`); its row)."""
    changed = source.changed() if source is not None else None
    if changed:
        return None, _row(pano_id, path, "failed", changed)
    try:
        pano = read_panorama(path, config.limits, config.tonemap)
    except PanoramaError as error:
        return None, _row(pano_id, path, "failed", error.reason)
    return pano, gravity_row(pano_id, path, alignment.estimate_gravity(pano.rgb, config.align))


def write_upright(
    pano: Panorama, rotation: np.ndarray, folder: Path, pano_id: str, quality: int
) -> str:
    """Write the upright panorama (and its mask) into folder/aligned; its path relative to the
    folder."""
    path = folder / "aligned" / f"{pano_id}.jpg"
    path.parent.mkdir(exist_ok=True)
    write_image(path, upright_panorama(pano.rgb, rotation), quality=quality)
    if pano.valid is not None:
        mask = upright_panorama(pano.valid.astype(np.uint8) * 255, rotation) >= 128
        write_image(mask_path_for(path), mask.astype(np.uint8) * 255)
    return f"aligned/{path.name}"


def align_chunk(chunk: chunks.Chunk, layout: Layout, config: PipelineConfig) -> None:
    """Estimate every panorama of a chunk (and write its upright copy) into its own folder."""

    def fill(folder: Path) -> None:
        rows = []
        for item in chunk.items:
            pano, row = measure(item.pano_id, item.path, config, item)
            rotation = policy_rotation(row, config.align.policy) if pano is not None else None
            if config.align.write_aligned and rotation is not None:
                row["aligned_file"] = f"chunks/{chunk.chunk_id}/" + write_upright(
                    pano, rotation, folder, item.pano_id, config.render.jpeg_quality
                )
            rows.append(row)
        tables.write_table(folder / "alignments.parquet", rows, tables.ALIGNMENTS)

    chunks.write_chunk(layout.chunks_dir("align"), chunk, fill)


def align(ctx: Context) -> dict:
    """Align every chunk not done yet (of this --shard only, if given); merge without --shard.
    With [align] write_aligned, chunks done without upright copies are done again."""
    layout, config = ctx.layout, ctx.config
    planned = plan(layout, config)
    work = functools.partial(align_chunk, layout=layout, config=config)
    write_aligned = config.align.write_aligned
    lacks_copies = lambda folder: write_aligned and not (folder / "aligned").is_dir()
    ran = chunks.run_chunks(
        layout.chunks_dir("align"),
        chunks.select_shard(planned, ctx.shard),
        work,
        ctx.executor,
        "align",
        redo=lacks_copies,
        retry_failed=ctx.retry_failed,
    )
    summary = {"chunks": len(planned), "chunks_run": ran}
    if ctx.shard is None:
        summary.update(merge(layout, planned))
    return summary


def plan(layout: Layout, config: PipelineConfig) -> list[chunks.Chunk]:
    """The align chunks (the same as render's), fingerprinted by their inputs."""
    return [
        chunks.Chunk(
            c.chunk_id,
            c.pano_ids,
            c.items,
            chunks.fingerprint(
                VERSION,
                alignment.VERSION,
                config.align,
                config.limits,
                config.tonemap,
                [item.content for item in c.items],
            ),
        )
        for c in chunks.panorama_chunks(layout, config)
    ]


def failed_rows(chunk: chunks.Chunk, reason: str) -> list[dict]:
    """Rows of a chunk whose worker died: each of its panoramas failed with the reason."""
    return [_row(item.pano_id, item.path, "failed", reason) for item in chunk.items]


def merge(layout: Layout, planned: list[chunks.Chunk]) -> dict:
    """alignments.parquet from the planned chunks, plus ingest's rejections as failed rows."""
    rejected = [
        _row(item.pano_id, item.path, "failed", reason.removeprefix(f"{item.path}: "))
        for item, reason in layout.rejected_panoramas()
    ]
    table = chunks.merged_table(
        layout.chunks_dir("align"),
        planned,
        "alignments.parquet",
        tables.ALIGNMENTS,
        ["pano_id"],
        rejected,
        failed_rows,
    )
    tables.write_arrow(layout.alignments_table, table)
    statuses = table["status"].to_pylist()
    return {
        "panoramas": {s: statuses.count(s) for s in sorted(set(statuses))},
        "aligned_files": table.num_rows - table["aligned_file"].null_count,
    }


class Align(Stage):
    name = "align"
    reads = ("ingest",)
    chunked = True

    def run(self, ctx: Context) -> dict:
        return align(ctx)

    def status(self, ctx: Context) -> dict:
        report = chunk_status(ctx.layout.chunks_dir("align"), plan(ctx.layout, ctx.config))
        table = table_status(ctx.layout.alignments_table)
        return (
            {**table, **report}
            if report["state"] == "done"
            else {**report, **{k: v for k, v in table.items() if k != "state"}}
        )


STAGE = Align()
