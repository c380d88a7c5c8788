"""Never wrong, never stuck: cached results follow their inputs' content and the config, one
writer per output folder, failures stay with their panorama or chunk, and every user error is
one `Error:` line."""

from __future__ import annotations

import http.server
import json
import multiprocessing
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import SMALL_RUN_CONFIG, assert_same_tree, cli, puffin4m_command

from puffin4m import pipeline
from puffin4m.engine import lease, pool
from puffin4m.engine.atomic import atomic_directory, remove_temporaries
from puffin4m.engine.config import load_config
from puffin4m.engine.stage import Inputs
from puffin4m.engine.tables import read_table
from puffin4m.imaging import synth
from puffin4m.imaging.panorama_io import write_image

CONFIG = SMALL_RUN_CONFIG


def one_error_line(result) -> str:
    """The single `Error:` line a user error prints (and nothing else on stderr but progress
    bars)."""
    lines = [line for line in result.stderr.splitlines() if line.strip() and "%|" not in line]
    assert result.returncode == 2, (result.returncode, result.stderr[-3000:])
    assert len(lines) == 1 and lines[0].startswith("Error: "), result.stderr[-3000:]
    return lines[0]


def write_panoramas(folder: Path, count: int = 6, width: int = 256) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for seed in range(count):
        scene = synth.room if seed % 2 == 0 else synth.outdoor
        write_image(folder / f"pano_{seed}.png", synth.to_srgb8(scene(width, seed)))
    return folder


