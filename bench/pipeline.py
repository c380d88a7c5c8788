"""Pipeline benchmarks: whole-pipeline throughput with 1 and 2 workers on the local executor and
on Ray, shard writing against `tar`, and peak memory at 10 vs 100 panoramas (it must stay flat)."""

from __future__ import annotations

import importlib.util
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHARED_PANORAMAS = ROOT.parent / "shared" / "panoramas"  # real panoramas, when present
RECIPE = ROOT / "pipelines" / "puffin4m.toml"
# Ray on loopback, no usage report
RAY_ENVIRONMENT = {"RAY_USAGE_STATS_ENABLED": "0", "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}


def _cli(*args: object) -> float:
    """Run `python -m puffin4m ...`; wall seconds."""
    start = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "puffin4m", *map(str, args)],
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env={**os.environ, **RAY_ENVIRONMENT},
    )
    return time.perf_counter() - start


def _synthetic_panoramas(folder: Path, count: int, width: int = 1024) -> Path:
    """count synthetic rooms and outdoor scenes (JPEGs, width x width/2)."""
    code = (
        "import sys; from pathlib import Path; from puffin4m.imaging import synth; "
        "from puffin4m.imaging.panorama_io import write_image\n"
        "folder, count, width = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])\n"
        "for i in range(count):\n"
        "    scene = synth.room if i % 2 else synth.outdoor\n"
        "    write_image(folder / f'synth_{i:04d}.jpg', synth.to_srgb8(scene(width, i)))\n"
    )
    folder.mkdir(parents=True, exist_ok=True)
    subprocess.run([sys.executable, "-c", code, str(folder), str(count), str(width)], check=True)
    return folder


def throughput(work: Path, quick: bool) -> dict:
    """Panoramas per second of `puffin4m run` (full recipe) with 1 and 2 workers, on the local
    executor and on Ray (a cluster of that many CPUs started by the run: its start-up counts);
    medians of 3 runs each (1 with --quick)."""
    panoramas = (
        SHARED_PANORAMAS
        if SHARED_PANORAMAS.is_dir()
        else _synthetic_panoramas(work / "synthetic", 8)
    )
    count = sum(1 for p in panoramas.iterdir() if p.suffix.lower() in (".jpg", ".png", ".hdr"))
    executors = ["local"] + (["ray"] if importlib.util.find_spec("ray") else [])
    rows = {}
    for executor in executors:
        for workers in (1, 2):
            times = []
            for repeat in range(1 if quick else 3):
                out = work / f"run-{executor}-{workers}-{repeat}"
                times.append(
                    _cli(
                        "run",
                        "--pano-dir",
                        panoramas,
                        "--out",
                        out,
                        "--config",
                        RECIPE,
                        "--executor",
                        executor,
                        "--workers",
                        workers,
                    )
                )
                shutil.rmtree(out)
            rows[f"{executor}-{workers}"] = statistics.median(times)
    base = rows["local-1"]
    print(f"whole pipeline on {count} panoramas ({panoramas}), recipe {RECIPE.name}:")
    print("  executor  workers   seconds  panoramas/s  speed vs local 1 worker")
    for name, seconds in rows.items():
        executor, workers = name.split("-")
        print(
            f"  {executor:<8}  {workers:>7}  {seconds:8.1f}  {count / seconds:11.2f}"
            f"  {base / seconds:8.2f}x"
        )
    if "ray" not in executors:
        print("  ray: not installed (pip install 'puffin4m[ray]')")
    print("  (2 cores, shared machine; Ray's times include starting its cluster)")
    return {
        "panoramas": count,
        "seconds": rows,
        "panoramas_per_s": {name: count / seconds for name, seconds in rows.items()},
    }


def shard_writing(work: Path) -> dict:
    """The shards stage (planning, json, tar, indexes) against `tar` writing the same members."""
    from puffin4m.engine.config import load_config
    from puffin4m.pipeline import run_stage

    panoramas = _synthetic_panoramas(work / "shard-input", 12, width=2048)
    out = work / "shard-run"
    _cli("run", "--pano-dir", panoramas, "--out", out, "--config", RECIPE)
    shutil.rmtree(out / "shards")
    start = time.perf_counter()
    run_stage("shards", out, load_config(RECIPE))
    ours = time.perf_counter() - start
    members = work / "members"
    members.mkdir()
    for tar in sorted((out / "shards").glob("single-*.tar")):
        subprocess.run(["tar", "-xf", tar, "-C", members], check=True)
    size = sum(p.stat().st_size for p in members.iterdir())
    start = time.perf_counter()
    subprocess.run(["tar", "-cf", work / "plain.tar", "-C", members, "."], check=True)
    plain = time.perf_counter() - start
    mb = size / 1e6
    print(
        f"shard writing, {mb:.0f} MB of members: puffin4m shards stage {ours:.2f} s "
        f"({mb / ours:.0f} MB/s), tar -cf {plain:.2f} s ({mb / plain:.0f} MB/s): "
        f"{ours / plain:.1f}x tar's time"
    )
    return {"megabytes": mb, "ours_s": ours, "tar_s": plain, "ratio": ours / plain}


def memory(work: Path, quick: bool) -> dict:
    """Peak RSS of a 1-worker run on 10 and on 100 panoramas: flat, not growing."""
    counts = (10, 40) if quick else (10, 100)
    peaks = {}
    for count in counts:
        panoramas = _synthetic_panoramas(work / f"memory-{count}", count)
        code = (
            "import resource, sys, subprocess\n"
            "subprocess.run([sys.executable, '-m', 'puffin4m', *sys.argv[1:]], check=True,"
            " stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)\n"
            "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)"
        )
        result = subprocess.run(
            [
                sys.executable,
                "-c",
                code,
                "run",
                "--pano-dir",
                panoramas,
                "--out",
                work / f"memory-out-{count}",
                "--config",
                RECIPE,
            ],
            check=True,
            capture_output=True,
            text=True,
        )
        peaks[count] = int(result.stdout.split()[-1]) / 1024.0
    low, high = counts
    print(
        f"peak memory of a 1-worker run: {low} panoramas {peaks[low]:.0f} MB, "
        f"{high} panoramas {peaks[high]:.0f} MB: ratio {peaks[high] / peaks[low]:.2f}"
    )
    return {"peak_mb": peaks, "ratio": peaks[high] / peaks[low]}


def run(quick: bool) -> dict:
    with tempfile.TemporaryDirectory(prefix="puffin4m-bench-") as tmp:
        work = Path(tmp)
        return {
            "throughput": throughput(work, quick),
            "shard_writing": shard_writing(work),
            "memory": memory(work, quick),
        }
