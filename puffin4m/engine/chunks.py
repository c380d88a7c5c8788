"""Work units: panoramas grouped into chunks by the leading hex digits of their id.

A chunk is what a worker processes and what appears atomically on disk (a folder written aside,
then renamed, with a manifest naming its panoramas and the fingerprint of everything its output
depends on). Chunk membership depends only on the ids, so adding panoramas only redoes the
chunks they fall in; a chunk is done when its folder exists with a manifest matching the
planned chunk, so a changed input, side input or config section redoes exactly the chunks it
affects. A chunk whose worker died is done as failed: its manifest records the reason, and
`retry_failed` does it again. `--shard I/N` takes the chunks whose number is I modulo N, so N
independent jobs split the work without talking to each other; each claims a chunk before
working on it, so two jobs given the same chunks never write the same one at once.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa

from puffin4m.engine import tables
from puffin4m.engine.atomic import (
    atomic_directory,
    is_temporary,
    remove_temporaries,
    temporary_name,
)
from puffin4m.engine.config import PipelineConfig
from puffin4m.engine.errors import MissingInput
from puffin4m.engine.executor import Executor
from puffin4m.engine.layout import Layout
from puffin4m.engine.lease import owner_alive, owner_token
from puffin4m.engine.mirror import publish_chunk

MANIFEST = "manifest.json"
CLAIMS = ".claims"


@dataclass(frozen=True)
class Chunk:
    chunk_id: str
    pano_ids: tuple[str, ...]
    items: tuple  # the stage's work items, one per panorama, in pano_id order
    fingerprint: str = ""  # digest of the chunk's inputs from earlier stages

    @property
    def number(self) -> int:
        return int(self.chunk_id, 16)


def plan(items: list, digits: int, pano_id: Callable = lambda item: item.pano_id) -> list[Chunk]:
    """Group items by the first `digits` hex digits of their panorama id, in id order."""
    groups: dict[str, list] = {}
    for item in sorted(items, key=pano_id):
        groups.setdefault(pano_id(item)[:digits], []).append(item)
    return [
        Chunk(cid, tuple(pano_id(i) for i in group), tuple(group))
        for cid, group in sorted(groups.items())
    ]


def parse_shard(text: str | None) -> tuple[int, int] | None:
    """'I/N' -> (I, N) with 0 <= I < N."""
    if text is None:
        return None
    try:
        index, count = (int(part) for part in text.split("/"))
    except ValueError:
        raise ValueError(f"--shard must be I/N such as 0/4, got {text!r}")
    if not 0 <= index < count:
        raise ValueError(f"--shard I/N needs 0 <= I < N, got {text!r}")
    return index, count


def select_shard(chunks: list[Chunk], shard: tuple[int, int] | None) -> list[Chunk]:
    if shard is None:
        return chunks
    index, count = shard
    return [chunk for chunk in chunks if chunk.number % count == index]


def _plain(value):
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {"type": type(value).__name__, **dataclasses.asdict(value)}
    if isinstance(value, Path):
        return hashlib.sha256(value.read_bytes()).hexdigest() if value.is_file() else None
    return str(value)


def fingerprint(*parts) -> str:
    """Digest of what an output depends on: config sections (dataclasses), code output
    versions, input rows and the bytes of input files (Paths; None when absent)."""
    text = json.dumps(parts, sort_keys=True, default=_plain)
    return hashlib.sha256(text.encode()).hexdigest()


def _manifest(chunk: Chunk) -> dict:
    return {"chunk": chunk.chunk_id, "pano_ids": list(chunk.pano_ids), "inputs": chunk.fingerprint}


def _read_manifest(folder: Path, chunk_id: str) -> dict | None:
    path = folder / chunk_id / MANIFEST
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def is_done(folder: Path, chunk: Chunk) -> bool:
    """Whether the chunk's folder holds this plan's output (or its recorded failure)."""
    manifest = _read_manifest(folder, chunk.chunk_id)
    return manifest is not None and {
        k: v for k, v in manifest.items() if k != "failed"
    } == _manifest(chunk)


def recorded_failure(folder: Path, chunk_id: str) -> str | None:
    """The failure a chunk folder's manifest records (its worker died), whatever its plan."""
    manifest = _read_manifest(folder, chunk_id)
    return manifest.get("failed") if manifest else None


def failure(folder: Path, chunk: Chunk) -> str | None:
    """Why a done chunk has no output (its worker died), None when it has."""
    manifest = _read_manifest(folder, chunk.chunk_id)
    return manifest.get("failed") if manifest and is_done(folder, chunk) else None


def write_failed(folder: Path, chunk: Chunk, reason: str) -> None:
    """Record that a chunk's worker died (unless the chunk got done before it did)."""
    if is_done(folder, chunk) and failure(folder, chunk) is None:
        return
    with atomic_directory(folder / chunk.chunk_id) as tmp:
        (tmp / MANIFEST).write_text(json.dumps({**_manifest(chunk), "failed": reason}, indent=1))
    publish_chunk(folder / chunk.chunk_id)


def chunk_folders(folder: Path) -> list[Path]:
    """Finished chunk folders (temporaries of interrupted writes are not listed)."""
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.is_dir() and (p / MANIFEST).is_file())


