"""Stage `ingest`: find panoramas, hash and validate them, carry source and licence metadata.

OUT/ingest/panoramas.parquet holds one row per distinct panorama content: its id (the first 64
bits of the file's SHA-256), the path, the other paths with the same bytes (`duplicates`), the
header facts, the SHA-256 of its mask file if it has one, status (ok or failed, with the
reason), source, licence and any per-panorama columns of a metadata CSV. Every entry of the
folder named like an image that is not a regular file (a dangling or looping link, a FIFO, a
directory) has a failed row saying so. Every later stage works from the rows with status ok.

Re-running reuses a file's hash while its size, modification time, inode and change time are
unchanged (the cheap check), and its header decision while the [ingest] limits and its mask
are too; a file that could not be read is always tried again (a transient failure is never a
final result). The table is rewritten only when it changes, so a finished run's ingest is a
no-op.
"""

from __future__ import annotations

import csv
import functools
import hashlib
import os
from collections import Counter
from pathlib import Path

import pyarrow as pa

from puffin4m.engine import chunks, storage, tables
from puffin4m.engine.errors import BadArguments, MissingInput
from puffin4m.engine.layout import file_signature
from puffin4m.engine.stage import Context, Stage, reason_kind
from puffin4m.engine.storage import file_sha256
from puffin4m.imaging.panorama_io import (
    PanoramaError,
    PanoramaLimits,
    find_entries,
    mask_path_for,
    probe,
)

PANO_ID_HEX = 16  # panorama ids are the first 64 bits of the file's SHA-256
_HEADER = ("format", "width", "height", "channels", "bit_depth", "is_float", "has_alpha")


def _unreadable_sha(path: str) -> str:
    """The stand-in hash of a file that could not be read (its row is tried again)."""
    return hashlib.sha256(f"path:{path}".encode()).hexdigest()


def _mask_sha256(path: str | Path) -> str | None:
    try:
        return file_sha256(mask_path_for(path))
    except FileNotFoundError:
        return None
    except OSError as error:
        return f"unreadable mask ({error.strerror})"


def _limits_key(limits: PanoramaLimits) -> str:
    return chunks.fingerprint(limits)[:16]


def describe(path: str | Path, limits: PanoramaLimits, sha256: str | None = None) -> dict:
    """Hash (unless known) and header facts of one file; a failed row (with the reason) if it
    is unusable."""
    size, mtime_ns, inode, ctime_ns = file_signature(path)
    row = {
        "path": str(path),
        "bytes": size,
        "mtime_ns": mtime_ns,
        "inode": inode,
        "ctime_ns": ctime_ns,
        "status": "ok",
        "reason": None,
        "limits": _limits_key(limits),
        "mask_sha256": _mask_sha256(path),
    }
    try:
        row["sha256"] = sha256 or file_sha256(path)
    except OSError as error:
        row["sha256"] = _unreadable_sha(str(path))
        return {**row, "status": "failed", "reason": f"{path}: cannot read ({error.strerror})"}
    try:
        info = probe(path, limits)
    except PanoramaError as error:
        return {**row, "status": "failed", "reason": str(error)}
    return {**row, **{key: getattr(info, key) for key in _HEADER}}


def _describe_entry(entry: str | Path | tuple[str | Path, str], limits: PanoramaLimits) -> dict:
    """describe() of a path to hash, or of (path, known sha256) to check the header of."""
    if isinstance(entry, tuple):
        return describe(entry[0], limits, entry[1])
    return describe(entry, limits)


def _entry_row(path: str | Path, reason: str) -> dict:
    """The failed row of an entry that is not a usable file (tried again by the next run)."""
    return {
        "path": str(path),
        "sha256": _unreadable_sha(str(path)),
        "status": "failed",
        "reason": f"{path}: {reason}",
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


def _metadata_for(path: str, pano_dir: str | Path, metadata: dict) -> dict[str, str]:
    relative = os.path.relpath(path, pano_dir)
    for key in (relative, storage.base_name(path), path):
        if key in metadata:
            return metadata[key]
    return {}


def _previous_rows(table_path: Path) -> dict[str, dict]:
    """Rows of the last run by path, with the table's own columns only (not the CSV's)."""
    if not table_path.exists():
        return {}
    return {
        row["path"]: {k: row.get(k) for k in tables.PANORAMAS.names}
        for row in tables.read_table(table_path).to_pylist()
    }


def _reuse(
    cached: dict | None, path: str | Path, limits: PanoramaLimits
) -> dict | str | Path | tuple:
    """The cached row of a file while still true, (path, sha256) when only its header and mask
    must be checked again, else the path (hash it again)."""
    if cached is None or cached["sha256"] == _unreadable_sha(str(path)):
        return path
    if (cached["bytes"], cached["mtime_ns"], cached["inode"], cached["ctime_ns"]) != (
        file_signature(path)
    ):
        return path
    if cached["limits"] != _limits_key(limits) or cached["mask_sha256"] != _mask_sha256(path):
        return path, cached["sha256"]
    return cached


def ingest(ctx: Context) -> dict:
    """Write OUT/ingest/panoramas.parquet for every panorama file under the input folder."""
    if ctx.inputs.pano_dir is None:
        raise BadArguments("ingest needs the folder of panoramas (--pano-dir)")
    pano_dir, config, executor = storage.location(ctx.inputs.pano_dir), ctx.config, ctx.executor
    source, license = ctx.inputs.source, ctx.inputs.license
    metadata = _read_metadata(ctx.inputs.meta)
    previous = _previous_rows(ctx.layout.panoramas_table)
    paths, others = find_entries(pano_dir)
    if not paths and not others:
        raise MissingInput(
            f"no panoramas in {pano_dir}: no image files found (searched recursively)"
        )
    known, todo = [], []
    for path in paths:
        reused = _reuse(previous.get(str(path)), path, config.limits)
        (known if isinstance(reused, dict) else todo).append(reused)
    lost = lambda entry, reason: _entry_row(entry[0] if isinstance(entry, tuple) else entry, reason)
    described = known + list(
        executor.map(
            functools.partial(_describe_entry, limits=config.limits),
            todo,
            desc="ingest",
            unit="file",
            on_failure=lost,
        )
    )
    described += [_entry_row(path, reason) for path, reason in others]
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
    table = table.sort_by([("path", "ascending")])
    target = ctx.layout.panoramas_table
    if not (target.exists() and tables.read_table(target).equals(table)):
        tables.write_arrow(target, table)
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
