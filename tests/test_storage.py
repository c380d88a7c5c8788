"""Locations and the staging mirror of an OUT on a store, on fsspec's in-memory filesystem:
inputs listed, signed and read; units published files first and completion record last;
only complete units fetched; one writer per OUT by a lease object."""

import hashlib
import json
import os
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from puffin4m.engine import lease, mirror, storage
from puffin4m.engine.chunks import Chunk, write_chunk
from puffin4m.engine.layout import Layout
from puffin4m.engine.lease import OutputBusy, StoreLease, owner_token
from puffin4m.engine.storage import Store


@pytest.fixture
def url() -> str:
    """A fresh location on the in-memory store."""
    return f"memory://{uuid.uuid4().hex}"


@pytest.fixture
def calls(monkeypatch) -> list[tuple[str, str]]:
    """Every change made to a store, in order: (what, key)."""
    made: list[tuple[str, str]] = []
    write, upload_all, remove = Store.write, Store.upload_all, Store.remove

    def recorded_write(self, key, data):
        made.append(("write", key))
        return write(self, key, data)

    def recorded_upload_all(self, files):
        made.extend(("upload", key) for key in files)
        return upload_all(self, files)

    def recorded_remove(self, key):
        made.append(("remove", key))
        return remove(self, key)

    monkeypatch.setattr(Store, "write", recorded_write)
    monkeypatch.setattr(Store, "upload_all", recorded_upload_all)
    monkeypatch.setattr(Store, "remove", recorded_remove)
    return made


def test_plain_paths_and_file_urls_are_local_folders(tmp_path):
    assert storage.location(f"file://{tmp_path}") == tmp_path
    assert storage.location(str(tmp_path)) == tmp_path
    assert storage.location("s3://bucket/out/") == "s3://bucket/out"
    assert storage.is_url("gs://bucket/x") and not storage.is_url(f"file://{tmp_path}")


def test_an_unknown_scheme_is_one_bad_argument():
    with pytest.raises(storage.BadArguments, match="nosuch://"):
        storage.filesystem("nosuch://x")


def test_files_on_a_store_are_listed_signed_and_read(url):
    store = Store(url)
    store.write("b/two.png", b"22")
    store.write("one.jpg", b"1")
    files = storage.list_files(url)
    assert [f.removeprefix(url) for f in files] == ["/b/two.png", "/one.jpg"]  # sorted
    assert storage.list_files(url + "/nothing") == []
    one = files[1]
    before = storage.signature(one)
    assert before[0] == 1 and storage.size(one) == 1 and storage.exists(one)
    with storage.open_input(one) as handle:
        assert handle.read() == b"1"
    with storage.local_copy(one) as copy:
        assert copy.read_bytes() == b"1" and copy.suffix == ".jpg"
    assert not copy.exists()  # a temporary
    store.write("one.jpg", b"111")
    assert storage.signature(one) != before
    assert storage.sibling(one, "one.mask.png") == one.rsplit("/", 1)[0] + "/one.mask.png"


def _chunk(tmp_path: Path, url: str, files: dict[str, bytes]) -> Path:
    staging = tmp_path / "staging"
    mirror.attach(staging, url)
    folder = staging / "render" / "chunks"

    def fill(tmp: Path) -> None:
        for name, data in files.items():
            (tmp / name).parent.mkdir(parents=True, exist_ok=True)
            (tmp / name).write_bytes(data)

    write_chunk(folder, Chunk("a", ("a1",), (), "digest"), fill)
    return staging


def test_a_committed_chunk_is_published_with_its_manifest_last(tmp_path, url, calls):
    staging = _chunk(tmp_path, url, {"views/x.jpg": b"x", "labels.parquet": b"p"})
    store = Store(url)
    assert sorted(store.files()) == [
        "render/chunks/a/labels.parquet",
        "render/chunks/a/manifest.json",
        "render/chunks/a/views/x.jpg",
    ]
    assert calls[0] == ("remove", "render/chunks/a/manifest.json")  # before any file changes
    assert sorted(calls[1:3]) == [
        ("upload", "render/chunks/a/labels.parquet"),
        ("upload", "render/chunks/a/views/x.jpg"),
    ]
    assert calls[-1] == ("write", "render/chunks/a/manifest.json")
    manifest = (staging / "render/chunks/a/manifest.json").read_bytes()
    assert store.read("render/chunks/a/manifest.json") == manifest


def test_a_redone_chunk_leaves_no_file_of_its_old_version(tmp_path, url):
    _chunk(tmp_path, url, {"old.jpg": b"o"})
    _chunk(tmp_path, url, {"new.jpg": b"n"})
    assert sorted(Store(url).files()) == [
        "render/chunks/a/manifest.json",
        "render/chunks/a/new.jpg",
    ]


def test_only_complete_chunks_are_fetched_into_a_fresh_staging_folder(tmp_path, url):
    _chunk(tmp_path, url, {"labels.parquet": b"p"})
    store = Store(url)
    store.write("render/chunks/b/labels.parquet", b"half")  # its manifest never came
    fresh = tmp_path / "fresh"
    with mirror.opened(url, fresh):
        assert (fresh / "render/chunks/a/labels.parquet").read_bytes() == b"p"
        assert (fresh / "render/chunks/a/manifest.json").is_file()
        assert not (fresh / "render/chunks/b").exists()