@pytest.fixture(scope="module")
def config_path(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("config") / "test.toml"
    path.write_text(CONFIG)
    return path


@pytest.fixture(scope="module")
def pano_dir(tmp_path_factory) -> Path:
    return write_panoramas(tmp_path_factory.mktemp("panoramas"))


@pytest.fixture(scope="module")
def reference(tmp_path_factory, pano_dir, config_path) -> Path:
    """One uninterrupted single-worker run."""
    out = tmp_path_factory.mktemp("reference") / "out"
    result = cli("run", "--pano-dir", pano_dir, "--out", out, "--config", config_path)
    assert result.returncode == 0, result.stderr
    return out


def config_with(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "config.toml"
    path.write_text(CONFIG + "\n" + text if not text.lstrip().startswith("[") else text)
    return path


# ---- results keyed by content and config ------------------------------------------------


def test_a_panorama_replaced_after_align_is_not_rendered_under_its_old_id(tmp_path, config_path):
    panos = write_panoramas(tmp_path / "panos", count=2)
    out = tmp_path / "out"
    assert cli("align", "--pano-dir", panos, "--out", out, "--config", config_path).returncode == 0
    old = {
        r["path"]: r["pano_id"]
        for r in read_table(out / "ingest" / "panoramas.parquet").to_pylist()
    }
    replaced = panos / "pano_0.png"
    write_image(replaced, synth.to_srgb8(synth.outdoor(256, 99)))
    result = cli("render", "--out", out, "--config", config_path)
    assert result.returncode == 0, result.stderr
    status = {r["pano_id"]: r for r in read_table(out / "render" / "status.parquet").to_pylist()}
    stale = status[old[str(replaced)]]
    assert stale["status"] == "failed" and "changed since ingest" in stale["reason"]
    labels = read_table(out / "render" / "labels.parquet")["pano_id"].to_pylist()
    assert old[str(replaced)] not in labels
    assert cli("run", "--pano-dir", panos, "--out", out, "--config", config_path).returncode == 0
    fresh = tmp_path / "fresh"
    assert cli("run", "--pano-dir", panos, "--out", fresh, "--config", config_path).returncode == 0
    assert (out / "shards" / "single-000000.tar").read_bytes() == (
        fresh / "shards" / "single-000000.tar"
    ).read_bytes()


def test_a_file_unreadable_at_first_is_ingested_once_it_reads(tmp_path, monkeypatch, config_path):
    from puffin4m.pipeline import run_stage
    from puffin4m.stages import ingest

    panos = write_panoramas(tmp_path / "panos", count=1)
    out, config = tmp_path / "out", load_config(config_path)

    def denied(path):
        raise PermissionError(13, "Permission denied", str(path))

    with monkeypatch.context() as patch:
        patch.setattr(ingest, "file_sha256", denied)
        first = run_stage("ingest", out, config, inputs=Inputs(panos))
    assert first["panoramas"] == {"ok": 0, "failed": 1}
    (row,) = read_table(out / "ingest" / "panoramas.parquet").to_pylist()
    assert row["status"] == "failed" and "Permission denied" in row["reason"]
    again = run_stage("ingest", out, config, inputs=Inputs(panos))
    assert again["panoramas"] == {"ok": 1, "failed": 0}


def test_changed_ingest_limits_redo_the_decisions(tmp_path):
    panos = write_panoramas(tmp_path / "panos", count=1)  # 256 x 128
    out = tmp_path / "out"
    strict, loose = tmp_path / "strict.toml", tmp_path / "loose.toml"
    strict.write_text("[ingest]\nmin_height = 600\n")
    loose.write_text("[ingest]\nmin_height = 128\n")
    for config, expected in ((strict, "failed"), (loose, "ok"), (strict, "failed")):
        assert cli("ingest", "--pano-dir", panos, "--out", out, "--config", config).returncode == 0
        (row,) = read_table(out / "ingest" / "panoramas.parquet").to_pylist()
        assert row["status"] == expected


def test_a_mask_added_after_rendering_gives_what_a_fresh_run_gives(tmp_path, config_path):
    panos = write_panoramas(tmp_path / "panos", count=2)
    out, fresh = tmp_path / "out", tmp_path / "fresh"
    assert cli("run", "--pano-dir", panos, "--out", out, "--config", config_path).returncode == 0
    mask = np.full((128, 256), 255, np.uint8)
    mask[:, :128] = 0  # the left half is missing: most views are dropped
    write_image(panos / "pano_0.mask.png", mask)
    assert cli("run", "--pano-dir", panos, "--out", out, "--config", config_path).returncode == 0
    assert cli("run", "--pano-dir", panos, "--out", fresh, "--config", config_path).returncode == 0
    assert_same_tree(out / "render", fresh / "render")
    assert_same_tree(out / "shards", fresh / "shards")


# ---- the whole config validated before any stage runs ------------------------------


@pytest.mark.parametrize(
    "section, text, key, given",
    [
        ("render", "width = 256.5", "render.width", "256.5"),
        ("render", "pitch_deg = [-120, 120]", "render.pitch_deg", "-120"),
        ("render", 'width = "256"', "render.width", "'256'"),
        ("render", "width = true", "render.width", "True"),
        ("render", "vfov_deg = 60", "render.vfov_deg", "60"),
        ("render", "vfov_deg = [90]", "render.vfov_deg", "[90]"),
        ("render", "roll_deg = [-200, 10]", "render.roll_deg", "-200"),
        ("render", "vfov_deg = [0, 90]", "render.vfov_deg", "[0, 90]"),
        ("render", 'vocabulary = "klingon"', "render.vocabulary", "klingon"),
        ("render", "jpeg_quality = 500", "render.jpeg_quality", "500"),
        ("render", "max_invalid_fraction = 2", "render.max_invalid_fraction", "2"),
        ("render", "views_per_4k = -3", "render.views_per_4k", "-3"),
        ("ingest", 'max_pixels = "lots"', "ingest.max_pixels", "'lots'"),
        ("ingest", "max_pixels = -1", "ingest.max_pixels", "-1"),
        ("ingest", "aspect_slack = -1", "ingest.aspect_slack", "-1"),
        ("ingest", "min_height = -10", "ingest.min_height", "-10"),
        ("ingest", "min_heigth = 10", "ingest.min_heigth", "min_heigth"),
        ("caption", 'timeout_s = "10"', "caption.timeout_s", "'10'"),
        (None, "seed = 1.7", "seed", "1.7"),
    ],
)
def test_every_bad_config_value_is_one_error_naming_its_key(
    tmp_path, pano_dir, section, text, key, given
):
    config = tmp_path / "bad.toml"
    config.write_text((f"[{section}]\n" if section else "") + text + "\n")
    out = tmp_path / "out"
    line = one_error_line(cli("run", "--pano-dir", pano_dir, "--out", out, "--config", config))
    assert key in line and given in line
    assert not out.exists()  # refused before any stage ran


def test_out_naming_a_file_and_shards_before_render_are_one_error_line(tmp_path, pano_dir):
    file = tmp_path / "a_file"
    file.write_text("x")
    assert "a_file" in one_error_line(cli("run", "--pano-dir", pano_dir, "--out", file))
    out = tmp_path / "out"
    assert cli("ingest", "--pano-dir", pano_dir, "--out", out).returncode == 0
    assert "run `puffin4m" in one_error_line(cli("shards", "--out", out))


def test_a_valid_config_keeps_its_values(tmp_path):

    path = tmp_path / "ok.toml"
    path.write_text(
        "seed = 3\n[render]\nwidth = 320\nvfov_deg = [30, 90]\nviews_per_4k = 8\n"
        "[tonemap]\nwhite = 4\n"
    )
    config = load_config(path)
    assert (config.seed, config.render.width, config.render.vfov_deg) == (3, 320, (30.0, 90.0))
    assert config.render.views_per_4k == 8.0 and config.tonemap.white == 4.0


# ---- one writer per output folder; shard jobs never collide ----------------------------


def test_a_live_writers_temporary_survives_another_runs_cleanup(tmp_path):
    with atomic_directory(tmp_path / "chunk") as tmp:
        (tmp / "part").write_bytes(b"x")
        remove_temporaries(tmp_path)  # as a second run on the same folder does on start
        assert (tmp / "part").is_file()
    assert (tmp_path / "chunk" / "part").read_bytes() == b"x"


def test_a_dead_writers_temporary_is_cleaned(tmp_path):
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    ).stdout.strip()
    token = lease.owner_token().rsplit("_", 2)[0] + f"_{dead}_0"
    leftover = tmp_path / f".chunk.{token}.abcd1234.tmp"
    leftover.mkdir()
    remove_temporaries(tmp_path)
    assert not leftover.exists()


def test_a_killed_runs_table_temporaries_are_gone_after_the_next_run(
    tmp_path, pano_dir, config_path, reference
):
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    ).stdout.strip()
    token = lease.owner_token().rsplit("_", 2)[0] + f"_{dead}_0"
    leftovers = [
        out / "ingest" / f".panoramas.parquet.{token}.abcd1234.tmp",
        out / "split" / f".split.parquet.{token}.abcd1234.tmp",
        out / "render" / f".labels.parquet.{token}.abcd1234.tmp",
    ]
    for leftover in leftovers:
        leftover.write_bytes(b"half a table")
    ctx = pipeline.context(out, load_config(config_path), inputs=Inputs(pano_dir))
    pipeline.run(ctx)
    assert_same_tree(out, reference)


