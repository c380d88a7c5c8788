"""Stage `align`: the gravity of every panorama (puffin4m.imaging.alignment), and the R_align render uses.

Layout of OUT/align/:
  chunks/<chunk>/alignments.parquet        one row per panorama of the chunk (chunks as in
                                           `render`; each chunk folder appears whole)
  chunks/<chunk>/aligned/<pano_id>.jpg     with --write-aligned: the upright panorama, plus
  chunks/<chunk>/aligned/<pano_id>.mask.png  its validity mask when pixels are missing
  alignments.parquet                       every chunk and ingest's rejections, sorted by pano_id
                                           (written when no --shard is given)

Render reads `rotations(OUT, policy)`; the upright copies are only for people who want them.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from puffin4m.engine import chunks, tables
from puffin4m.engine.config import PipelineConfig
from puffin4m.engine.executor import Executor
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
from puffin4m.stages import ingest

STAGE = "align"
BLOCK_ROWS = 256  # rows of an upright panorama resampled at once: bounds temporary memory


def stage_dir(out: str | Path) -> Path:
    return Path(out) / STAGE


def chunks_dir(out: str | Path) -> Path:
    return stage_dir(out) / "chunks"


def table_path(out: str | Path) -> Path:
    return stage_dir(out) / "alignments.parquet"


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
    )


def measure(pano_id: str, path: str, config: PipelineConfig) -> tuple[Panorama | None, dict]:
    """Decode one panorama and estimate its gravity: (the panorama, None if unreadable; its row)."""
    try:
        pano = read_panorama(path, config.limits, config.tonemap)
    except PanoramaError as error:
        return None, _row(pano_id, path, "failed", str(error))
    return pano, gravity_row(pano_id, path, alignment.estimate_gravity(pano.rgb, config.align))


def policy_rotation(row: dict, policy: str) -> np.ndarray | None:
    """The R_align to render a panorama with: its own when ok, else identity ("keep") or None
    ("skip": not rendered)."""
    if row["status"] == "ok":
        return np.reshape(row["rotation"], (3, 3))
    return np.eye(3) if policy == "keep" else None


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


def align_chunk(
    chunk: chunks.Chunk, out: Path, config: PipelineConfig, write_aligned: bool
) -> None:
    """Estimate every panorama of a chunk (and write its upright copy) into its own folder."""

    def fill(folder: Path) -> None:
        rows = []
        for item in chunk.items:
            pano, row = measure(item.pano_id, item.path, config)
            rotation = policy_rotation(row, config.align.policy) if pano is not None else None
            if write_aligned and rotation is not None:
                row["aligned_file"] = f"chunks/{chunk.chunk_id}/" + write_upright(
                    pano, rotation, folder, item.pano_id, config.render.jpeg_quality
                )
            rows.append(row)
        tables.write_table(folder / "alignments.parquet", rows, tables.ALIGNMENTS)

    chunks.write_chunk(chunks_dir(out), chunk, fill)


def plan(out: str | Path, config: PipelineConfig) -> list[chunks.Chunk]:
    """The align chunks of the panoramas ingest accepted (the same chunks as render's)."""
    return chunks.plan(ingest.panoramas(out), config.pipeline.chunk_digits)


def run(
    out: str | Path,
    config: PipelineConfig,
    executor: Executor = Executor(),
    shard: tuple[int, int] | None = None,
    write_aligned: bool = False,
) -> dict:
    """Align every chunk not done yet (of this --shard only, if given); merge without --shard.
    With write_aligned, chunks done without upright copies are done again."""
    planned = plan(out, config)
    work = functools.partial(align_chunk, out=Path(out), config=config, write_aligned=write_aligned)
    lacks_copies = lambda folder: write_aligned and not (folder / "aligned").is_dir()
    ran = chunks.run_chunks(
        chunks_dir(out),
        chunks.select_shard(planned, shard),
        work,
        executor,
        "align",
        redo=lacks_copies,
    )
    summary = {"chunks": len(planned), "chunks_run": ran}
    if shard is None:
        summary.update(merge(out, planned))
    return summary


def merge(out: str | Path, planned: list[chunks.Chunk]) -> dict:
    """alignments.parquet from the planned chunks, plus ingest's rejections as failed rows."""
    rejected = [
        _row(item.pano_id, item.path, "failed", reason) for item, reason in ingest.failures(out)
    ]
    table = chunks.merged_table(
        chunks_dir(out), planned, "alignments.parquet", tables.ALIGNMENTS, ["pano_id"], rejected
    )
    tables.write_arrow(table_path(out), table)
    statuses = table["status"].to_pylist()
    return {
        "panoramas": {s: statuses.count(s) for s in sorted(set(statuses))},
        "aligned_files": table.num_rows - table["aligned_file"].null_count,
    }


def rotations(out: str | Path, policy: str) -> dict[str, np.ndarray]:
    """The R_align (3, 3) to render each panorama of OUT/align/alignments.parquet with,
    d_pano = R_align^T @ R @ d_c (docs/conventions.md), by pano_id.

    An "ok" panorama maps to its own R_align. One that is no_structure or failed maps to the
    identity under policy "keep" (rendered as captured) and is absent under policy "skip" (not
    rendered). A panorama missing from the table (ingested after align ran) is absent too, so
    callers must run align over the whole ingest table first. Raises FileNotFoundError when
    align has not been run (callers that make alignment optional check table_path(out)).
    """
    if not table_path(out).is_file():
        raise FileNotFoundError(f"no {table_path(out)}: run `puffin4m align --out {out}` first")
    rows = tables.read_table(table_path(out)).select(["pano_id", "status", "rotation"]).to_pylist()
    chosen = {row["pano_id"]: policy_rotation(row, policy) for row in rows}
    return {pano_id: rotation for pano_id, rotation in chosen.items() if rotation is not None}
