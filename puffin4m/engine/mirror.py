"""An output folder on an object store: a local staging folder, published to it unit by unit.

Stores have no rename, so an OUT (or a destination) on a store is computed in a local staging
folder, an ordinary OUT written atomically as on disk, and published unit by unit, each unit's
files first and its completion record last:

  a chunk (`<stage>/chunks/<chunk>/`): its files, then its manifest.json, published by the
    process that commits it (a pool or Ray worker);
  a top-level folder's other files (tables, caches, shards): then
    OUT/.puffin4m/published/<folder>.json, each file's SHA-256;
  the files directly in OUT and OUT/.puffin4m (the shards' completion record): then
    OUT/.puffin4m/published.json.

Every key is written once per change, in one request with its final bytes; a unit's record is
removed before any of its files changes and written after all of them, so a record on the
store always describes files that are there in full. A unit whose files are there without its
record is not taken by the next run: it redoes the unit, and deterministic outputs give the
same keys the same bytes.

Opening a staging folder marks it with its URL (STAGING/.puffin4m/store.json), so any process
committing a chunk in it publishes the chunk, and fetches what it lacks of the store's
complete units: a chunk whose manifest differs from the store's is replaced by the store's,
and a folder whose local files agree with the store's record gets the record's missing files
(one that disagrees was written here later and is kept: the stages check what they reuse).
A fresh staging folder, on another machine, resumes where the store is.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from functools import lru_cache
from pathlib import Path

from puffin4m.engine.atomic import atomic_directory, atomic_path, write_bytes
from puffin4m.engine.errors import BadArguments
from puffin4m.engine.lease import STATE_DIR, StoreLease
from puffin4m.engine.storage import Store, file_sha256

MARK = "store.json"
RECORDS = f"{STATE_DIR}/published"
ROOT_RECORD = f"{STATE_DIR}/published.json"
MANIFEST = "manifest.json"
_PRIVATE = {"lock", MARK, "lease"}  # state of this staging folder or the store, never mirrored


def default_staging(url: str) -> Path:
    """The staging folder of a URL when --work-dir is not given: one per URL in the user's
    cache folder."""
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return cache / "puffin4m" / "staging" / hashlib.sha256(url.encode()).hexdigest()[:16]


def attach(staging: Path, url: str) -> None:
    """Mark a staging folder as the mirror of `url` (BadArguments if it mirrors another)."""
    mark = staging / STATE_DIR / MARK
    if mark.is_file():
        named = json.loads(mark.read_text())["url"]
        if named != url:
            raise BadArguments(f"the work folder {staging} mirrors {named}, not {url}")
        return
    write_bytes(mark, json.dumps({"url": url}).encode())


@lru_cache(maxsize=64)
def _store(url: str) -> Store:
    return Store(url)


def mirrored(path: Path) -> tuple[Path, Store] | None:
    """(staging folder, its store) of the staging folder holding `path`, None when `path` is
    in no staging folder (an OUT on disk)."""
    for folder in (path, *path.parents):
        mark = folder / STATE_DIR / MARK
        if mark.is_file():
            return folder, _store(json.loads(mark.read_text())["url"])
    return None


@lru_cache(maxsize=4096)
def _digest_of(path: str, size: int, mtime_ns: int) -> str:
    """A file's SHA-256, cached while its size and modification time stay the same."""
    return file_sha256(path)


def _digest(path: Path) -> str:
    stat = path.stat()
    return _digest_of(str(path), stat.st_size, stat.st_mtime_ns)


def _hidden(relative: Path) -> bool:
    """Temporaries of atomic writes, chunk claims and other dot-names: never published."""
    return any(part.startswith(".") for part in relative.parts)


def _unit_files(staging: Path, name: str | None) -> dict[str, Path]:
    """The files of a folder unit (name) or of the root unit (None), by key."""
    if name is None:
        found = [p for p in staging.iterdir() if p.is_file() and not p.name.startswith(".")]
        state = staging / STATE_DIR
        found += [p for p in state.glob("*") if p.is_file() and p.name not in _PRIVATE]
        return {p.relative_to(staging).as_posix(): p for p in sorted(found)}
    folder = staging / name
    return {
        p.relative_to(staging).as_posix(): p
        for p in sorted(folder.rglob("*"))
        if p.is_file()
        and not _hidden(p.relative_to(folder))
        and p.relative_to(folder).parts[0] != "chunks"
    }


def _record_key(name: str | None) -> str:
    return ROOT_RECORD if name is None else f"{RECORDS}/{name}.json"


def _encode(record: dict[str, str]) -> bytes:
    return (json.dumps(record, sort_keys=True, indent=1) + "\n").encode()


def publish_chunk(chunk: Path) -> None:
    """Publish a committed chunk folder (files, then its manifest) when it is in a staging
    folder; nothing for an OUT on disk."""
    found = mirrored(chunk)
    if found is not None:
        _publish_chunk(*found, chunk)


