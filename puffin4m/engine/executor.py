"""Executors: run one function over many work items, in this process, a local process pool,
or a Ray cluster; the same results whichever runs them.

Results come back as data (functions return their own failures), so a bad panorama never
stops a run; completion order never matters, since stages write per-chunk outputs and sort
when merging. A worker that dies (killed by a signal, out of memory) costs only the item it
held: the caller's `on_failure(item, reason)` gives that item's result, and a fresh worker
takes the next one.
"""

from __future__ import annotations

import multiprocessing
import socket
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from types import ModuleType
from typing import Any

from tqdm import tqdm

from puffin4m.engine.errors import UserError
from puffin4m.engine.extras import require
from puffin4m.engine.pool import WorkerFailure, pool_map

KINDS = ("local", "ray")
RAY_CONNECT_TIMEOUT_S = 10.0  # for the one connection that checks a Ray address answers


class WorkerError(RuntimeError):
    """A worker died on an item whose caller has no way to record it."""


def _no_record(item: Any, reason: str) -> Any:
    raise WorkerError(reason)


def _init_worker() -> None:
    """One OpenCV thread per worker: the pool provides the parallelism."""
    import cv2

    cv2.setNumThreads(1)


def _call_in_worker(function: Callable, item: Any) -> Any:
    _init_worker()
    return function(item)


@dataclass(frozen=True)
class Executor:
    """Where work runs: kind 'local' (a process pool of `workers`, inline when 1) or 'ray'
    (tasks on the cluster at `ray_address`; a local cluster with `workers` CPUs when None)."""

    kind: str = "local"
    workers: int = 1
    ray_address: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"executor must be one of {KINDS}, got {self.kind!r}")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")

    def map(
        self,
        function: Callable[[Any], Any],
        items: Iterable[Any],
        desc: str = "",
        unit: str = "chunk",
        on_failure: Callable[[Any, str], Any] = _no_record,
    ) -> Iterator[Any]:
        """Yield function(item) for every item, in completion order, with a progress bar; for
        an item whose worker died, on_failure(item, reason) (by default WorkerError)."""
        items = list(items)
        if not items:
            return
        ray = _ray_session(self.workers, self.ray_address) if self.kind == "ray" else None
        with tqdm(total=len(items), desc=desc, unit=unit, dynamic_ncols=True, leave=False) as bar:
            results = _ray_results(ray, function, items) if ray else self._local(function, items)
            for item, result in results:
                yield (
                    on_failure(item, result.reason) if isinstance(result, WorkerFailure) else result
                )
                bar.update()

    def _local(self, function, items) -> Iterator[tuple[Any, Any]]:
        if self.workers == 1:
            yield from ((item, function(item)) for item in items)
        else:
            yield from pool_map(function, items, self.workers, _context(), _init_worker)


def _context() -> multiprocessing.context.BaseContext:
    """Workers forked from a server that has imported the stages once: fast to start, and
    never forked from a parent whose library threads may hold locks."""
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(["puffin4m.stages"])
    return context


def _ray_session(workers: int, address: str | None) -> ModuleType:
    """ray, connected to the cluster at `address` (a local one of `workers` CPUs when None);
    a UserError when nothing answers there or the cluster refuses this client."""
    ray = require("ray", "--executor ray")
    if ray.is_initialized():
        return ray
    if address:
        _check_listening(address)
    # Ray versions with token authentication refuse a client without the cluster's token
    refused = (ConnectionError, getattr(ray.exceptions, "AuthenticationError", ConnectionError))
    try:
        ray.init(
            address=address,
            num_cpus=None if address else workers,
            include_dashboard=False,
            log_to_driver=False,
            configure_logging=False,
        )
    except refused as error:
        raise UserError(
            f"cannot join the Ray cluster at --ray-address {address}: {error}"
        ) from None
    return ray


def _check_listening(address: str) -> None:
    """A UserError unless something listens at a host:port Ray address (or ray://host:port),
    tried by one TCP connection: Ray retries an address nobody answers at without end, so the
    run would hang. Other forms ("auto") are Ray's to resolve."""
    host, colon, port = address.removeprefix("ray://").rpartition(":")
    if not colon or not port.isdigit():
        return
    try:
        socket.create_connection((host, int(port)), timeout=RAY_CONNECT_TIMEOUT_S).close()
    except OSError as error:
        raise UserError(f"no Ray cluster answers at --ray-address {address}: {error}") from None


def _ray_results(ray: ModuleType, function, items) -> Iterator[tuple[Any, Any]]:
    task = ray.remote(num_cpus=1, max_retries=0)(_call_in_worker)
    pending = {task.remote(function, item): item for item in items}
    while pending:
        (done,), _ = ray.wait(list(pending), num_returns=1)
        item = pending.pop(done)
        try:
            yield item, ray.get(done)
        except (ray.exceptions.WorkerCrashedError, ray.exceptions.OutOfMemoryError) as error:
            yield item, WorkerFailure(f"worker died ({type(error).__name__})")


def map_unordered(
    function: Callable[[Any], Any],
    items: Iterable[Any],
    workers: int = 1,
    desc: str = "",
    unit: str = "pano",
) -> Iterator[Any]:
    """Executor("local", workers).map(...): the local pool, for callers without an Executor."""
    return Executor("local", workers).map(function, items, desc, unit)