def test_a_folder_is_published_with_its_record_last_and_stale_files_removed(tmp_path, url, calls):
    staging = tmp_path / "staging"
    mirror.attach(staging, url)
    (staging / "shards").mkdir()
    (staging / "shards" / "a.tar").write_bytes(b"a")
    (staging / "shards" / "b.tar").write_bytes(b"b")
    mirror.publish(staging, "shards")
    store = Store(url)
    record = json.loads(store.read(f"{mirror.RECORDS}/shards.json"))
    assert sorted(record) == ["shards/a.tar", "shards/b.tar"]
    (staging / "shards" / "b.tar").unlink()
    (staging / "shards" / "a.tar").write_bytes(b"A")
    calls.clear()
    mirror.publish(staging, "shards")
    assert "shards/b.tar" not in store.files() and store.read("shards/a.tar") == b"A"
    changes = [key for what, key in calls if key.startswith("shards/")]
    record_key = f"{mirror.RECORDS}/shards.json"
    assert calls[0] == ("remove", record_key) and ("write", record_key) in calls
    assert calls.index(("write", record_key)) > max(
        i for i, (_, key) in enumerate(calls) if key in changes
    )
    calls.clear()
    mirror.publish(staging, "shards")
    assert [c for c in calls if c[1].startswith(("shards/", mirror.RECORDS))] == []  # unchanged


def test_a_fresh_staging_folder_gets_every_published_file(tmp_path, url):
    staging = tmp_path / "staging"
    with mirror.opened(url, staging):
        (staging / "ingest").mkdir()
        (staging / "ingest" / "panoramas.parquet").write_bytes(b"rows")
        (staging / ".puffin4m" / "shards.done.json").write_bytes(b"{}")
    fresh = tmp_path / "fresh"
    with mirror.opened(url, fresh):
        assert (fresh / "ingest" / "panoramas.parquet").read_bytes() == b"rows"
        assert (fresh / ".puffin4m" / "shards.done.json").read_bytes() == b"{}"


def test_local_files_that_disagree_with_the_store_are_kept(tmp_path, url):
    staging = tmp_path / "staging"
    with mirror.opened(url, staging):
        (staging / "caption").mkdir()
        (staging / "caption" / "cache.jsonl").write_bytes(b"answers")
        (staging / "caption" / "captions.parquet").write_bytes(b"rows")
    other = tmp_path / "other"
    (other / "caption").mkdir(parents=True)
    (other / "caption" / "cache.jsonl").write_bytes(b"more answers")
    with mirror.opened(url, other):
        assert (other / "caption" / "cache.jsonl").read_bytes() == b"more answers"
        assert not (other / "caption" / "captions.parquet").exists()


def test_a_staging_folder_mirrors_one_url(tmp_path, url):
    mirror.attach(tmp_path, url)
    with pytest.raises(storage.BadArguments, match="mirrors"):
        mirror.attach(tmp_path, url + "-other")


def test_a_destination_on_a_store_is_published_whole(url):
    with mirror.destination(url) as folder:
        (folder / "benchmark.json").write_bytes(b"{}")
        (folder / "images").mkdir()
        (folder / "images" / "0.jpg").write_bytes(b"j")
    assert not folder.exists()
    files = Store(url).files()
    assert {"benchmark.json", "images/0.jpg", mirror.ROOT_RECORD} <= set(files)


def _dead_pid() -> int:
    pid = 4_000_000
    while True:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return pid
        except PermissionError:
            pass
        pid += 1


def test_the_store_lease_refuses_a_live_holder_and_takes_over_a_dead_one(url):
    store = Store(url)
    busy = pytest.raises(OutputBusy, match=f"pid {os.getpid()} .*puffin4m run first")
    with StoreLease(store, command="puffin4m run first"), busy:
        StoreLease(store).__enter__()
    assert store.read(StoreLease.KEY) is None  # released
    host = owner_token().rsplit("_", 2)[0]
    dead = {
        "host": host, "pid": _dead_pid(), "started": "", "mode": "exclusive",
        "command": "puffin4m run", "token": f"{host}_{_dead_pid()}_0", "expires": 9e99,
    }  # fmt: skip
    store.write(StoreLease.KEY, json.dumps(dead).encode())
    with StoreLease(store, command="puffin4m run second"):
        assert json.loads(store.read(StoreLease.KEY))["command"] == "puffin4m run second"


def test_a_layout_on_a_url_points_to_its_staging_folder():
    with pytest.raises(storage.BadArguments, match="mirror.opened"):
        Layout("s3://bucket/out")


def test_a_held_store_lease_is_renewed(url, monkeypatch):
    monkeypatch.setattr(lease, "LEASE_RENEW_S", 0.05)
    store = Store(url)
    with StoreLease(store):
        first = json.loads(store.read(StoreLease.KEY))["expires"]
        time.sleep(0.5)
        assert json.loads(store.read(StoreLease.KEY))["expires"] > first


def test_file_sha256_streams_large_files(tmp_path):
    data = np.random.default_rng(1).bytes(5 * 2**19 + 7)  # 2.5 MiB: several blocks, ragged end
    (tmp_path / "blob").write_bytes(data)
    (tmp_path / "empty").touch()
    assert storage.file_sha256(tmp_path / "blob") == hashlib.sha256(data).hexdigest()
    assert storage.file_sha256(tmp_path / "empty") == hashlib.sha256(b"").hexdigest()
