"""Shared bench machinery: paths, thread pinning, the one interleaved timing harness, tables.

The machine is shared and noisy, so timings are only ever compared within one run: every
method is timed in interleaved rounds (A B C A B C ...), and results are medians over rounds.
"""

from __future__ import annotations

import gc
import json
import multiprocessing
import os
import statistics
import time
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from pathlib import Path

BENCH_DIR = Path(__file__).resolve().parent
REPO_DIR = BENCH_DIR.parent
CACHE_DIR = BENCH_DIR / ".cache"  # derived inputs (e.g. upscaled panoramas), gitignored
RESULTS_DIR = BENCH_DIR / "results"  # <section>.json, gitignored

# Settings that must be made *before* numpy / OpenCV are imported; the runner sets these first
# thing, and subprocesses inherit them:
# - every thread pool limited to one thread;
# - numpy's advice to back large arrays with transparent huge pages turned off. Where the kernel
#   compacts memory to find huge pages at fault time (defrag "madvise"), a fault stalls for as
#   long as memory is fragmented, here by the bench's own panorama-sized workers, so a method's
#   time would depend on what ran before it: the renderer's 8192-wide trial measured 31 ms per
#   crop in its first round and 80 in the next ten. Plain pages cost every method about the
#   same few percent and keep timings about the code.
TIMING_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
    "NUMPY_MADVISE_HUGEPAGE": "0",
}


def timing_env() -> None:
    """Set TIMING_ENV (only effective before those libraries load)."""
    os.environ.update(TIMING_ENV)


def pin_threads() -> None:
    """One thread for OpenCV and OpenImageIO too, so every timing is a per-core number."""
    import cv2
    import OpenImageIO as oiio

    cv2.setNumThreads(1)
    oiio.attribute("threads", 1)


@dataclass(frozen=True)
class Sample:
    """One timed call: wall-clock and process CPU seconds.

    With every library on one thread, CPU time is the per-core cost; unlike wall time it does
    not count the time other processes on the shared machine had the core (cpu/wall < 1 shows
    how much that was).
    """

    wall: float
    cpu: float


def time_call(call: Callable[[], object]) -> Sample:
    """Time one call, after a garbage collection so no earlier trial's garbage is billed to it."""
    gc.collect()
    wall, cpu = time.perf_counter(), time.process_time()
    call()
    return Sample(time.perf_counter() - wall, time.process_time() - cpu)


def interleaved(
    trials: dict[Hashable, Callable[[], object]], repeats: int, warmup: int = 1
) -> dict[Hashable, list[Sample]]:
    """Run every trial once per round, in order, for warmup + repeats rounds (warmup discarded).

    Interleaving spreads the machine's load changes over all trials alike, so ratios taken
    within a round stay meaningful even when absolute times drift. Each trial runs in its own
    long-lived worker process (one at a time, never concurrently), like a real render worker
    that only ever runs that code: one trial's allocations cannot change another's speed
    through the shared heap. That matters here: these methods allocate panorama-sized arrays,
    whose first-touch page faults depend on what glibc kept from earlier frees (its mmap
    threshold adapts to them); on plain pages (TIMING_ENV) the renderer runs 1.4x slower at
    8192 wide when every large array is freshly mapped. Trials must be picklable (module-level
    functions, functools.partial).
    """
    workers = {key: _TrialWorker(trial) for key, trial in trials.items()}
    try:
        samples = {key: [] for key in trials}
        for round_index in range(warmup + repeats):
            for key, worker in workers.items():
                sample = worker.run()
                if round_index >= warmup:
                    samples[key].append(sample)
        return samples
    finally:
        for worker in workers.values():
            worker.close()


class _TrialWorker:
    """A spawned process that times its one trial each time it is asked."""

    def __init__(self, trial: Callable[[], object]):
        context = multiprocessing.get_context("spawn")  # a fresh interpreter, nothing inherited
        self._conn, child = context.Pipe()
        self._process = context.Process(target=_serve_trial, args=(child, trial), daemon=True)
        self._process.start()
        child.close()

    def run(self) -> Sample:
        self._conn.send(True)
        return self._conn.recv()  # EOFError if the worker died: a crash, reported as such

    def close(self) -> None:
        """Ask the worker to stop (it may already have died) and reap it."""
        try:
            self._conn.send(False)
        except OSError:
            pass
        self._process.join(timeout=10)
        if self._process.is_alive():
            self._process.kill()
        self._conn.close()


def _serve_trial(conn, trial: Callable[[], object]) -> None:
    """Worker loop: time the trial on every True received, stop on False."""
    pin_threads()
    while conn.recv():
        conn.send(time_call(trial))


def median(values) -> float:
    return float(statistics.median(values))


def paired_ratio(numerator: list[Sample], denominator: list[Sample]) -> float:
    """Median over rounds of the per-round CPU-time ratio (robust to drift between rounds)."""
    return median(n.cpu / d.cpu for n, d in zip(numerator, denominator))


def verdict(ok: bool) -> str:
    return "PASS" if ok else "MISS"


def table(headers: list[str], rows: list[list], title: str = "", left: int = 1) -> str:
    """Fixed-width text table of str() of each cell: the first `left` columns (labels)
    left-aligned, the others right-aligned (callers format their numbers)."""
    cells = [[str(v) for v in row] for row in [headers] + rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(headers))]

    def line(row):
        return "  ".join(
            c.ljust(w) if i < left else c.rjust(w) for i, (c, w) in enumerate(zip(row, widths))
        ).rstrip()

    rule = "  ".join("-" * w for w in widths)
    return "\n".join(
        ([title] if title else []) + [line(cells[0]), rule] + [line(row) for row in cells[1:]]
    )


def write_results(section: str, results: dict) -> Path:
    """bench/results/<section>.json."""
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    path = RESULTS_DIR / f"{section}.json"
    path.write_text(json.dumps(results, indent=2, sort_keys=True) + "\n")
    return path