def _publish_chunk(staging: Path, store: Store, chunk: Path) -> None:
    prefix = chunk.relative_to(staging).as_posix()
    manifest = (chunk / MANIFEST).read_bytes()
    store.remove(f"{prefix}/{MANIFEST}")
    files = {
        f"{prefix}/{p.relative_to(chunk).as_posix()}": p
        for p in sorted(chunk.rglob("*"))
        if p.is_file() and p.name != MANIFEST and not _hidden(p.relative_to(chunk))
    }
    store.upload_all(files)
    for key in store.files(prefix):
        if key not in files and key != f"{prefix}/{MANIFEST}":
            store.remove(key)
    store.write(f"{prefix}/{MANIFEST}", manifest)


def _publish_unit(staging: Path, store: Store, name: str | None) -> None:
    files = _unit_files(staging, name)
    record = {key: _digest(path) for key, path in files.items()}
    key = _record_key(name)
    published = store.read(key)
    if published == _encode(record) or (published is None and not record):
        return
    before = json.loads(published) if published else {}
    if published is not None:
        store.remove(key)
    store.upload_all({k: path for k, path in files.items() if before.get(k) != record[k]})
    if name is not None:
        for relative in store.files(name):
            if relative not in record and relative.split("/")[1] != "chunks":
                store.remove(relative)
    for relative in before:
        if relative not in record:
            store.remove(relative)
    store.write(key, _encode(record))


def _publish_chunks(staging: Path, store: Store, name: str) -> None:
    """Publish the committed chunks of a stage folder the store lacks or has otherwise."""
    folder = staging / name / "chunks"
    if not folder.is_dir():
        return
    tags = store.files(f"{name}/chunks")
    committed = [p for p in folder.iterdir() if not p.name.startswith(".")]
    for chunk in sorted(p for p in committed if (p / MANIFEST).is_file()):
        key = f"{chunk.relative_to(staging).as_posix()}/{MANIFEST}"
        if key not in tags or not store.holds(key, (chunk / MANIFEST).read_bytes(), tags[key]):
            _publish_chunk(staging, store, chunk)


def publish(out: Path, name: str | None = None) -> None:
    """Publish a staging folder's top-level folder `name` (its chunks, then its other files),
    then the root unit; every folder when name is None. Nothing for an OUT on disk."""
    found = mirrored(out)
    if found is None:
        return
    staging, store = found
    names = (
        [name]
        if name is not None
        else sorted(p.name for p in staging.iterdir() if p.is_dir() and p.name != STATE_DIR)
    )
    for each in names:
        if (staging / each).is_dir():
            _publish_chunks(staging, store, each)
            _publish_unit(staging, store, each)
    _publish_unit(staging, store, None)


def pull(staging: Path, store: Store) -> None:
    """Fetch into the staging folder the store's complete units it lacks (module docstring)."""
    keys = store.files()
    for key in sorted(keys):
        parts = key.split("/")
        if len(parts) == 4 and parts[1] == "chunks" and parts[3] == MANIFEST:
            _pull_chunk(staging, store, key.rsplit("/", 1)[0], keys)
        elif key == ROOT_RECORD or (key.startswith(RECORDS + "/") and key.endswith(".json")):
            _pull_unit(staging, store, key)


def _pull_chunk(staging: Path, store: Store, prefix: str, keys: dict[str, str]) -> None:
    key, local = f"{prefix}/{MANIFEST}", staging / prefix / MANIFEST
    if local.is_file() and store.holds(key, local.read_bytes(), keys[key]):
        return
    manifest = store.read(key)
    if manifest is None:
        return
    with atomic_directory(staging / prefix) as tmp:
        files = {k: tmp / k[len(prefix) + 1 :] for k in keys if k.startswith(prefix + "/")}
        files.pop(key)
        for path in files.values():
            path.parent.mkdir(parents=True, exist_ok=True)
        store.download_all(files)
        (tmp / MANIFEST).write_bytes(manifest)


def _pull_unit(staging: Path, store: Store, key: str) -> None:
    published = store.read(key)
    if published is None:
        return
    record: dict[str, str] = json.loads(published)
    present = {k: staging / k for k in record if (staging / k).is_file()}
    if any(_digest(path) != record[k] for k, path in present.items()):
        return
    for relative in sorted(set(record) - set(present)):
        with atomic_path(staging / relative) as tmp:
            store.download(relative, tmp)


@contextmanager
def opened(url: str, work_dir: Path | None = None, write: bool = True) -> Iterator[Path]:
    """The staging folder of an OUT on a store, up to date with it; with write, holding the
    store's lease, and published whole when the block ends without an error."""
    staging = Path(work_dir) if work_dir is not None else default_staging(url)
    store = _store(url)
    with StoreLease(store) if write else nullcontext():
        attach(staging, url)
        pull(staging, store)
        yield staging
        if write:
            publish(staging)


@contextmanager
def destination(url: str) -> Iterator[Path]:
    """A local folder to write a destination on a store into: published when the block ends
    without an error (every folder with its record last), then removed."""
    staging = Path(tempfile.mkdtemp(prefix="puffin4m-dest-"))
    try:
        with opened(url, staging) as folder:
            yield folder
    finally:
        shutil.rmtree(staging, ignore_errors=True)