def write_chunk(folder: Path, chunk: Chunk, fill: Callable[[Path], None]) -> None:
    """fill(tmp) writes the chunk's outputs into a temporary folder, which then replaces
    folder/<chunk_id> whole, manifest included (and is published, when OUT is on a store)."""
    with atomic_directory(folder / chunk.chunk_id) as tmp:
        fill(tmp)
        (tmp / MANIFEST).write_text(json.dumps(_manifest(chunk), indent=1))
    publish_chunk(folder / chunk.chunk_id)


def merged_table(
    folder: Path,
    planned: list[Chunk],
    name: str,
    schema,
    sort_by: list[str],
    extra_rows: Sequence[dict] = (),
    failed_rows: Callable[[Chunk, str], list[dict]] = lambda chunk, reason: [],
):
    """One table from every planned chunk's `name` table (plus extra rows, and failed_rows of
    each chunk whose worker died), sorted: the same for any executor or worker count. Raises
    when a chunk is not done (a --shard job missing)."""
    missing = [c.chunk_id for c in planned if not is_done(folder, c)]
    if missing:
        raise MissingInput(
            f"{folder}: chunks not done yet: {missing[:5]}"
            f"{'...' if len(missing) > 5 else ''} (run the remaining --shard jobs, "
            "or run without --shard)"
        )
    failures = {c.chunk_id: failure(folder, c) for c in planned}
    rows = list(extra_rows) + [
        row for c in planned if (why := failures[c.chunk_id]) for row in failed_rows(c, why)
    ]
    parts = [
        tables.concat_tables(
            [folder / c.chunk_id / name for c in planned if not failures[c.chunk_id]],
            schema,
            sort_by,
        ),
        pa.Table.from_pylist(rows, schema=schema),
    ]
    return pa.concat_tables(parts).sort_by([(column, "ascending") for column in sort_by])


def _claim(folder: Path, chunk: Chunk) -> bool:
    """Take the chunk for this process unless a live one holds it (another --shard job). The
    claim file appears whole, by a hard link of a file holding this process's token, which
    fails when the claim exists (also over NFS); a dead holder's claim is taken over. The file
    linked from is a temporary, so a job killed before removing it leaves nothing that lasts."""
    claims, token = folder / CLAIMS, owner_token()
    path = claims / chunk.chunk_id
    for _ in range(3):
        mine = temporary_name(path)
        try:
            claims.mkdir(parents=True, exist_ok=True)
            mine.write_text(token)
            try:
                os.link(mine, path)
                return True
            except FileExistsError:
                holder = path.read_text()
            if holder == token:
                return True
            if owner_alive(holder, folder):
                return False
            path.unlink(missing_ok=True)
        except FileNotFoundError:  # the claims folder was just removed by another job
            continue
        finally:
            mine.unlink(missing_ok=True)
    return False


def _remove_dead_claims(folder: Path) -> None:
    """Drop the claims of jobs that died holding them (also on chunks they finished, which no
    later job claims again)."""
    claims = folder / CLAIMS
    for path in sorted(claims.iterdir()) if claims.is_dir() else []:
        try:
            holder = path.read_text()
        except (FileNotFoundError, IsADirectoryError):
            continue
        if not is_temporary(path) and not owner_alive(holder, folder):
            path.unlink(missing_ok=True)


def _release(folder: Path, chunks: list[Chunk]) -> None:
    """Drop this process's claims, and the claims folder once it is empty."""
    for chunk in chunks:
        path = folder / CLAIMS / chunk.chunk_id
        try:
            if path.read_text() == owner_token():
                path.unlink()
        except FileNotFoundError:
            pass
    try:
        (folder / CLAIMS).rmdir()
    except OSError:  # absent, or another job's claims are in it
        pass


def run_chunks(
    folder: Path,
    chunks: list[Chunk],
    work: Callable[[Chunk], object],
    executor: Executor,
    desc: str,
    redo: Callable[[Path], bool] = lambda p: False,
    retry_failed: bool = False,
) -> int:
    """Run `work` on every chunk not done yet (or whose folder `redo` asks to redo, or whose
    worker died, with retry_failed) that no other live job has claimed; a chunk whose worker
    dies is recorded as failed with the reason. Returns how many ran."""
    folder.mkdir(parents=True, exist_ok=True)
    remove_temporaries(folder)
    remove_temporaries(folder / CLAIMS)
    _remove_dead_claims(folder)
    todo = [
        c
        for c in chunks
        if not is_done(folder, c)
        or redo(folder / c.chunk_id)
        or (retry_failed and failure(folder, c))
    ]
    claimed = [c for c in todo if _claim(folder, c)]
    try:
        for _ in executor.map(
            work,
            claimed,
            desc=desc,
            on_failure=lambda chunk, reason: write_failed(folder, chunk, reason),
        ):
            pass
    finally:
        _release(folder, claimed)
    return len(claimed)


def panorama_chunks(layout: Layout, config: PipelineConfig) -> list[Chunk]:
    """The chunks of the panoramas ingest accepted (ids only): every chunked stage's plan."""
    return plan(layout.panoramas(), config.pipeline.chunk_digits)