def test_a_run_on_a_held_output_folder_refuses_naming_the_holder(tmp_path, pano_dir):
    out = tmp_path / "out"
    with lease.OutputLock(out, command="puffin4m run (the test)"):
        line = one_error_line(cli("run", "--pano-dir", pano_dir, "--out", out))
        assert f"pid {os.getpid()}" in line and "in use by a run" in line
        assert "(the test)" in line
        shard = one_error_line(cli("run", "--pano-dir", pano_dir, "--out", out, "--shard", "0/2"))
        assert f"pid {os.getpid()}" in shard
    with lease.OutputLock(out, shared=True):  # a --shard job: others may join, a run may not
        assert "a --shard job" in one_error_line(cli("run", "--pano-dir", pano_dir, "--out", out))
    assert not list((out / ".puffin4m" / "leases").iterdir())


def test_a_lease_half_written_by_a_killed_run_is_removed_by_the_next_holder(tmp_path):
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    ).stdout.strip()
    token = lease.owner_token().rsplit("_", 2)[0] + f"_{dead}_0"
    leases = tmp_path / ".puffin4m" / "leases"
    leases.mkdir(parents=True)
    (leases / f"{token}.json").write_text('{"host": "')
    with lease.OutputLock(tmp_path):
        pass
    assert not list(leases.iterdir())


