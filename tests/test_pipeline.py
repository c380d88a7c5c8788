"""The staged pipeline end to end: the same bytes for any executor, worker count, --shard split or
interruption; bad inputs recorded, good ones all sharded; shards readable by webdataset and wids."""

import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
import webdataset as wds
from conftest import SMALL_RUN_CONFIG, assert_same_tree, cli, puffin4m_command

from puffin4m import pipeline
from puffin4m.engine.config import load_config
from puffin4m.engine.executor import Executor
from puffin4m.engine.stage import Inputs
from puffin4m.engine.tables import read_table
from puffin4m.imaging import synth
from puffin4m.imaging.panorama_io import write_image
from puffin4m.outputs.reader import camera_map_from_sample

SCHEMA = Path(__file__).resolve().parents[1] / "schemas" / "sample.schema.json"
CONFIG = SMALL_RUN_CONFIG + "with_camera_maps = true\n"


@pytest.fixture(scope="module")
def config_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("config") / "test.toml"
    path.write_text(CONFIG)
    return path


@pytest.fixture(scope="module")
def pano_dir(tmp_path_factory):
    """Six small good panoramas, and every kind of bad file beside them."""
    folder = tmp_path_factory.mktemp("panoramas")
    for seed in range(3):
        write_image(folder / f"room_{seed}.jpg", synth.to_srgb8(synth.room(256, seed)))
        write_image(folder / f"outdoor_{seed}.png", synth.to_srgb8(synth.outdoor(256, seed)))
    good = (folder / "room_0.jpg").read_bytes()
    (folder / "sub").mkdir()
    (folder / "sub" / "copy_of_room_0.jpg").write_bytes(good)  # duplicate content
    (folder / "truncated.jpg").write_bytes(good[: len(good) // 2])
    (folder / "empty.png").write_bytes(b"")
    (folder / "noise.jpg").write_bytes(os.urandom(5000))  # corrupt: not an image at all
    (folder / "notes.png").write_text("this is text, not a picture")
    write_image(folder / "square.png", np.zeros((128, 128, 3), np.uint8))  # not 2:1
    return folder


GOOD = {f"{kind}_{seed}" for kind in ("room", "outdoor") for seed in range(3)}
BAD = {"truncated.jpg", "empty.png", "noise.jpg", "notes.png", "square.png"}


@pytest.fixture(scope="module")
def reference(tmp_path_factory, pano_dir, config_path):
    """One uninterrupted single-worker run, in process."""
    out = tmp_path_factory.mktemp("reference")
    ctx = pipeline.context(
        out, load_config(config_path), executor=Executor("local", 1), inputs=Inputs(pano_dir)
    )
    pipeline.run(ctx)
    return out


def test_good_panoramas_are_all_sharded_and_bad_ones_recorded(reference):
    status_rows = read_table(reference / "render" / "status.parquet").to_pylist()
    by_name = {Path(r["path"]).name: r for r in status_rows}
    assert {Path(n).stem for n, r in by_name.items() if r["status"] == "ok"} == GOOD
    for name in BAD:
        assert by_name[name]["status"] == "failed" and name in by_name[name]["reason"]
    ingest = read_table(reference / "ingest" / "panoramas.parquet").to_pylist()
    room = next(r for r in ingest if r["path"].endswith("room_0.jpg"))
    assert [Path(p).name for p in room["duplicates"]] == ["copy_of_room_0.jpg"]
    keys = [
        s["__key__"]
        for s in wds.WebDataset(
            str(reference / "shards" / "single-{000000..000004}.tar"),
            shardshuffle=False,
            empty_check=False,
        )
    ]
    labels = read_table(reference / "render" / "labels.parquet")
    assert sorted(keys) == sorted(labels["view_id"].to_pylist()) and len(keys) == 24


def test_shards_read_back_with_webdataset_and_wids(reference):
    jsonschema = pytest.importorskip("jsonschema")
    schema = json.loads(SCHEMA.read_text())
    folder = reference / "shards"
    urls = [str(p) for p in sorted(folder.glob("single-*.tar"))]
    assert len(urls) == 5  # 24 samples, at most 5 a shard
    seen = []
    for sample in wds.WebDataset(urls, shardshuffle=False).decode("rgb"):
        assert sorted(k for k in sample if not k.startswith("__")) == ["camera.npy", "jpg", "json"]
        assert "." not in sample["__key__"] and sample["jpg"].shape == (64, 96, 3)
        jsonschema.validate(sample["json"], schema)
        np.testing.assert_allclose(sample["camera.npy"], camera_map_from_sample(sample), atol=1e-3)
        seen.append(sample["json"]["panorama"]["id"])
    same_neighbours = np.mean([a == b for a, b in zip(seen, seen[1:])])
    assert same_neighbours < 0.5  # shuffled across panoramas, not grouped
    wids = pytest.importorskip("wids")
    dataset = wids.ShardListDataset(str(folder / "single.wids.json"))
    assert len(dataset) == 24
    for i in range(len(dataset)):
        sample = dataset[i]
        assert sample[".json"]["view_id"] == sample["__key__"]  # wids decodes json and jpg
        assert np.asarray(sample[".jpg"]).shape == (64, 96, 3)
    index = read_table(folder / "single-000000.index.parquet").to_pylist()
    tar = (folder / "single-000000.tar").read_bytes()
    for entry in index:  # offsets point at each sample's first member header
        assert (
            tar[entry["offset"] : entry["offset"] + 100]
            .rstrip(b"\0")
            .decode()
            .startswith(entry["key"])
        )


def test_two_workers_give_the_same_bytes(tmp_path, pano_dir, config_path, reference):
    ctx = pipeline.context(
        tmp_path, load_config(config_path), executor=Executor("local", 2), inputs=Inputs(pano_dir)
    )
    pipeline.run(ctx)
    assert_same_tree(tmp_path, reference)


def test_shard_jobs_then_merge_give_the_same_bytes(tmp_path, pano_dir, config_path, reference):
    for index in range(3):
        result = cli(
            "run",
            "--pano-dir",
            pano_dir,
            "--out",
            tmp_path,
            "--config",
            config_path,
            "--shard",
            f"{index}/3",
        )
        assert result.returncode == 0, result.stderr
    assert not (tmp_path / "shards").exists()  # shard jobs leave the dataset-level steps
    result = cli("run", "--pano-dir", pano_dir, "--out", tmp_path, "--config", config_path)
    assert result.returncode == 0, result.stderr
    assert_same_tree(tmp_path, reference)


def test_ray_executor_gives_the_same_bytes(tmp_path, pano_dir, config_path, reference):
    pytest.importorskip("ray")
    result = cli(
        "run",
        "--pano-dir",
        pano_dir,
        "--out",
        tmp_path,
        "--config",
        config_path,
        "--executor",
        "ray",
        "--workers",
        "2",
        timeout=600,
    )
    assert result.returncode == 0, result.stderr
    assert_same_tree(tmp_path, reference)


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def ray_token(folder: Path) -> Path:
    """A new Ray authentication token in `folder`, for RAY_AUTH_TOKEN_PATH."""
    token = folder / "auth_token"
    token.write_text(secrets.token_hex(32))
    return token


@pytest.fixture
def ray_cluster():
    """A running Ray cluster of 2 CPUs on loopback, started as a user would start one
    (`ray start --head`, with its own authentication token: Ray requires one by default, and
    the head and every client read it from RAY_AUTH_TOKEN_PATH); yields (address, environment,
    temp folder). It is stopped by signalling the `ray start --block` process group this
    fixture started (`ray stop` would end every Ray process on the machine)."""
    pytest.importorskip("ray")
    port = _free_port()
    temp = Path(tempfile.mkdtemp(prefix="ray-", dir="/tmp"))  # short: Ray's socket paths
    token = ray_token(temp)
    environment = {
        **os.environ,
        "PYTHONPATH": str(Path(__file__).resolve().parents[1]),
        "RAY_USAGE_STATS_ENABLED": "0",
        "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0",  # Ray then keeps 127.0.0.1 as the node address
        "RAY_AUTH_TOKEN_PATH": str(token),
    }
    log = temp / "head.log"
    with open(log, "wb") as handle:
        head = subprocess.Popen(
            [
                str(Path(sys.executable).parent / "ray"),
                "start",
                "--head",
                "--block",
                "--port",
                str(port),
                "--num-cpus",
                "2",
                "--node-ip-address",
                "127.0.0.1",
                "--include-dashboard",
                "false",
                "--disable-usage-stats",
                "--temp-dir",
                str(temp),
            ],
            env=environment,
            stdout=handle,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    try:
        deadline = time.monotonic() + 180
        while b"Ray runtime started" not in log.read_bytes():
            if head.poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"ray start --head failed:\n{log.read_text()[-3000:]}")
            time.sleep(0.5)
        yield f"127.0.0.1:{port}", environment, temp
    finally:
        try:
            os.killpg(head.pid, signal.SIGTERM)
            head.wait(timeout=120)
        except ProcessLookupError:  # the head stopped by itself: pytest.fail above says why
            head.wait()
        except subprocess.TimeoutExpired:
            os.killpg(head.pid, signal.SIGKILL)
            head.wait()
        shutil.rmtree(temp, ignore_errors=True)


def test_an_existing_ray_cluster_gives_the_same_bytes(
    tmp_path, pano_dir, config_path, reference, ray_cluster
):
    address, environment, temp = ray_cluster
    result = cli(
        "run",
        "--pano-dir",
        pano_dir,
        "--out",
        tmp_path,
        "--config",
        config_path,
        "--executor",
        "ray",
        "--ray-address",
        address,
        env=environment,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert_same_tree(tmp_path, reference)
    # the chunks ran in the cluster's own workers
    assert list(temp.glob("session_*/logs/worker-*.out"))


def ray_run_errors(pano_dir, config_path, out, address, environment) -> list[str]:
    """The Error: lines of a run on the Ray cluster at `address`, which must fail within a
    minute."""
    pytest.importorskip("ray")
    result = cli(
        "run", "--pano-dir", pano_dir, "--out", out, "--config", config_path,
        "--executor", "ray", "--ray-address", address, env=environment, timeout=60,
    )  # fmt: skip
    assert result.returncode == 2, result.stderr[-3000:]
    return [line for line in result.stderr.splitlines() if line.startswith("Error:")]


def test_a_ray_address_nobody_answers_at_is_one_error_line(tmp_path, pano_dir, config_path):
    """Ray itself retries such an address without end: the run would never finish. (The client
    has a token, so that Ray does try to connect.)"""
    environment = {**os.environ, "RAY_AUTH_TOKEN_PATH": str(ray_token(tmp_path))}
    address = f"127.0.0.1:{_free_port()}"
    errors = ray_run_errors(pano_dir, config_path, tmp_path / "out", address, environment)
    assert len(errors) == 1 and f"no Ray cluster answers at --ray-address {address}" in errors[0]


def test_a_ray_cluster_that_refuses_a_client_without_its_token_is_one_error_line(
    tmp_path, pano_dir, config_path
):
    ray = pytest.importorskip("ray")
    if not hasattr(ray.exceptions, "AuthenticationError"):
        pytest.skip(f"Ray {ray.__version__} has no token authentication")
    environment = {k: v for k, v in os.environ.items() if k != "RAY_AUTH_TOKEN_PATH"}
    environment["HOME"] = str(tmp_path)  # no ~/.ray/auth_token
    environment.pop("RAY_AUTH_MODE", None)  # Ray's default: token authentication
    with socket.socket() as listener:  # something answers, so Ray's own check speaks
        listener.bind(("127.0.0.1", 0))
        listener.listen()
        address = f"127.0.0.1:{listener.getsockname()[1]}"
        errors = ray_run_errors(pano_dir, config_path, tmp_path / "out", address, environment)
    assert len(errors) == 1 and "cannot join the Ray cluster" in errors[0]
    assert "token" in errors[0]


def test_killed_runs_resume_to_the_same_bytes(tmp_path, pano_dir, config_path, reference):
    rng = np.random.default_rng(0)
    command = puffin4m_command(
        "run",
        "--pano-dir",
        pano_dir,
        "--out",
        tmp_path,
        "--config",
        config_path,
        "--workers",
        "2",
    )
    kills = 0
    for delay in rng.uniform(1.0, 6.0, 4):
        process = subprocess.Popen(
            command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
        )
        time.sleep(delay)
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)  # the pool workers die with it
            kills += 1
        process.wait()
    assert kills >= 1
    assert subprocess.run(command, capture_output=True).returncode == 0
    assert_same_tree(tmp_path, reference)


def test_status_reports_done_failed_and_pending(tmp_path, pano_dir, config_path, reference):
    report = pipeline.status(pipeline.context(reference, load_config(config_path)))
    # truncated.jpg passes the header checks at ingest and fails to decode at render
    assert report["ingest"]["failed"] == len(BAD) - 1 and report["render"]["failed"] == 1
    assert report["render"]["state"] == "done"
    assert report["render"]["chunks_pending"] == 0
    shutil.copytree(reference, tmp_path / "partial")
    first_chunk = sorted((tmp_path / "partial" / "render" / "chunks").iterdir())[0]
    shutil.rmtree(first_chunk)
    partial = pipeline.status(pipeline.context(tmp_path / "partial", load_config(config_path)))
    assert partial["render"]["state"] == "pending" and partial["render"]["chunks_pending"] == 1
    text = cli("status", reference, "--config", config_path).stdout
    assert "empty file" in text and "render" in text


def test_retry_failed_redoes_only_chunks_with_failures(tmp_path, pano_dir, config_path, reference):
    shutil.copytree(reference, tmp_path / "out")
    out, config = tmp_path / "out", load_config(config_path)
    failing = [
        p.parent.name
        for p in (out / "render" / "chunks").rglob("status.parquet")
        if "failed" in read_table(p)["status"].to_pylist()
    ]
    assert failing  # truncated.jpg passes the header checks and fails to decode
    ctx = pipeline.context(out, config, inputs=Inputs(pano_dir))
    assert pipeline.run(ctx)["render"]["chunks_run"] == 0
    retried = pipeline.run(
        pipeline.context(out, config, inputs=Inputs(pano_dir), retry_failed=True)
    )
    assert retried["render"]["chunks_run"] == len(failing)
    assert_same_tree(out, reference)


def test_export_without_torch_stops_in_one_line_naming_the_extra(tmp_path, reference):
    no_torch = "import sys; sys.modules['torch'] = None; from puffin4m.cli import main; main()"
    result = subprocess.run(
        [
            sys.executable,
            "-c",
            no_torch,
            "export",
            "--layout",
            "puffin",
            str(reference),
            str(tmp_path / "puffin"),
        ],
        capture_output=True,
        text=True,
    )
    assert result.returncode != 0
    assert result.stderr.strip().splitlines() == [
        "Error: export --layout puffin (Puffin's .pt camera maps) needs torch, which is not "
        "installed: pip install 'puffin4m[puffin]'"
    ]
    assert not (tmp_path / "puffin").exists()


def test_export_puffin_layout(tmp_path, reference):
    result = cli("export", "--layout", "puffin", reference, tmp_path / "puffin")
    assert result.returncode == 0, result.stderr
    summary = json.loads((tmp_path / "puffin" / "summary.json").read_text())
    assert len(summary) == 24
    first = summary[0]
    caption = json.loads((tmp_path / "puffin" / "cap_folder" / first["annotation"]).read_text())
    assert caption["caption"].startswith("The camera parameters (roll, pitch, and field-of-view)")
    assert (tmp_path / "puffin" / "local_folder" / first["image"]).stat().st_size > 0
    camera_file = tmp_path / "puffin" / "cam_folder" / first["camera"]
    import torch

    field = torch.load(camera_file)
    assert camera_file.suffix == ".pt" and field.dtype == torch.float32
    assert field.shape == (3, 64, 96) and np.abs(field[:2].numpy()).max() <= 1.0 + 1e-6
