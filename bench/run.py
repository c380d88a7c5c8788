"""puffin4m benchmarks (`make bench`): a small runner over sections.

    .venv/bin/python bench/run.py [--only NAME] [--quick]

Each section prints fixed-width tables and returns its results, written to
bench/results/<name>.json. Timings are per core (every library pinned to one thread, on plain
memory pages: bench.common.TIMING_ENV) and compared only within one run; nothing here asserts
a timing. The exit status is nonzero only when a section crashes.
"""

from __future__ import annotations

import argparse
import importlib
import os
import platform
import sys
import time
import traceback
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # `bench` as a package

from bench.common import timing_env

timing_env()

# name -> module with run(quick: bool) -> dict; imported lazily, so one section's missing
# dependency cannot break the others
SECTIONS = {
    "render": "bench.render",
    "tonemap": "bench.tonemap",
    "pipeline": "bench.pipeline",
    "caption": "bench.caption",
    "align": "bench.align",
    "lens": "bench.lens",
    "reliability": "bench.reliability",
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", choices=sorted(SECTIONS), help="run just this section")
    parser.add_argument("--quick", action="store_true", help="fewer repeats (a smoke run)")
    args = parser.parse_args(argv)
    from bench.common import pin_threads, write_results

    pin_threads()
    print(_machine_line())
    failed = []
    for name in [args.only] if args.only else SECTIONS:
        if not _run_section(name, args.quick, write_results):
            failed.append(name)
    if failed:
        print(f"crashed sections: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


def _run_section(name: str, quick: bool, write_results) -> bool:
    """Run one section, print its tables and write its JSON; False if it crashed."""
    print(f"\n=== {name} ===")
    start = time.perf_counter()
    try:
        results = importlib.import_module(SECTIONS[name]).run(quick)
    except Exception:  # report and carry on with the other sections
        traceback.print_exc()
        return False
    results["elapsed_s"] = time.perf_counter() - start
    results["quick"] = quick
    path = write_results(name, results)
    print(f"\n[{name}: {results['elapsed_s']:.0f} s, results in {path}]", flush=True)
    return True


def _machine_line() -> str:
    """What the numbers were measured on, including how busy the machine was."""
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    return (
        f"puffin4m bench: {platform.machine()}, {os.cpu_count()} cpus, load average {load}, "
        f"Python {platform.python_version()}, 1 thread per library"
    )


if __name__ == "__main__":
    sys.exit(main())
