"""One writer per output folder: an OS file lock plus lease files naming who holds it.

A run takes OUT/.puffin4m/lock exclusively; `--shard I/N` jobs take it shared (they split the
chunks between them and write nothing in common but identical tables, each atomically), so a
run and a shard job, or two runs, refuse each other. Each holder writes a lease
(OUT/.puffin4m/leases/<owner>.json: host, pid, start time, what it runs), renewed every
LEASE_RENEW_S, so a refusal can name the holder and so that holders on other machines of a
shared file system, where the OS lock may not reach, are seen too: a lease of another host is
live until it goes unrenewed for LEASE_STALE_S.

On an object store, where there are no file locks, `StoreLease` keeps one writer per OUT with
a lease object created by a conditional write.

`owner_token()` names this process in temporaries (host, pid and the pid's start time, so a
reused pid is not taken for the old owner); `owner_alive(token, out)` tells whether it runs.
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, BinaryIO

from puffin4m.engine.errors import UserError

if TYPE_CHECKING:
    from puffin4m.engine.storage import Store

LEASE_RENEW_S = 30.0
LEASE_STALE_S = 300.0
STATE_DIR = ".puffin4m"
_HOST = socket.gethostname().replace(".", "-").replace("_", "-") or "host"


class OutputBusy(UserError):
    """Another writer holds the output folder; str() names it."""


class OutputNotWritable(UserError):
    """The output folder cannot be written; str() says why."""


def _start_ticks(pid: int) -> str | None:
    """The start time of a process in clock ticks since boot (Linux), None when unknown."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[1].split()[19]


_TOKENS: dict[int, str] = {}


def owner_token() -> str:
    """'<host>_<pid>_<start>': names this process in the temporaries it writes."""
    pid = os.getpid()
    if pid not in _TOKENS:
        _TOKENS[pid] = f"{_HOST}_{pid}_{_start_ticks(pid) or 0}"
    return _TOKENS[pid]


def _pid_alive(pid: int, start: str) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    ticks = _start_ticks(pid)
    return ticks is None or start in ("0", ticks)


def _output_root(path: Path) -> Path | None:
    """The output folder holding path: the nearest parent with a state folder."""
    for folder in (path, *path.parents):
        if (folder / STATE_DIR).is_dir():
            return folder
    return None


def owner_alive(token: str, near: str | Path) -> bool:
    """Whether the process a token names still runs: by its pid on this host; on another host,
    while a lease of that host is live in the output folder holding `near` (always, when there
    is none to tell)."""
    try:
        host, pid_text, start = token.rsplit("_", 2)
        pid = int(pid_text)
    except ValueError:
        return False  # not a token of this tool's: a leftover of an older layout
    if host == _HOST:
        return _pid_alive(pid, start)
    out = _output_root(Path(near))
    return out is None or any(lease.host == host for lease in live_leases(out))


@dataclass(frozen=True)
class Lease:
    host: str
    pid: int
    started: str
    mode: str  # "exclusive" (a run) or "shared" (a --shard job)
    command: str
    token: str

    def describe(self) -> str:
        what = "a --shard job" if self.mode == "shared" else "a run"
        return f"{what} (pid {self.pid} on {self.host}, started {self.started}: {self.command})"


def _leases_dir(out: Path) -> Path:
    return Path(out) / STATE_DIR / "leases"


def live_leases(out: str | Path, prune: bool = False) -> list[Lease]:
    """The leases of OUT whose holders still run; with prune (the caller holds the lock), the
    files of dead holders are removed (a killed run leaves its lease behind)."""
    folder = _leases_dir(Path(out))
    found = []
    for path in sorted(folder.glob("*.json")) if folder.is_dir() else []:
        try:
            host, pid, start = path.stem.rsplit("_", 2)
            age = time.time() - path.stat().st_mtime
            alive = _pid_alive(int(pid), start) if host == _HOST else age < LEASE_STALE_S
        except (OSError, ValueError):
            continue
        if not alive:
            if prune:  # a dead holder's lease, however much of it was written
                path.unlink(missing_ok=True)
            continue
        try:
            found.append(Lease(**json.loads(path.read_text())))
        except (OSError, ValueError, TypeError):
            continue  # being written by its holder
    return found


def check_writable(out: Path) -> None:
    """OutputNotWritable unless OUT (or its nearest existing parent) is a folder this process
    can create files in; checked by creating one, as permission bits do not tell for root,
    read-only mounts or ACLs."""
    target = out
    while not target.exists():
        target = target.parent
    if not target.is_dir():
        raise OutputNotWritable(f"{target} is a file, not a folder: --out must name a folder")
    probe = target / f".probe.{owner_token()}.0.tmp"  # a temporary, should the run be killed
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as error:
        raise OutputNotWritable(f"cannot write to {target}: {error.strerror}") from None


