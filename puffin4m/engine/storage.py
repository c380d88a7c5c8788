"""Where bytes live: a local folder, or an object store named by an fsspec URL.

A location is a plain path, a `file://` URL (both local: the rest of the tool works on them
as folders) or any other fsspec URL (`s3://`, `gs://`, `memory://`, ...), which is read and
written through its filesystem. Credentials and endpoints come from each filesystem's own
environment and config (for S3: AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY, AWS_ENDPOINT_URL
or FSSPEC_S3_ENDPOINT_URL, ~/.aws), never from puffin4m's files.

Inputs on a store are listed, signed (size, modification time and ETag: the cheap check of
ingest), streamed for hashing and copied to a local temporary for decoders that need a path.
`Store` is an output location on a store: keys relative to its root, each written in one
request with its final bytes.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import datetime
from pathlib import Path
from typing import IO, Any

from puffin4m.engine.errors import BadArguments, MissingExtra
from puffin4m.engine.extras import require

_DRIVERS = {"s3": "s3fs", "s3a": "s3fs", "gs": "gcsfs", "gcs": "gcsfs"}
"""The fsspec drivers that are extras of puffin4m's, by URL scheme."""


def is_url(location: str | os.PathLike) -> bool:
    """Whether a location is on an object store (a URL other than file://)."""
    text = str(location)
    return "://" in text and not text.startswith("file://")


def local_path(location: str | os.PathLike) -> Path:
    """The local path of a plain path or file:// URL."""
    text = str(location)
    return Path(text.removeprefix("file://")) if text.startswith("file://") else Path(text)


def location(text: str | os.PathLike) -> str | Path:
    """A URL as given (without a trailing slash), or the local path."""
    return str(text).rstrip("/") if is_url(text) else local_path(text)


def filesystem(url: str) -> tuple[Any, str]:
    """(fsspec filesystem, path inside it) of a URL; MissingExtra when its driver is not
    installed, BadArguments for a scheme fsspec does not know."""
    import fsspec.core

    scheme = url.split("://", 1)[0]
    if scheme in _DRIVERS:
        require(_DRIVERS[scheme], f"{scheme}:// locations")
    try:
        return fsspec.core.url_to_fs(url)
    except ImportError as error:
        raise MissingExtra(f"{scheme}:// locations: {error}") from None
    except ValueError as error:
        raise BadArguments(f"{url}: {error}") from None


def list_files(url: str) -> list[str]:
    """The URLs of every file under a URL (recursive, sorted, spelt as the URL given); []
    when there is none."""
    fs, root = filesystem(url)
    fs.invalidate_cache()
    root = root.rstrip("/")
    try:
        found = fs.find(root)
    except FileNotFoundError:
        return []
    base = url.rstrip("/")
    return sorted(base + path[len(root) :] for path in found if path.startswith(root + "/"))


def _nanoseconds(value: Any) -> int:
    """A modification time in ns, to the whole second: a listing and a HEAD request of the
    same S3 object give it to the millisecond and to the second."""
    if isinstance(value, datetime):
        value = value.timestamp()
    return int(value) * 10**9 if isinstance(value, int | float) else 0


def signature(url: str) -> tuple[int, int, int, int]:
    """(size, modification time ns, 0, a number from the ETag or version): the same four
    numbers a local file's signature has, so ingest's cheap check works on stores too. Raises
    FileNotFoundError when the object is gone."""
    fs, path = filesystem(url)
    info = fs.info(path)
    modified = info.get("LastModified", info.get("mtime", info.get("created")))
    version = str(info.get("ETag") or info.get("generation") or info.get("md5Hash") or modified)
    return (
        int(info["size"]),
        _nanoseconds(modified),
        0,
        int(hashlib.sha256(version.encode()).hexdigest()[:15], 16),
    )


def exists(location: str | os.PathLike) -> bool:
    if not is_url(location):
        return local_path(location).exists()
    fs, path = filesystem(str(location))
    return fs.isfile(path)


def size(location: str | os.PathLike) -> int:
    """Bytes of a file; FileNotFoundError when there is none."""
    if not is_url(location):
        return local_path(location).stat().st_size
    fs, path = filesystem(str(location))
    return int(fs.info(path)["size"])


def open_input(location: str | os.PathLike) -> IO[bytes]:
    """A file's bytes as a readable binary stream."""
    if not is_url(location):
        return open(local_path(location), "rb")
    fs, path = filesystem(str(location))
    return fs.open(path, "rb")


