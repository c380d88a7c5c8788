"""Atomic outputs: every file or folder the tool writes appears whole or not at all.

Written under a temporary name beside the target, then renamed (os.replace is atomic on one
file system), so a killed run never leaves a half-written file that a resumed run takes as done.
A temporary's name carries its writer's owner token (host, pid, start time): a run cleans up
only the temporaries of writers that are dead, never those of a live one beside it. A write that
fails because the disk is full raises DiskFull naming the path.
"""

from __future__ import annotations

import errno
import os
import secrets
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from puffin4m.engine.errors import UserError
from puffin4m.engine.lease import owner_alive, owner_token

_FULL = (errno.ENOSPC, errno.EDQUOT)
_LOW_SPACE_BYTES = 1 << 20  # a failed write with less free space than this: the disk is full


class DiskFull(UserError, OSError):
    """A write failed for lack of space; str() names the file."""


def temporary_name(path: Path) -> Path:
    """A name beside `path` for writing it aside: hidden, owner-tagged, ending in .tmp."""
    return path.with_name(f".{path.name}.{owner_token()}.{secrets.token_hex(4)}.tmp")


def is_temporary(path: Path) -> bool:
    """Whether a path is a leftover of an atomic write (finished or not)."""
    return path.name.startswith(".") and path.name.endswith(".tmp")


def temporary_owner(path: Path) -> str:
    """The owner token in a temporary's name ('' for names without one)."""
    parts = path.name.split(".")
    return parts[-3] if len(parts) >= 5 else ""


def _disk_full(error: BaseException, path: Path) -> bool:
    """Whether a failed write failed for lack of space: by its errno, or (libraries that
    drop it, e.g. Arrow's writers) by the space left where it wrote."""
    if not isinstance(error, OSError):
        return False
    if error.errno in _FULL:
        return True
    try:
        stats = os.statvfs(path.parent)
    except OSError:
        return False
    return stats.f_bavail * stats.f_frsize < _LOW_SPACE_BYTES


def _target(path: Path) -> Path:
    """The path a write inside temporaries is for: each temporary named as its target."""
    return Path(
        *(part[1:].rsplit(".", 3)[0] if is_temporary(Path(part)) else part for part in path.parts)
    )


@contextmanager
def _space_checked(path: Path) -> Iterator[None]:
    try:
        yield
    except DiskFull:
        raise
    except OSError as error:
        if _disk_full(error, path):
            raise DiskFull(f"no space left on device writing {_target(path)}") from error
        raise


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path to write; it becomes `path` when the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_name(path)
    try:
        with _space_checked(path):
            yield tmp
            os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


@contextmanager
def atomic_directory(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary folder to fill; it replaces `path` (and anything there) on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_name(path)
    with _space_checked(path):
        tmp.mkdir()
    try:
        with _space_checked(path):
            yield tmp
            if path.exists():
                shutil.rmtree(path)
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def remove_temporaries(folder: str | os.PathLike, depth: int = 0) -> None:
    """Delete the leftovers of interrupted writes inside `folder`, and inside its folders down
    to `depth` levels, whose writers are dead (a live writer's temporaries are its work in
    progress). Nothing inside a finished folder written whole is ever a temporary, so a
    shallow depth covers a tree of such folders."""
    folder = Path(folder)
    if not folder.is_dir():
        return
    for entry in folder.iterdir():
        if not is_temporary(entry):
            if depth > 0 and entry.is_dir():
                remove_temporaries(entry, depth - 1)
        elif not owner_alive(temporary_owner(entry), folder):
            shutil.rmtree(entry, ignore_errors=True) if entry.is_dir() else entry.unlink(
                missing_ok=True
            )
