"""The WebDataset format layer: samples (key + members) into a tar shard, reproducibly.

A thin wrapper over webdataset's TarWriter with every tar header field fixed (mtime 0, fixed
owner, mode 0444), so the same samples give the same bytes on any machine; it also records where
each sample starts and ends in the tar, for the per-shard index (random access, as wids does).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

import webdataset as wds

from puffin4m.engine.atomic import atomic_path

OWNER = "puffin4m"


def check_key(key: str) -> str:
    """WebDataset splits member names at the first dot: a key must not contain one."""
    if not key or "." in key or "/" in key:
        raise ValueError(f"sample key must be non-empty without '.' or '/': {key!r}")
    return key


def write_shard(path: str | os.PathLike, samples: Iterable[dict[str, bytes]]) -> list[dict]:
    """Write samples ({'__key__': key, member: bytes, ...}) to a tar that appears atomically;
    returns one {'key', 'offset', 'size'} per sample (byte span in the tar)."""
    spans = []
    with atomic_path(path) as tmp, open(tmp, "wb") as stream:
        writer = wds.TarWriter(stream, user=OWNER, group=OWNER, mtime=0, encoder=False)
        for sample in samples:
            start = writer.tarstream.offset
            writer.write(
                {
                    "__key__": check_key(sample["__key__"]),
                    **{k: v for k, v in sample.items() if k != "__key__"},
                }
            )
            spans.append(
                {"key": sample["__key__"], "offset": start, "size": writer.tarstream.offset - start}
            )
        writer.close()
    return spans


def tar_member_bytes(payload: int) -> int:
    """Bytes a member of `payload` bytes takes in a tar: a 512-byte header plus padded data."""
    return 512 + -(-payload // 512) * 512


def shard_name(task: str, index: int) -> str:
    return f"{task}-{index:06d}.tar"


def wids_index(name: str, shards: list[tuple[str, int, int]]) -> dict:
    """The wids dataset description: shard file names with their sample counts and sizes."""
    return {
        "__kind__": "wids-shard-index-v1",
        "wids_version": 1,
        "name": name,
        "shardlist": [
            {"url": url, "nsamples": count, "filesize": size} for url, count, size in shards
        ],
    }


def shard_paths(folder: Path, task: str) -> list[Path]:
    return sorted(folder.glob(f"{task}-[0-9][0-9][0-9][0-9][0-9][0-9].tar"))