@contextmanager
def local_copy(location: str | os.PathLike) -> Iterator[Path]:
    """A local path holding a file's bytes: the file itself when local, else a temporary copy
    (removed afterwards) with the same name suffix, for decoders that open paths."""
    if not is_url(location):
        yield local_path(location)
        return
    fs, path = filesystem(str(location))
    suffix = "".join(Path(path).suffixes[-1:])
    handle, name = tempfile.mkstemp(prefix="puffin4m-", suffix=suffix)
    os.close(handle)
    try:
        fs.get_file(path, name)
        yield Path(name)
    finally:
        os.unlink(name)


def file_sha256(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file's bytes, streamed in 1 MiB blocks (panoramas can be gigabytes)."""
    digest = hashlib.sha256()
    with open_input(path) as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def upload(local: Path, url: str) -> None:
    """Write a local file's bytes to a URL (one request: the key appears whole)."""
    fs, path = filesystem(url)
    fs.put_file(str(local), path)


def sibling(location: str | os.PathLike, name: str) -> str | Path:
    """The location of a file named `name` in the same folder."""
    if is_url(location):
        return str(location).rsplit("/", 1)[0] + "/" + name
    return local_path(location).with_name(name)


def base_name(location: str | os.PathLike) -> str:
    return str(location).rstrip("/").rsplit("/", 1)[-1]


class Store:
    """An output location on an object store: files by key relative to its root URL."""

    def __init__(self, url: str) -> None:
        self.url = url.rstrip("/")
        self.fs, self.root = filesystem(self.url)

    def key(self, relative: str) -> str:
        return f"{self.root}/{relative}"

    def files(self, prefix: str = "") -> dict[str, str]:
        """relative key -> its ETag (or size and time where a store has none), under prefix."""
        self.fs.invalidate_cache()
        base = self.key(prefix.rstrip("/")) if prefix else self.root
        try:
            found = self.fs.find(base, detail=True)
        except FileNotFoundError:
            return {}
        return {
            path[len(self.root) + 1 :]: str(
                info.get("ETag") or (info.get("size"), info.get("created") or info.get("mtime"))
            )
            for path, info in found.items()
            if path.startswith(base + "/")
        }

    def read(self, relative: str) -> bytes | None:
        """A key's bytes, None when it does not exist."""
        try:
            return self.fs.cat_file(self.key(relative))
        except FileNotFoundError:
            return None

    def write(self, relative: str, data: bytes) -> None:
        self.fs.pipe_file(self.key(relative), data)

    def create(self, relative: str, data: bytes) -> bool:
        """Write a key only if it does not exist (a conditional write); whether it was."""
        try:
            self.fs.pipe_file(self.key(relative), data, mode="create")
        except FileExistsError:
            return False
        return True

    def replace_if(self, relative: str, data: bytes, expected: bytes) -> bool:
        """Write a key only while it still holds `expected`; whether it was. S3 checks the
        ETag on the server (If-Match); other stores compare, then write."""
        if type(self.fs).__name__ == "S3FileSystem":
            tag = '"' + hashlib.md5(expected, usedforsecurity=False).hexdigest() + '"'
            try:
                self.fs.pipe_file(self.key(relative), data, IfMatch=tag)
            except (FileNotFoundError, OSError):
                return False
            return True
        if self.read(relative) != expected:
            return False
        self.write(relative, data)
        return True

    def holds(self, relative: str, data: bytes, tag: str | None) -> bool:
        """Whether a key holds `data`: by its listed tag when that is the bytes' MD5 (an S3
        ETag of a single upload), else by reading it."""
        if tag == '"' + hashlib.md5(data, usedforsecurity=False).hexdigest() + '"':
            return True
        return self.read(relative) == data

    def upload_all(self, files: dict[str, Path]) -> None:
        """Upload local files to their keys (concurrently where the filesystem can)."""
        if files:
            self.fs.put([str(p) for p in files.values()], [self.key(k) for k in files])

    def download(self, relative: str, local: Path) -> None:
        self.fs.get_file(self.key(relative), str(local))

    def download_all(self, files: dict[str, Path]) -> None:
        """Download keys to local files (concurrently where the filesystem can)."""
        if files:
            self.fs.get([self.key(k) for k in files], [str(p) for p in files.values()])

    def remove(self, relative: str) -> None:
        try:
            self.fs.rm_file(self.key(relative))
        except FileNotFoundError:
            pass
