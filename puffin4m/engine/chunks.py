"""Work units: panoramas grouped into chunks by the leading hex digits of their id.

A chunk is what a worker processes and what appears atomically on disk (a folder written aside,
then renamed, with a manifest naming its panoramas and inputs). Chunk membership depends only
on the ids, so adding panoramas only redoes the chunks they fall in; a chunk is done when its
folder exists with a manifest matching the planned chunk. `--shard I/N` takes the chunks whose
number is I modulo N, so N independent jobs split the work without talking to each other.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa

from puffin4m.engine import tables
from puffin4m.engine.atomic import atomic_directory, remove_temporaries
from puffin4m.engine.config import PipelineConfig
from puffin4m.engine.errors import MissingInput
from puffin4m.engine.executor import Executor
from puffin4m.engine.layout import Layout

MANIFEST = "manifest.json"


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


def fingerprint_files(paths: list[Path]) -> str:
    """Digest of input files' bytes: a chunk is redone when what it was made from changes."""
    digest = hashlib.sha256()
    for path in paths:
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def _manifest(chunk: Chunk) -> dict:
    return {"chunk": chunk.chunk_id, "pano_ids": list(chunk.pano_ids), "inputs": chunk.fingerprint}


def is_done(folder: Path, chunk: Chunk) -> bool:
    manifest = folder / chunk.chunk_id / MANIFEST
    return manifest.is_file() and json.loads(manifest.read_text()) == _manifest(chunk)


def chunk_folders(folder: Path) -> list[Path]:
    """Finished chunk folders (temporaries of interrupted writes are not listed)."""
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.is_dir() and (p / MANIFEST).is_file())


def write_chunk(folder: Path, chunk: Chunk, fill: Callable[[Path], None]) -> None:
    """fill(tmp) writes the chunk's outputs into a temporary folder, which then replaces
    folder/<chunk_id> whole, manifest included."""
    with atomic_directory(folder / chunk.chunk_id) as tmp:
        fill(tmp)
        (tmp / MANIFEST).write_text(json.dumps(_manifest(chunk), indent=1))


def merged_table(
    folder: Path,
    planned: list[Chunk],
    name: str,
    schema,
    sort_by: list[str],
    extra_rows: Sequence[dict] = (),
):
    """One table from every planned chunk's `name` table (plus extra rows), sorted: the same
    for any executor or worker count. Raises when a chunk is not done (a --shard job missing)."""
    folders = [folder / chunk.chunk_id for chunk in planned]
    missing = [f.name for f in folders if not (f / MANIFEST).is_file()]
    if missing:
        raise MissingInput(
            f"{folder}: chunks not done yet: {missing[:5]}"
            f"{'...' if len(missing) > 5 else ''} (run the remaining --shard jobs, "
            "or run without --shard)"
        )
    parts = [
        tables.concat_tables([f / name for f in folders], schema, sort_by),
        pa.Table.from_pylist(list(extra_rows), schema=schema),
    ]
    return pa.concat_tables(parts).sort_by([(column, "ascending") for column in sort_by])


def run_chunks(
    folder: Path,
    chunks: list[Chunk],
    work: Callable[[Chunk], object],
    executor: Executor,
    desc: str,
    redo: Callable[[Path], bool] = lambda p: False,
) -> int:
    """Run `work` on every chunk not done yet (or whose folder `redo` asks to redo);
    returns how many ran."""
    remove_temporaries(folder)
    todo = [c for c in chunks if not is_done(folder, c) or redo(folder / c.chunk_id)]
    for _ in executor.map(work, todo, desc=desc):
        pass
    return len(todo)


def panorama_chunks(layout: Layout, config: PipelineConfig) -> list[Chunk]:
    """The chunks of the panoramas ingest accepted (ids only): every chunked stage's plan."""
    return plan(layout.panoramas(), config.pipeline.chunk_digits)
