"""Reliability measurements: N = 4 concurrent `--shard` jobs on one output folder (every job
must succeed and the merge must be byte-identical to one run), and a run whose pool workers are
SIGKILLed at random (the run must finish, record the killed chunks, and `--retry-failed` must
complete every panorama, byte-identical to an uninterrupted run). Counts, not timings."""

from __future__ import annotations

import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CONFIG = """
seed = 7
[pipeline]
chunk_digits = 1
[ingest]
min_height = 64
[render]
width = 96
height = 64
min_views = 4
max_views = 4
[split]
heldout_fraction = 0.0
[shards]
max_samples = 5
"""


def _command(*args: object) -> list[str]:
    return [sys.executable, "-m", "puffin4m", *map(str, args)]


def _tree(folder: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
    }


def _panoramas(folder: Path, count: int, width: int) -> Path:
    from puffin4m.imaging import synth
    from puffin4m.imaging.panorama_io import write_image

    folder.mkdir(parents=True)
    for seed in range(count):
        scene = synth.room if seed % 2 == 0 else synth.outdoor
        write_image(folder / f"pano_{seed}.png", synth.to_srgb8(scene(width, seed)))
    return folder


def concurrent_shard_jobs(root: Path, trials: int, jobs: int = 4) -> dict:
    """`trials` times: `jobs` concurrent `run --shard I/jobs`, then the merge."""
    panos, config = _panoramas(root / "panos", 12, 512), root / "shard.toml"
    config.write_text(CONFIG)
    reference = root / "reference"
    subprocess.run(
        _command("run", "--pano-dir", panos, "--out", reference, "--config", config),
        check=True,
        capture_output=True,
    )
    failed_jobs, identical = 0, 0
    for trial in range(trials):
        out = root / f"trial{trial}"
        started = [
            subprocess.Popen(
                _command(
                    "run",
                    "--pano-dir",
                    panos,
                    "--out",
                    out,
                    "--config",
                    config,
                    "--shard",
                    f"{index}/{jobs}",
                ),
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            for index in range(jobs)
        ]
        codes = [job.wait() for job in started]
        failed_jobs += sum(code != 0 for code in codes)
        merge = subprocess.run(
            _command("run", "--pano-dir", panos, "--out", out, "--config", config),
            capture_output=True,
        )
        same = merge.returncode == 0 and _tree(out) == _tree(reference)
        identical += same
        print(f"  trial {trial}: job exit codes {codes}, merge byte-identical: {same}", flush=True)
        shutil.rmtree(out)
    return {
        "jobs": jobs,
        "trials": trials,
        "failed_jobs": failed_jobs,
        "identical_merges": identical,
    }


def _workers(main: int) -> list[int]:
    """The pool workers of a run: its grandchildren (the fork server's children)."""
    parents = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            parents[int(stat.parent.name)] = int(stat.read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError):
            continue
    children = {pid for pid, parent in parents.items() if parent == main}
    return sorted(pid for pid, parent in parents.items() if parent in children)


def killed_workers(root: Path, kills: int, seed: int = 0) -> dict:
    """One run with 2 workers, `kills` of them SIGKILLed at random moments; then
    --retry-failed, and a comparison with an uninterrupted run."""
    rng = random.Random(seed)
    panos, config = _panoramas(root / "kill_panos", 16, 1024), root / "kill.toml"
    config.write_text(CONFIG)
    out, fresh = root / "killed", root / "fresh"
    run = _command("run", "--pano-dir", panos, "--out", out, "--config", config, "--workers", "2")
    process = subprocess.Popen(run, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    killed = 0
    while killed < kills and process.poll() is None:
        time.sleep(rng.uniform(0.2, 1.5))
        workers = _workers(process.pid)
        if workers:
            try:
                os.kill(rng.choice(workers), signal.SIGKILL)
                killed += 1
            except ProcessLookupError:
                pass
    code = process.wait()
    status = subprocess.run(
        _command("status", out, "--config", config), capture_output=True, text=True
    ).stdout
    recorded = sum(
        int(line.split("x")[0]) for line in status.splitlines() if "worker killed" in line
    )
    retry = subprocess.run(run + ["--retry-failed"], capture_output=True)
    after = subprocess.run(
        _command("status", out, "--config", config), capture_output=True, text=True
    ).stdout
    subprocess.run(
        _command("run", "--pano-dir", panos, "--out", fresh, "--config", config),
        check=True,
        capture_output=True,
    )
    same = all(_tree(out / name) == _tree(fresh / name) for name in ("render", "shards"))
    print(
        f"  {killed} workers killed, run exit code {code}, {recorded} panorama failures "
        f"recorded; --retry-failed exit code {retry.returncode}, failures left: "
        f"{'worker killed' in after}; byte-identical to an uninterrupted run: {same}"
    )
    return {
        "kills": killed,
        "run_exit_code": code,
        "recorded_failures": recorded,
        "retry_exit_code": retry.returncode,
        "failures_left": "worker killed" in after,
        "identical": same,
    }


def run(quick: bool) -> dict:
    root = Path(tempfile.mkdtemp(prefix="puffin4m-reliability-"))
    try:
        print("concurrent --shard jobs")
        shards = concurrent_shard_jobs(root, 2 if quick else 10)
        print("killed workers")
        kills = killed_workers(root, 2 if quick else 5)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return {"concurrent_shard_jobs": shards, "killed_workers": kills}
