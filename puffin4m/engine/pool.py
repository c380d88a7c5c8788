"""A process pool that survives its workers: one item per worker at a time, so a worker killed
by a signal (the out-of-memory killer's SIGKILL) or out of memory costs only the item it held.

The pool hands each item to an idle worker over the worker's own pipe and yields
(item, result) in completion order; an item whose worker died yields a `WorkerFailure` with the
reason instead, and a fresh worker takes the next item. Workers exit when the main process dies:
they hold no pipe end but their own (so nothing keeps a dead pool alive), and a watchdog thread
ends a busy worker within a second of losing its parent.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from typing import Any

WATCH_INTERVAL_S = 0.5


@dataclass(frozen=True)
class WorkerFailure:
    """Why an item has no result: its worker died, ran out of memory, or the item raised."""

    reason: str


def _signal_name(number: int) -> str:
    try:
        return f"{number} ({signal.Signals(number).name})"
    except ValueError:
        return str(number)


def death_reason(exitcode: int | None) -> str:
    """'worker killed by signal 9 (SIGKILL)' or 'worker exited with code 3'."""
    if exitcode is not None and exitcode < 0:
        return f"worker killed by signal {_signal_name(-exitcode)}"
    return f"worker exited with code {exitcode}"


def _watch_parent(parent: int) -> None:
    """Exit at once when the parent (the main process, or the fork server that dies with it)
    is gone: a worker never outlives the run that started it."""
    while True:
        time.sleep(WATCH_INTERVAL_S)
        if os.getppid() != parent:
            os._exit(1)


def _serve(conn: Connection, function: Callable, initializer: Callable | None) -> None:
    """Worker loop: receive an item, send back ("ok", result) or ("failed", reason); end at EOF."""
    threading.Thread(target=_watch_parent, args=(os.getppid(),), daemon=True).start()
    if initializer is not None:
        initializer()
    while True:
        try:
            item = conn.recv()
        except (EOFError, OSError):
            return
        try:
            reply = ("ok", function(item))
        except MemoryError:
            reply = ("failed", "out of memory")
        except Exception as error:  # an internal error: raised again in the main process
            reply = ("raised", error)
        try:
            conn.send(reply)
        except (BrokenPipeError, EOFError, OSError):
            return
        except Exception:  # an exception that does not pickle: its trace as text
            conn.send(("raised", RuntimeError(traceback.format_exc())))


class _Worker:
    def __init__(self, context, function, initializer):
        self.conn, child = context.Pipe()
        self.process = context.Process(
            target=_serve, args=(child, function, initializer), daemon=True
        )
        self.process.start()
        child.close()
        self.item: Any = None
        self.busy = False

    def give(self, item: Any) -> bool:
        """Hand over an item; False when the worker is already dead (it takes none)."""
        self.item, self.busy = item, True
        try:
            self.conn.send(item)
        except OSError:  # died while idle (BrokenPipeError, ConnectionResetError)
            self.busy = False
            return False
        return True

    def stop(self) -> None:
        self.conn.close()
        self.process.join(5)
        if self.process.is_alive():
            self.process.kill()
            self.process.join()


def pool_map(
    function: Callable[[Any], Any],
    items: list,
    workers: int,
    context: multiprocessing.context.BaseContext,
    initializer: Callable | None = None,
) -> Iterator[tuple[Any, Any]]:
    """Yield (item, function(item) or WorkerFailure) for every item, in completion order.

    An exception other than MemoryError raised by the function is an internal error: it is raised
    here, as it would be without a pool."""
    pending = list(reversed(items))
    pool = [_Worker(context, function, initializer) for _ in range(min(workers, len(items)))]

    def hand(index: int) -> None:
        """Give the next item to pool[index], replacing the worker while it is dead."""
        item = pending.pop()
        while not pool[index].give(item):
            pool[index].stop()
            pool[index] = _Worker(context, function, initializer)

    try:
        for index in range(len(pool)):
            hand(index)
        while any(w.busy for w in pool):
            busy = [w for w in pool if w.busy]
            ready = wait([w.conn for w in busy] + [w.process.sentinel for w in busy])
            for index, worker in enumerate(pool):
                if not worker.busy:
                    continue
                if worker.conn in ready or worker.conn.poll():
                    try:
                        status, value = worker.conn.recv()
                    except (EOFError, OSError):
                        status, value = None, None
                    if status == "raised":
                        raise value
                    if status is not None:
                        worker.busy = False
                        yield worker.item, value if status == "ok" else WorkerFailure(value)
                        if pending:
                            hand(index)
                        continue
                if worker.process.sentinel in ready or not worker.process.is_alive():
                    worker.process.join()
                    reason = death_reason(worker.process.exitcode)
                    worker.conn.close()
                    item = worker.item
                    pool[index] = _Worker(context, function, initializer)
                    yield item, WorkerFailure(reason)
                    if pending:
                        hand(index)
    finally:
        for worker in pool:
            worker.stop()
