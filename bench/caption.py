"""Bench section "caption": requests per second of the caption client against a local server.

The whole online path of `puffin4m caption` is timed (crops read and base64-encoded, requests
hashed, sent, answers validated, every settled answer fsync'd to the cache, the table written)
against `python -m puffin4m.vlm.server` in its own process, on 512 x 512 JPEG crops of the bench
panorama, all three passes. Two settings:

- zero latency, concurrency 16: the client's own ceiling (target: >= 300 requests/s, so the
  client is never what a GPU server waits on);
- 200 ms per answer, concurrency 64: the ideal is 64 / 0.2 s = 320 requests/s (target: within
  10% of it).

Each trial starts from an empty cache; the median over rounds is reported.
"""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import psutil

from puffin4m.engine import tables
from puffin4m.engine.config import CaptionConfig, PipelineConfig
from puffin4m.engine.stage import AnswerSource
from puffin4m.geometry.terms import photographic_terms
from puffin4m.imaging.panorama_io import encode_jpeg, read_panorama
from puffin4m.pipeline import run_stage

from .common import CACHE_DIR, median, table, verdict
from .panoramas import bench_panorama

VIEWS, QUICK_VIEWS = 1000, 150
ROUNDS, QUICK_ROUNDS = 3, 1
CROP = 512
SETTINGS = (  # (name, server latency s, concurrency, target requests/s)
    ("zero latency", 0.0, 16, 300.0),
    ("200 ms latency", 0.2, 64, 0.9 * 64 / 0.2),
)


def bench_views(count: int) -> Path:
    """A render folder of `count` distinct crops of the bench panorama, made once."""
    folder = CACHE_DIR / f"caption_views_{count}" / "render"
    if (folder / "labels.parquet").is_file():
        return folder
    rgb = read_panorama(bench_panorama(4096)).rgb
    rng = np.random.default_rng(0)
    rows = []
    for index in range(count):
        y = int(rng.integers(0, rgb.shape[0] - CROP))
        x = int(rng.integers(0, rgb.shape[1] - CROP))
        view_id = f"bench_{index:04d}"
        path = folder / "views" / f"{view_id}.jpg"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(encode_jpeg(np.ascontiguousarray(rgb[y : y + CROP, x : x + CROP]), 90))
        roll, pitch = np.radians(rng.uniform(-45, 45, 2))
        vfov = math.radians(rng.uniform(20, 105))
        terms = photographic_terms(roll, pitch, vfov)
        rows.append(
            {
                "view_id": view_id,
                "pano_id": "bench",
                "view_index": index,
                "file": f"views/{view_id}.jpg",
                "roll": roll,
                "pitch": pitch,
                "yaw": 0.0,
                "vfov": vfov,
                "width": CROP,
                "height": CROP,
                "focal": CROP / 2 / math.tan(vfov / 2),
                "roll_term": terms["roll"],
                "pitch_term": terms["pitch"],
                "vfov_term": terms["vfov"],
                "vocabulary": "paper",
                "upsampling_factor": 1.0,
                "invalid_fraction": 0.0,
                "pano_width": rgb.shape[1],
                "pano_height": rgb.shape[0],
            }
        )
    tables.write_table(folder / "labels.parquet", rows, tables.LABELS)
    return folder


def _start_server(latency: float) -> tuple[subprocess.Popen, str]:
    """The dry-run server in its own process; returns it and its base URL."""
    process = subprocess.Popen(
        [sys.executable, "-m", "puffin4m.vlm.server", "--port", "0", "--latency", str(latency)],
        stdout=subprocess.PIPE,
        text=True,
    )
    line = process.stdout.readline()
    if not line.startswith("serving chat completions at "):
        process.kill()
        raise RuntimeError(f"the bench server did not start: {line!r}")
    return process, line.split()[-1]


def _cpu_seconds(process: psutil.Process) -> float:
    times = process.cpu_times()
    return times.user + times.system


def _trial(render_folder: Path, server: subprocess.Popen, url: str, concurrency: int) -> dict:
    """One captioning run of every view and pass from an empty cache; wall time, and the CPU
    time of the client (this process) and of the server."""
    server_process = psutil.Process(server.pid)
    with tempfile.TemporaryDirectory(dir=CACHE_DIR) as out:
        (Path(out) / "render").symlink_to(render_folder)
        config = PipelineConfig(
            caption=dataclasses.replace(CaptionConfig(), concurrency=concurrency)
        )
        server_cpu = _cpu_seconds(server_process)
        wall, cpu = time.perf_counter(), time.process_time()
        models = dict.fromkeys(("caption", "distill", "reasoning"), "m")
        stats = run_stage("caption", out, config, answers=AnswerSource(models, endpoint=url))
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        server_cpu = _cpu_seconds(server_process) - server_cpu
    sent = stats["requests_sent"]
    return {
        "requests": sent,
        "ok": sum(p["ok"] for p in stats["passes"].values()),
        "wall_s": wall,
        "requests_per_s": sent / wall,
        "client_cpu_ms_per_request": 1e3 * cpu / sent,
        "server_cpu_ms_per_request": 1e3 * server_cpu / sent,
        "load_average_1min": os.getloadavg()[0],
    }


def run(quick: bool) -> dict:
    CACHE_DIR.mkdir(parents=True, exist_ok=True)
    views = bench_views(QUICK_VIEWS if quick else VIEWS)
    rounds = QUICK_ROUNDS if quick else ROUNDS
    servers = {latency: _start_server(latency) for _, latency, _, _ in SETTINGS}
    try:
        trials = {
            name: [_trial(views, *servers[latency], concurrency) for _ in range(rounds)]
            for name, latency, concurrency, _ in SETTINGS
        }
    finally:
        for process, _ in servers.values():
            process.terminate()
            process.wait()
    results = {"views": QUICK_VIEWS if quick else VIEWS, "rounds": rounds, "settings": {}}
    rows = []
    for name, latency, concurrency, target in SETTINGS:
        summary = {
            k: median(t[k] for t in trials[name])
            for k in ("requests_per_s", "client_cpu_ms_per_request", "server_cpu_ms_per_request")
        }
        results["settings"][name] = {
            "latency_s": latency,
            "concurrency": concurrency,
            "target_requests_per_s": target,
            **summary,
            "trials": trials[name],
        }
        rows.append(
            [
                name,
                concurrency,
                trials[name][0]["requests"],
                f"{summary['requests_per_s']:.0f}",
                f"{target:.0f}",
                f"{summary['client_cpu_ms_per_request']:.2f}",
                f"{summary['server_cpu_ms_per_request']:.2f}",
                verdict(summary["requests_per_s"] >= target),
            ]
        )
    print(
        table(
            [
                "setting",
                "concurrency",
                "requests",
                "requests/s",
                "target",
                "client cpu ms/req",
                "server cpu ms/req",
                "",
            ],
            rows,
            title=f"caption client against the local chat server (median of {rounds})",
        )
    )
    return results