class OutputLock:
    """Held while a run or shard job writes OUT; `with OutputLock(out, shared):`."""

    def __init__(self, out: str | Path, shared: bool = False, command: str | None = None):
        self.out = Path(out)
        self.shared = shared
        self.command = command or " ".join(["puffin4m", *sys.argv[1:]])
        self._handle: BinaryIO | None = None
        self._lease_path: Path | None = None
        self._stop = threading.Event()

    def __enter__(self) -> OutputLock:
        check_writable(self.out)
        state = self.out / STATE_DIR
        _leases_dir(self.out).mkdir(parents=True, exist_ok=True)
        handle = open(state / "lock", "a+b")
        try:
            fcntl.flock(handle, (fcntl.LOCK_SH if self.shared else fcntl.LOCK_EX) | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.close()
            raise OutputBusy(self._refusal()) from None
        self._handle = handle
        conflicting = [
            lease
            for lease in live_leases(self.out, prune=True)
            if not (self.shared and lease.mode == "shared")
        ]
        if conflicting:  # a holder on another machine, where flock does not reach
            self._release()
            raise OutputBusy(self._refusal(conflicting))
        token = owner_token()
        lease = {
            "host": _HOST,
            "pid": os.getpid(),
            "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "mode": "shared" if self.shared else "exclusive",
            "command": self.command,
            "token": token,
        }
        self._lease_path = _leases_dir(self.out) / f"{token}.json"
        self._lease_path.write_text(json.dumps(lease))
        threading.Thread(target=self._renew, daemon=True).start()
        return self

    def _refusal(self, holders: list[Lease] | None = None) -> str:
        holders = live_leases(self.out) if holders is None else holders
        who = "; ".join(lease.describe() for lease in holders) or "another process"
        return f"{self.out} is in use by {who}; wait for it to finish or stop it"

    def _renew(self) -> None:
        while not self._stop.wait(LEASE_RENEW_S):
            try:
                if self._lease_path is not None:
                    os.utime(self._lease_path)
            except OSError:
                pass

    def _release(self) -> None:
        if self._handle is not None:
            fcntl.flock(self._handle, fcntl.LOCK_UN)
            self._handle.close()
            self._handle = None

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._lease_path is not None:
            self._lease_path.unlink(missing_ok=True)
        self._release()


class StoreLease:
    """One writer per OUT on an object store, which has no file locks: the lease object
    OUT/.puffin4m/lease (host, pid, start time, command, expiry), created with a conditional
    write (S3: If-None-Match) so that of two writers starting together one wins, and renewed
    every LEASE_RENEW_S. A lease whose holder is dead (its pid, on this host) or unrenewed for
    LEASE_STALE_S (another host) is taken over, by a write conditional on the lease read."""

    KEY = f"{STATE_DIR}/lease"

    def __init__(self, store: Store, command: str | None = None):
        self.store = store
        self.command = command or " ".join(["puffin4m", *sys.argv[1:]])
        self.started = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        self._held: bytes | None = None
        self._stop = threading.Event()
        self._renewer: threading.Thread | None = None

    def _body(self) -> bytes:
        token = owner_token()
        return json.dumps(
            {
                "host": _HOST,
                "pid": os.getpid(),
                "started": self.started,
                "mode": "exclusive",
                "command": self.command,
                "token": token,
                "expires": time.time() + LEASE_STALE_S,
            }
        ).encode()

    def __enter__(self) -> StoreLease:
        for _ in range(5):
            body = self._body()
            if self.store.create(self.KEY, body):
                break
            held = self.store.read(self.KEY)
            if held is None:
                continue  # released meanwhile
            holder = _stored_lease(held)
            if holder is not None and _stored_lease_live(holder):
                lease = Lease(**{k: v for k, v in holder.items() if k != "expires"})
                raise OutputBusy(
                    f"{self.store.url} is in use by {lease.describe()}; "
                    "wait for it to finish or stop it"
                )
            if self.store.replace_if(self.KEY, body, held):
                break
        else:
            raise OutputBusy(f"{self.store.url}: its lease keeps changing hands; try again")
        self._held = body
        self._renewer = threading.Thread(target=self._renew, daemon=True)
        self._renewer.start()
        return self

    def _renew(self) -> None:
        while not self._stop.wait(LEASE_RENEW_S):
            body = self._body()
            try:
                if self._held is not None and self.store.replace_if(self.KEY, body, self._held):
                    self._held = body
            except OSError:
                pass  # the store is unreachable for now: the next renewal tries again

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._renewer is not None:
            self._renewer.join()  # a renewal in flight changes what is held
        if self._held is not None and self.store.read(self.KEY) == self._held:
            self.store.remove(self.KEY)


def _stored_lease(data: bytes) -> dict | None:
    try:
        lease = json.loads(data)
        Lease(**{k: v for k, v in lease.items() if k != "expires"})
        float(lease["expires"])
    except (ValueError, TypeError, KeyError):
        return None  # not a lease this tool wrote: taken over
    return lease


def _stored_lease_live(lease: dict) -> bool:
    host, pid, start = lease["token"].rsplit("_", 2)
    if host == _HOST:
        return _pid_alive(int(pid), start)
    return time.time() < float(lease["expires"])