def test_two_runs_started_together_never_crash_and_give_one_runs_bytes(tmp_path, config_path):
    panos = write_panoramas(tmp_path / "panos", count=4, width=1024)
    out, fresh = tmp_path / "out", tmp_path / "fresh"
    command = puffin4m_command(
        "run",
        "--pano-dir",
        panos,
        "--out",
        out,
        "--config",
        config_path,
    )
    runs = [
        subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    codes = sorted(run.wait(300) for run in runs)
    assert codes in ([0, 0], [0, 2]), [run.stderr.read()[-2000:] for run in runs]
    assert cli("run", "--pano-dir", panos, "--out", fresh, "--config", config_path).returncode == 0
    assert_same_tree(out / "shards", fresh / "shards")


def test_concurrent_shard_jobs_then_merge_give_one_runs_bytes(
    tmp_path, pano_dir, config_path, reference
):
    out = tmp_path / "out"
    jobs = [
        subprocess.Popen(
            puffin4m_command(
                "run",
                "--pano-dir",
                pano_dir,
                "--out",
                out,
                "--config",
                config_path,
                "--shard",
                f"{index}/4",
            ),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        for index in range(4)
    ]
    for job in jobs:
        assert job.wait(300) == 0, job.stderr.read()
    assert cli("run", "--pano-dir", pano_dir, "--out", out, "--config", config_path).returncode == 0
    assert_same_tree(out, reference)


# ---- failures stay with their chunk; workers die with the run --------------------------


def _kill_self_on_three(item: int) -> int:
    if item == 3:
        os.kill(os.getpid(), signal.SIGKILL)
    if item == 5:
        raise MemoryError
    return item * 10


def test_a_killed_worker_fails_only_the_item_it_held():
    context = multiprocessing.get_context("forkserver")
    results = dict(pool.pool_map(_kill_self_on_three, list(range(8)), 2, context))
    assert results.pop(3) == pool.WorkerFailure("worker killed by signal 9 (SIGKILL)")
    assert results.pop(5) == pool.WorkerFailure("out of memory")
    assert results == {i: i * 10 for i in (0, 1, 2, 4, 6, 7)}


def _descendants(pid: int) -> set[int]:
    parents = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        parents[int(stat.parent.name)] = int(fields[1])
    found, frontier = set(), {pid}
    while frontier:
        frontier = {child for child, parent in parents.items() if parent in frontier} - found
        found |= frontier
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _wait_for_workers(process: subprocess.Popen, count: int, timeout: float = 60) -> set[int]:
    """The run's pool workers (grandchildren: the fork server's children) once `count` run."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        children = _descendants(process.pid)
        workers = (
            {
                pid
                for pid in children
                if int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
                != process.pid
            }
            if children
            else set()
        )
        if len(workers) >= count:
            return workers
        time.sleep(0.05)
    raise AssertionError("no pool workers appeared")


def test_a_run_whose_worker_is_killed_finishes_and_retry_failed_completes_it(tmp_path, config_path):
    panos = write_panoramas(tmp_path / "panos", count=6, width=1024)
    out, fresh = tmp_path / "out", tmp_path / "fresh"
    command = puffin4m_command(
        "run",
        "--pano-dir",
        panos,
        "--out",
        out,
        "--config",
        config_path,
        "--workers",
        "2",
    )
    process = subprocess.Popen(
        command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    render_chunks = out / "render" / "chunks"  # a render worker: its chunk records the death
    deadline = time.time() + 300
    while not render_chunks.is_dir() and time.time() < deadline:
        time.sleep(0.02)
    victim = min(_wait_for_workers(process, 2))
    os.kill(victim, signal.SIGKILL)
    assert process.wait(300) == 0, process.stderr.read()
    report = cli("status", out, "--config", config_path).stdout
    assert "worker killed by signal 9" in report
    assert subprocess.run(command + ["--retry-failed"], capture_output=True).returncode == 0
    assert "worker killed" not in cli("status", out, "--config", config_path).stdout
    assert cli("run", "--pano-dir", panos, "--out", fresh, "--config", config_path).returncode == 0
    assert_same_tree(out / "shards", fresh / "shards")


def test_workers_exit_when_the_main_process_is_killed(tmp_path, config_path):
    panos = write_panoramas(tmp_path / "panos", count=6, width=1024)
    process = subprocess.Popen(
        puffin4m_command(
            "run",
            "--pano-dir",
            panos,
            "--out",
            tmp_path / "out",
            "--config",
            config_path,
            "--workers",
            "2",
        ),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    _wait_for_workers(process, 2)
    helpers = _descendants(process.pid)
    os.kill(process.pid, signal.SIGKILL)  # the main process only, as a scheduler may
    process.wait()
    deadline = time.time() + 15
    while any(_alive(pid) for pid in helpers) and time.time() < deadline:
        time.sleep(0.1)
    assert not [pid for pid in helpers if _alive(pid)]


def test_a_panorama_too_big_for_memory_fails_alone(tmp_path, config_path):
    import resource

    panos = write_panoramas(tmp_path / "panos", count=1)
    # inside the default pixel limit; about 1 MB of PNG, 768 MiB of decoded pixels
    write_image(panos / "bomb.png", np.zeros((11584, 23168, 3), np.uint8))
    assert (panos / "bomb.png").stat().st_size < 2_000_000
    out = tmp_path / "out"
    # what the tool needs to start, plus well under the bomb's decoded pixels
    started = subprocess.run(
        [
            sys.executable,
            "-c",
            "import puffin4m.cli, puffin4m.stages; print(open('/proc/self/status').read())",
        ],
        capture_output=True,
        text=True,
    ).stdout
    peak_kb = int(
        next(line for line in started.splitlines() if line.startswith("VmPeak")).split()[1]
    )
    limit = peak_kb * 1024 + (300 << 20)

    def cap_memory():
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))

    result = cli(
        "run",
        "--pano-dir",
        panos,
        "--out",
        out,
        "--config",
        config_path,
        "--workers",
        "2",
        preexec_fn=cap_memory,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    status = {
        Path(r["path"]).name: r for r in read_table(out / "render" / "status.parquet").to_pylist()
    }
    assert status["pano_0.png"]["status"] == "ok" and status["pano_0.png"]["views"] == 4
    assert status["bomb.png"]["status"] == "failed"
    assert "out of memory" in status["bomb.png"]["reason"]


# ---- one-line errors --------------------------------------------------------------------


def _mount(kind: str, target: Path, *options: str) -> None:
    target.mkdir(parents=True, exist_ok=True)
    result = subprocess.run(
        ["mount", *options, "-t", kind, kind, str(target)]
        if kind == "tmpfs"
        else ["mount", *options, kind, str(target)],
        capture_output=True,
    )
    if result.returncode != 0:
        pytest.skip(f"cannot mount here: {result.stderr.decode().strip()}")


@pytest.fixture
def mounts():
    mounted = []
    yield mounted
    for target in reversed(mounted):
        subprocess.run(["umount", str(target)], capture_output=True)


def test_a_full_disk_is_one_error_line_naming_the_path(tmp_path, pano_dir, config_path, mounts):
    disk = tmp_path / "disk"
    _mount("tmpfs", disk, "-o", "size=300k")
    mounts.append(disk)
    line = one_error_line(
        cli("run", "--pano-dir", pano_dir, "--out", disk / "out", "--config", config_path)
    )
    assert "no space left on device" in line and str(disk / "out") in line


def test_a_read_only_output_is_refused_before_any_work(
    tmp_path, config_path, reference, pano_dir, mounts
):
    copy = tmp_path / "copy"
    shutil.copytree(reference, copy)
    readonly = tmp_path / "readonly"
    _mount(str(copy), readonly, "--bind", "-o", "ro")
    mounts.append(readonly)
    subprocess.run(["mount", "-o", "remount,bind,ro", str(readonly)], capture_output=True)
    line = one_error_line(
        cli("run", "--pano-dir", pano_dir, "--out", readonly, "--config", config_path)
    )
    assert "cannot write" in line and str(readonly) in line


def test_an_unchanged_ingest_table_is_not_rewritten(tmp_path, pano_dir, config_path):
    out = tmp_path / "out"
    assert (
        cli("ingest", "--pano-dir", pano_dir, "--out", out, "--config", config_path).returncode == 0
    )
    table = out / "ingest" / "panoramas.parquet"
    before = table.stat()
    assert (
        cli("ingest", "--pano-dir", pano_dir, "--out", out, "--config", config_path).returncode == 0
    )
    after = table.stat()
    assert (after.st_ino, after.st_mtime_ns) == (before.st_ino, before.st_mtime_ns)


class _Refusing(http.server.BaseHTTPRequestHandler):
    """Answers every request with the class's status and a long body echoing its headers."""

    status = 401

    def do_POST(self):
        self.rfile.read(int(self.headers.get("Content-Length", 0)))
        body = ("refused. headers were: " + str(dict(self.headers)) + " " + "x" * 5000).encode()
        self.send_response(self.status)
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *args):
        pass


@pytest.fixture(params=[401, 403, 404])
def refusing_server(request):
    handler = type("Handler", (_Refusing,), {"status": request.param})
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield request.param, f"http://127.0.0.1:{server.server_address[1]}/v1"
    server.shutdown()


def test_a_refusing_endpoint_is_one_error_line_without_the_key(
    tmp_path, reference, config_path, refusing_server, pano_dir
):
    status, url = refusing_server
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    secret = "sk-test-0123456789abcdef"
    env = {**os.environ, "OPENAI_API_KEY": secret}
    for command in (
        ("caption", out, "--endpoint", url, "--model", "m", "--config", config_path),
        (
            "run",
            "--pano-dir",
            pano_dir,
            "--out",
            out,
            "--config",
            config_path,
            "--endpoint",
            url,
            "--model",
            "m",
        ),
    ):
        result = cli(*command, env=env, timeout=120)
        line = one_error_line(result)
        assert f"HTTP {status}" in line and secret not in result.stderr + result.stdout
        assert len(line) < 400


# ---- true status, every input entry listed, no noise ------------------------------------


def test_status_says_shards_pending_until_every_task_set_is_written(
    tmp_path, reference, config_path
):
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    for path in (out / "shards").glob("photography*"):
        path.unlink()
    text = cli("status", out, "--config", config_path).stdout
    (shards_line,) = [line for line in text.splitlines() if line.startswith("shards")]
    assert "pending" in shards_line
    assert "done" in next(
        line
        for line in cli("status", reference, "--config", config_path).stdout.splitlines()
        if line.startswith("shards")
    )


def test_every_entry_that_is_not_a_panorama_is_listed_with_its_reason(tmp_path, config_path):
    panos = write_panoramas(tmp_path / "panos", count=1)
    (panos / "dangling.jpg").symlink_to(panos / "gone.jpg")
    (panos / "loop.jpg").symlink_to(panos / "loop.jpg")
    os.mkfifo(panos / "fifo.png")
    (panos / "folder.jpg").mkdir()
    out = tmp_path / "out"
    result = cli("ingest", "--pano-dir", panos, "--out", out, "--config", config_path, timeout=60)
    assert result.returncode == 0, result.stderr
    rows = {
        Path(r["path"]).name: r
        for r in read_table(out / "ingest" / "panoramas.parquet").to_pylist()
    }
    expected = {
        "dangling.jpg": "dangling symbolic link",
        "loop.jpg": "symbolic link loop",
        "fifo.png": "not a regular file",
        "folder.jpg": "a directory",
    }
    for name, reason in expected.items():
        assert rows[name]["status"] == "failed" and reason in rows[name]["reason"], rows[name]
    assert rows["pano_0.png"]["status"] == "ok"


def test_an_empty_panorama_folder_is_an_error(tmp_path):
    (tmp_path / "empty").mkdir()
    assert "no panoramas" in one_error_line(
        cli("run", "--pano-dir", tmp_path / "empty", "--out", tmp_path / "out")
    )


def test_align_failure_reasons_do_not_name_the_file(tmp_path, config_path):
    from puffin4m.engine.layout import Layout

    panos = tmp_path / "panos"
    panos.mkdir()
    good = tmp_path / "good.png"
    write_image(good, synth.to_srgb8(synth.room(256, 0)))
    data = good.read_bytes()
    for name in ("a.png", "b.png"):
        (panos / name).write_bytes(data[: len(data) // 2])  # passes ingest, fails to decode
    (panos / "b.png").write_bytes(data[: len(data) // 2] + b"\0")
    out = tmp_path / "out"
    assert cli("align", "--pano-dir", panos, "--out", out, "--config", config_path).returncode == 0
    reasons = [r["reason"] for r in read_table(Layout(out).alignments_table).to_pylist()]
    assert len(reasons) == 2 and len(set(reasons)) == 1 and "a.png" not in reasons[0]


def test_a_cached_failure_is_counted_by_its_reason(tmp_path):
    import dataclasses

    from test_caption import FAST, MODELS, make_views

    from puffin4m.engine.config import PipelineConfig
    from puffin4m.engine.stage import AnswerSource
    from puffin4m.pipeline import run_stage
    from puffin4m.vlm.server import ChatServer, FaultPlan

    out = tmp_path / "out"
    make_views(out, 2)
    config = PipelineConfig(caption=dataclasses.replace(FAST, passes=("caption",)))
    with ChatServer(faults=FaultPlan(scenarios=(("refusal",),))) as server:
        answers = AnswerSource(models=MODELS, endpoint=server.url)
        for _ in range(2):  # the second run answers from the cache
            stats = run_stage("caption", out, config, answers=answers)
    reasons = stats["passes"]["caption"]["failure_reasons"]
    assert None not in reasons and "null" not in json.dumps(reasons)
    assert sum(reasons.values()) == 2 and all("refus" in reason for reason in reasons)


def test_the_aesthetic_stage_names_itself_in_its_progress(tmp_path, reference, config_path):
    from puffin4m.vlm.server import ChatServer

    out = tmp_path / "out"
    shutil.copytree(reference, out)
    with ChatServer() as server:
        result = cli(
            "aesthetic",
            out,
            "--endpoint",
            server.url,
            "--model",
            "m",
            "--config",
            config_path,
            timeout=300,
        )
    assert result.returncode == 0, result.stderr[-2000:]
    assert "aesthetic" in result.stderr and "caption" not in result.stderr


def test_a_chunk_claimed_by_a_live_job_is_left_to_it(tmp_path):
    from puffin4m.engine import chunks
    from puffin4m.engine.executor import Executor

    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        time.sleep(0.2)
        token = (
            lease.owner_token().rsplit("_", 2)[0]
            + f"_{holder.pid}_"
            + Path(f"/proc/{holder.pid}/stat").read_text().rsplit(")", 1)[1].split()[19]
        )
        planned = chunks.plan([("a1",), ("b1",)], 1, pano_id=lambda item: item[0])
        (tmp_path / chunks.CLAIMS).mkdir()
        (tmp_path / chunks.CLAIMS / "a").write_text(token)
        done = []
        ran = chunks.run_chunks(tmp_path, planned, done.append, Executor(), "test")
        assert ran == 1 and [c.chunk_id for c in done] == ["b"]
    finally:
        holder.kill()
        holder.wait()
    done.clear()
    assert chunks.run_chunks(tmp_path, planned, done.append, Executor(), "test") == 2
    assert not (tmp_path / chunks.CLAIMS).exists()  # released, folder and all


def test_a_killed_jobs_half_made_claim_is_cleaned(tmp_path):
    from puffin4m.engine import chunks
    from puffin4m.engine.executor import Executor

    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    ).stdout.strip()
    token = lease.owner_token().rsplit("_", 2)[0] + f"_{dead}_0"
    (tmp_path / chunks.CLAIMS).mkdir()
    (tmp_path / chunks.CLAIMS / f".a.{token}.abcd1234.tmp").write_text(token)
    (tmp_path / chunks.CLAIMS / "b").write_text(token)
    planned = chunks.plan([("a1",), ("b1",)], 1, pano_id=lambda item: item[0])
    assert chunks.run_chunks(tmp_path, planned, lambda chunk: None, Executor(), "test") == 2
    assert not (tmp_path / chunks.CLAIMS).exists()


def test_a_killed_jobs_claim_on_a_chunk_it_finished_is_cleaned(tmp_path):
    from puffin4m.engine import chunks
    from puffin4m.engine.executor import Executor

    planned = chunks.plan([("a1",)], 1, pano_id=lambda item: item[0])
    chunks.run_chunks(
        tmp_path,
        planned,
        lambda c: chunks.write_chunk(tmp_path, c, lambda tmp: None),
        Executor(),
        "t",
    )
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    ).stdout.strip()
    (tmp_path / chunks.CLAIMS).mkdir()
    (tmp_path / chunks.CLAIMS / "a").write_text(
        lease.owner_token().rsplit("_", 2)[0] + f"_{dead}_0"
    )
    assert chunks.run_chunks(tmp_path, planned, lambda chunk: None, Executor(), "test") == 0
    assert not (tmp_path / chunks.CLAIMS).exists()


def test_every_config_key_has_a_rule():
    import dataclasses

    from puffin4m.engine import config

    for section, (_, cls) in config._SECTIONS.items():
        assert {f.name for f in dataclasses.fields(cls)} == set(config.RULES[section]), section
    for path in Path(__file__).resolve().parents[1].glob("pipelines/*.toml"):
        config.load_config(path)  # every shipped pipeline passes its own checks
