"""Peak memory of a render worker: one panorama's views in a fresh process.

Each method runs in its own subprocess (`python -m bench.render_memory METHOD PATH`), so no
earlier allocation hides in the numbers. The worker imports everything and draws its cameras,
then resets the kernel's RSS high-water mark to the current RSS (`5 > /proc/self/clear_refs`,
Linux) and crops the panorama end to end (`crop_panorama`); the high-water mark (VmHWM) minus
the RSS after imports is exact, including peaks inside C calls that hold the GIL (which a
polling thread misses). The mark is also read and reset between the decode and the views, so
the table shows which phase sets the peak (the views phase includes the decoded panorama).
ru_maxrss is no use here: a child process inherits its parent's maximum across fork and exec.
Everything is also given as a multiple of the decoded 8-bit panorama, W * H * 3 bytes.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys

from puffin4m.imaging.panorama_io import probe

from .common import REPO_DIR, pin_threads, table, verdict
from .render_methods import METHODS, VIEWS, bench_cameras, crop_panorama

TARGET = 3.0  # ours: peak extra memory <= 3x the decoded panorama
OURS = "ours"
REFERENCES = ("floor", "decode")  # the least a renderer needs; what the decode alone needs
MB = 1 << 20


def run(path: str) -> dict:
    """Measure ours and the references on one panorama; print the table, return the results."""
    info = probe(path)
    decoded = info.width * info.height * 3
    methods = {name: _in_subprocess(name, path) for name in (OURS,) + REFERENCES}
    rows = []
    for name, m in methods.items():
        m["multiple"] = m["peak_extra_bytes"] / decoded
        rows.append(
            [
                name,
                f"{m['peak_extra_bytes'] / MB:.0f}",
                f"{m['multiple']:.2f}",
                f"{m['decode_peak_extra_bytes'] / decoded:.2f}",
                f"{m['views_peak_extra_bytes'] / decoded:.2f}",
                f"<= {TARGET:g}x" if name == OURS else "",
                verdict(m["multiple"] <= TARGET) if name == OURS else "(reference)",
            ]
        )
    title = (
        f"render worker peak memory: {VIEWS} views of {info.width}x{info.height}, fresh "
        f"process, peak RSS minus RSS after imports "
        f"(decoded panorama = {decoded / MB:.0f} MB)"
    )
    headers = [
        "method",
        "peak extra MB",
        "x decoded",
        "decode phase x",
        "views phase x",
        "target",
        "",
    ]
    print(table(headers, rows, title))
    return {
        "panorama": str(path),
        "decoded_bytes": decoded,
        "target_multiple": TARGET,
        "methods": methods,
    }


def _in_subprocess(method: str, path: str) -> dict:
    """Run the worker below in a fresh interpreter and parse its JSON line."""
    done = subprocess.run(
        [sys.executable, "-m", "bench.render_memory", method, str(path)],
        cwd=REPO_DIR,
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        raise RuntimeError(f"memory worker for {method!r} failed:\n{done.stderr}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def _status_bytes(field: str) -> int:
    """A size field of /proc/self/status (VmRSS, VmHWM), in bytes."""
    text = open("/proc/self/status").read()
    return int(re.search(rf"^{field}:\s+(\d+) kB", text, re.MULTILINE).group(1)) * 1024


def _reset_peak() -> None:
    """Linux: set this process's RSS high-water mark (VmHWM) to its current RSS."""
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")


def _split_at_views(method, peaks: dict):
    """`method` that first records the peak so far (the decode) and restarts the high-water
    mark, so the views' own peak (decoded panorama included) is measured separately."""

    def views(image, cameras):
        peaks["decode"] = _status_bytes("VmHWM")
        _reset_peak()
        yield from method(image, cameras)

    return views


def measure(method: str, path: str) -> dict:
    """Extra memory of crop_panorama(path) with `method`, in this (fresh) process: the peak
    over all of it, and over the decode and the views separately."""
    pin_threads()
    cameras = bench_cameras()
    _reset_peak()
    baseline = _status_bytes("VmRSS")
    peaks = {}
    crop_panorama(path, cameras, _split_at_views(METHODS[method], peaks))
    peaks["views"] = _status_bytes("VmHWM")
    return {
        "baseline_rss_bytes": baseline,
        "peak_extra_bytes": max(peaks.values()) - baseline,
        "decode_peak_extra_bytes": peaks["decode"] - baseline,
        "views_peak_extra_bytes": peaks["views"] - baseline,
    }


if __name__ == "__main__":
    print(json.dumps(measure(sys.argv[1], sys.argv[2])))
