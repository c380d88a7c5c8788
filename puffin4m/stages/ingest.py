"""Stage `ingest`: find panoramas, hash and validate them, carry source and licence metadata.

OUT/ingest/panoramas.parquet holds one row per distinct panorama content: its id (the first 64
bits of the file's SHA-256), the path, the other paths with the same bytes (`duplicates`), the
header facts, status (ok or failed, with the reason), source, licence and any per-panorama
columns of a metadata CSV. Every later stage works from the rows with status ok.

Re-running reuses the rows of files whose path, size and modification time are unchanged.
"""

from __future__ import annotations

import csv
import functools
import hashlib
import os
from collections import Counter
from pathlib import Path

import pyarrow as pa

from puffin4m.engine import tables
from puffin4m.engine.errors import BadArguments
from puffin4m.engine.stage import Context, Stage, reason_kind
from puffin4m.imaging.panorama_io import (
    PanoramaError,
    PanoramaLimits,
    file_sha256,
    find_panoramas,
    probe,
)

PANO_ID_HEX = 16  # panorama ids are the first 64 bits of the file's SHA-256


def describe(path: Path, limits: PanoramaLimits) -> dict:
    """Hash and header facts of one file; a failed row (with the reason) if it is unusable."""
    stat = path.stat()
    row = {
        "path": str(path),
        "bytes": stat.st_size,
        "mtime_ns": stat.st_mtime_ns,
        "status": "ok",
        "reason": None,
    }
    try:
        row["sha256"] = file_sha256(path)
    except OSError as error:
        row["sha256"] = hashlib.sha256(f"path:{path}".encode()).hexdigest()
        return {**row, "status": "failed", "reason": f"{path}: cannot read ({error.strerror})"}
    try:
        info = probe(path, limits)
    except PanoramaError as error:
        return {**row, "status": "failed", "reason": str(error)}
    return {
        **row,
        "format": info.format,
        "width": info.width,
        "height": info.height,
        "channels": info.channels,
        "bit_depth": info.bit_depth,
        "is_float": info.is_float,
        "has_alpha": info.has_alpha,
    }


def _read_metadata(path: str | Path | None) -> dict[str, dict[str, str]]:
    """Per-panorama columns from a CSV keyed by a `path` or `file` column (file name or path)."""
    if path is None:
        return {}
    with open(path, newline="") as handle:
        reader = csv.DictReader(handle)
        key = next((k for k in ("path", "file") if k in (reader.fieldnames or [])), None)
        if key is None:
            raise BadArguments(f"{path}: needs a 'path' or 'file' column, has {reader.fieldnames}")
        return {row[key]: {k: v for k, v in row.items() if k != key} for row in reader}


def _metadata_for(path: str, pano_dir: Path, metadata: dict) -> dict[str, str]:
    relative = os.path.relpath(path, pano_dir)
    for key in (relative, Path(path).name, path):
        if key in metadata:
            return metadata[key]
    return {}


def _previous_rows(table_path: Path) -> dict[tuple, dict]:
    if not table_path.exists():
        return {}
    rows = tables.read_table(table_path).to_pylist()
    return {(r["path"], r["bytes"], r["mtime_ns"]): r for r in rows}


def ingest(ctx: Context) -> dict:
    """Write OUT/ingest/panoramas.parquet for every panorama file under the input folder."""
    if ctx.inputs.pano_dir is None:
        raise BadArguments("ingest needs the folder of panoramas (--pano-dir)")
    pano_dir, config, executor = Path(ctx.inputs.pano_dir), ctx.config, ctx.executor
    source, license = ctx.inputs.source, ctx.inputs.license
    metadata = _read_metadata(ctx.inputs.meta)
    previous = _previous_rows(ctx.layout.panoramas_table)
    paths = find_panoramas(pano_dir)
    known, todo = [], []
    for path in paths:
        stat = path.stat()
        cached = previous.get((str(path), stat.st_size, stat.st_mtime_ns))
        (known if cached else todo).append(cached or path)
    described = known + list(
        executor.map(
            functools.partial(describe, limits=config.limits), todo, desc="ingest", unit="file"
        )
    )
    rows = _collapse_duplicates(described)
    extra_columns = sorted({k for m in metadata.values() for k in m})
    for row in rows:
        row["pano_id"] = row["sha256"][:PANO_ID_HEX]
        row["source"] = source or row.get("source")
        row["license"] = license or row.get("license")
        row.update(_metadata_for(row["path"], pano_dir, metadata))
    schema = tables.PANORAMAS
    for column in extra_columns:
        if column not in schema.names:
            schema = schema.append(pa.field(column, pa.string()))
    table = pa.Table.from_pylist([{k: r.get(k) for k in schema.names} for r in rows], schema=schema)
    tables.write_arrow(ctx.layout.panoramas_table, table.sort_by([("path", "ascending")]))
    counts = {status: sum(r["status"] == status for r in rows) for status in ("ok", "failed")}
    return {"panoramas": counts, "duplicates": sum(len(r["duplicates"]) for r in rows)}


def _collapse_duplicates(rows: list[dict]) -> list[dict]:
    """One row per content hash (the first path in sorted order) listing the other paths."""
    first: dict[str, dict] = {}
    for row in sorted(rows, key=lambda r: r["path"]):
        row = {**row, "duplicates": []}
        if row["sha256"] in first:
            first[row["sha256"]]["duplicates"].append(row["path"])
        else:
            first[row["sha256"]] = row
    return list(first.values())


class Ingest(Stage):
    name = "ingest"
    reads = ()
    in_shard_jobs = True  # every --shard job plans its chunks from the ingest table

    def run(self, ctx: Context) -> dict:
        return ingest(ctx)

    def status(self, ctx: Context) -> dict:
        rejected = ctx.layout.rejected_panoramas()
        return {
            "state": "done",
            "ok": len(ctx.layout.panoramas()),
            "failed": len(rejected),
            "reasons": Counter(reason_kind(reason, item.path) for item, reason in rejected),
        }


STAGE = Ingest()
