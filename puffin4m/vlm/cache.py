"""The response cache: every settled request, keyed by the hash of its body, in a JSONL file.

Append-only, one record per line, each written with a single write and fsync'd before its view
counts as done, so a run killed at any moment (SIGKILL included) keeps every answer it had
recorded and a resumed run never pays for it again. A torn last line (killed mid-write) is skipped on
reading and closed off before the next append. The last record of a key wins.

Only the byte span of each key's last record is held in memory (a few dozen bytes a request,
whatever the answers' length); records are read back from the file when asked for, so a cache of
millions of requests fits in a worker.

A record is settled when something was answered: `ok` (accepted answer) or `failed` (answers
rejected up to the attempt cap, or a request the endpoint refused). Requests that only met
timeouts, dropped connections and 429/5xx are not recorded, so the next run tries them again.
"""

from __future__ import annotations

import asyncio
import json
import os
from collections.abc import Iterator, Mapping
from pathlib import Path


class _Records(Mapping):
    """key -> record, read from the file through the span of the key's last line."""

    def __init__(self, spans: dict[str, tuple[int, int]], fd: int):
        self._spans, self._fd = spans, fd

    def __getitem__(self, key: str) -> dict:
        offset, length = self._spans[key]
        return json.loads(os.pread(self._fd, length, offset))

    def __iter__(self) -> Iterator[str]:
        return iter(self._spans)

    def __len__(self) -> int:
        return len(self._spans)


class ResponseCache:
    """Settled requests by key, backed by an append-only JSONL file."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._spans: dict[str, tuple[int, int]] = {}  # key -> (offset, length) of its last line
        self.torn_lines = 0
        self._next_sync: asyncio.Future | None = None  # the fsync round new records wait for
        self._syncer: asyncio.Task | None = None
        self._load()
        self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_APPEND, 0o644)
        self._size = os.fstat(self._fd).st_size
        if not self._ends_with_newline():
            self._write(b"\n")  # close off a torn line so the next record starts clean
        self.records = _Records(self._spans, self._fd)

    def _load(self) -> None:
        if not self.path.exists():
            return
        offset = 0
        with self.path.open("rb") as lines:
            for line in lines:
                try:
                    self._spans[json.loads(line)["key"]] = (offset, len(line))
                except (ValueError, KeyError, TypeError):
                    self.torn_lines += line.strip() != b""
                offset += len(line)

    def _ends_with_newline(self) -> bool:
        with self.path.open("rb") as file:
            if file.seek(0, os.SEEK_END) == 0:
                return True
            file.seek(-1, os.SEEK_END)
            return file.read(1) == b"\n"

    def _write(self, data: bytes) -> None:
        self._write_unsynced(data)
        os.fsync(self._fd)

    def _write_unsynced(self, data: bytes) -> None:
        os.write(self._fd, data)
        self._size += len(data)

    def _add(self, record: dict) -> bytes:
        """The record's line, indexed at the end of the file (where it is about to go)."""
        line = self._line(record)
        self._spans[record["key"]] = (self._size, len(line))
        return line

    def get(self, key: str) -> dict | None:
        return self.records.get(key)

    def append(self, record: dict) -> None:
        """Record a settled request durably (record["key"] names it)."""
        self._write(self._add(record))

    async def append_async(self, record: dict) -> None:
        """`append` that does not block the event loop: the line is written at once (a SIGKILL
        from then on keeps it) and returns once an fsync that began after it has ended; records
        appended meanwhile share that fsync (group commit), run in a thread."""
        self._write_unsynced(self._add(record))
        if self._next_sync is None:
            self._next_sync = asyncio.get_running_loop().create_future()
            if self._syncer is None:
                self._syncer = asyncio.ensure_future(self._sync_rounds())
        await asyncio.shield(self._next_sync)

    async def _sync_rounds(self) -> None:
        """fsync until no record waits; each round covers every line written before it."""
        while self._next_sync is not None:
            round_, self._next_sync = self._next_sync, None
            try:
                await asyncio.to_thread(os.fsync, self._fd)
            except OSError as error:
                round_.set_exception(error)
            else:
                round_.set_result(None)
        self._syncer = None

    @staticmethod
    def _line(record: dict) -> bytes:
        return json.dumps(record, ensure_ascii=False, separators=(",", ":")).encode() + b"\n"

    def close(self) -> None:
        os.close(self._fd)

    def __enter__(self) -> ResponseCache:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def settled_record(
    request, status: str, attempts: int, reason: str | None, verdict, via: str
) -> dict:
    """The cache record of a settled request (`request`: a passes.Request, `verdict`: the last
    answer judged or None); `via` says whether it came online or from a batch file."""
    return {
        "key": request.key,
        "pass": request.pass_name,
        "view_id": request.view_id,
        "model": request.model,
        "template_hash": request.template_hash,
        "status": status,
        "reason": reason,
        "attempts": attempts,
        "raw": verdict.raw if verdict else None,
        "text": verdict.text if verdict else None,
        "finish_reason": verdict.finish_reason if verdict else None,
        "served_model": verdict.model if verdict else None,
        "via": via,
    }
