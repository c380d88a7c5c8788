"""Panoramas and OUT on an object store: a real S3 API on loopback (moto's server) read and
written through fsspec gives the shards a local run gives, a killed run resumes to the same
bytes (also from a fresh staging folder), and one writer holds an OUT on the store."""

import io
import json
import logging
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import test_pipeline
from conftest import assert_same_files, cli, puffin4m_command
from test_pipeline import _free_port

from puffin4m.engine.chunks import MANIFEST
from puffin4m.engine.lease import STATE_DIR, StoreLease
from puffin4m.engine.storage import Store

config_path = test_pipeline.config_path  # the fixtures shared with the local runs' tests
pano_dir = test_pipeline.pano_dir
reference = test_pipeline.reference
ray_cluster = test_pipeline.ray_cluster

BUCKET = "puffin"
PRIVATE = (
    f"{STATE_DIR}/published",
    f"{STATE_DIR}/lease",
    f"{STATE_DIR}/lock",
    f"{STATE_DIR}/store.json",
    f"{STATE_DIR}/leases",
)
"""State of one staging folder or one store: not part of the output."""
SIGNATURE_COLUMNS = ("mtime_ns", "inode", "ctime_ns")
"""Ingest's cheap check: file system facts, different on disk and on a store."""


@pytest.fixture(scope="module")
def s3(tmp_path_factory):
    """A moto S3 server on a free loopback port with one bucket; the environment (credentials
    and endpoint, as for any S3 client) is set here and passed to every command run."""
    moto_server = pytest.importorskip("moto.server", reason="moto[server] is not installed")
    pytest.importorskip("s3fs", reason="s3fs (the [s3] extra) is not installed")
    logging.getLogger("werkzeug").setLevel(logging.WARNING)  # one line per request otherwise
    port = _free_port()
    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    try:
        server.start()
    except Exception as error:  # any failure to start is a reason to skip
        pytest.skip(f"the moto S3 server could not start on 127.0.0.1:{port}: {error}")
    environment = {
        "AWS_ACCESS_KEY_ID": "testing",
        "AWS_SECRET_ACCESS_KEY": "testing",
        "AWS_DEFAULT_REGION": "us-east-1",
        "AWS_ENDPOINT_URL": f"http://127.0.0.1:{port}",
    }
    with pytest.MonkeyPatch.context() as patch:
        for name, value in environment.items():
            patch.setenv(name, value)
        store = Store(f"s3://{BUCKET}")
        store.fs.mkdir(BUCKET)
        yield {**os.environ}
    server.stop()


def s3_cli(s3, *args, **kwargs):
    return cli(*args, env=s3, **kwargs)


def store_tree(url: str) -> dict[str, bytes]:
    """Every key under a URL and its bytes, without the store's own state."""
    store = Store(url)
    return {key: store.read(key) for key in sorted(store.files()) if not key.startswith(PRIVATE)}


def local_tree(folder: Path) -> dict[str, bytes]:
    return {
        p.relative_to(folder).as_posix(): p.read_bytes()
        for p in sorted(folder.rglob("*"))
        if p.is_file() and not p.relative_to(folder).as_posix().startswith(PRIVATE)
    }


@pytest.fixture(scope="module")
def s3_panoramas(s3, pano_dir):
    """The panoramas of the local reference run, uploaded to s3://puffin/panos."""
    store = Store(f"s3://{BUCKET}")
    files = [path for path in sorted(pano_dir.rglob("*")) if path.is_file()]
    store.upload_all({f"panos/{p.relative_to(pano_dir).as_posix()}": p for p in files})
    return f"s3://{BUCKET}/panos"


@pytest.fixture(scope="module")
def s3_run(s3, s3_panoramas, config_path, tmp_path_factory):
    """One uninterrupted run from s3:// to s3://: (OUT URL, its tree, its staging folder)."""
    out, staging = f"s3://{BUCKET}/out", tmp_path_factory.mktemp("staging")
    started = time.monotonic()
    result = s3_cli(
        s3,
        "run",
        "--pano-dir",
        s3_panoramas,
        "--out",
        out,
        "--work-dir",
        staging,
        "--config",
        config_path,
        "--workers",
        "2",
        timeout=900,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    print(f"run s3 -> s3: {time.monotonic() - started:.1f} s")
    return out, store_tree(out), staging


def _rows(data: bytes, local: str, url: str) -> list[dict]:
    """A table's rows with the input location written as the URL and ingest's file system
    signature left out: what must be equal between a local run and a run on the store."""

    def rewrite(value):
        if isinstance(value, str):
            return value.replace(local, url)
        if isinstance(value, list):
            return [rewrite(v) for v in value]
        if isinstance(value, dict):
            return {k: rewrite(v) for k, v in value.items()}
        return value

    table = pq.read_table(io.BytesIO(data))
    table = table.drop_columns([c for c in SIGNATURE_COLUMNS if c in table.column_names])
    return [rewrite(row) for row in table.to_pylist()]


def _undigested(data: bytes):
    """A manifest, plan or completion record with its digests of the input rows left out."""
    record = json.loads(data)
    for name in ("inputs", "digest"):
        record.pop(name, None)
    if "plans" in record:
        record["plans"] = sorted(record["plans"])
    return record


def test_a_run_from_s3_to_s3_gives_the_shards_of_a_local_run(s3_run, reference, pano_dir):
    _, tree, staging = s3_run
    local = local_tree(reference)
    assert sorted(tree) == sorted(local)
    for key in sorted(tree):
        if key.endswith(".parquet"):  # tables name each panorama by its location
            url = f"s3://{BUCKET}/panos"
            assert _rows(tree[key], url, url) == _rows(local[key], str(pano_dir), url), key
        elif key.endswith(("manifest.json", ".plan.json", "shards.done.json")):
            # digests of the inputs: of the rows above, hashed
            assert _undigested(tree[key]) == _undigested(local[key]), key
        else:  # crops, shards, indexes, statistics, the card, the shards' completion record
            assert tree[key] == local[key], key
    assert any(key.startswith("shards/single-") and key.endswith(".tar") for key in tree)
    assert_same_files(local_tree(staging), tree)  # the staging folder holds what was published


def _published(out: str, stage: str) -> int:
    """How many of a stage's chunks are complete on the store."""
    return sum(key.endswith(MANIFEST) for key in Store(out).files(f"{stage}/chunks"))


def test_a_killed_run_on_s3_resumes_to_the_same_bytes(
    s3, s3_run, s3_panoramas, config_path, tmp_path
):
    _, expected, _ = s3_run
    out = f"s3://{BUCKET}/killed"
    rng = np.random.default_rng(1)

    def command(staging: Path) -> list[str]:
        return puffin4m_command(
            "run", "--pano-dir", s3_panoramas, "--out", out, "--work-dir", staging,
            "--config", config_path, "--workers", "2",
        )  # fmt: skip

    # killed while publishing align's chunks, render's, the shards (from a fresh staging
    # folder, as on another machine) and then at a random moment
    moments = [
        lambda: _published(out, "align") > 0,
        lambda: _published(out, "render") > 0,
        lambda: any(key.startswith("shards/") for key in Store(out).files("shards")),
        lambda: False,
    ]
    kills, seen = 0, []
    for attempt, moment in enumerate(moments):
        staging = tmp_path / ("fresh" if attempt == 2 else "staging")
        process = subprocess.Popen(
            command(staging),
            env=s3,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
        deadline = time.monotonic() + rng.uniform(2.0, 6.0) + (60 if attempt < 3 else 0)
        while process.poll() is None and not moment() and time.monotonic() < deadline:
            time.sleep(0.1)
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            kills += 1
        process.wait()
        seen.append((_published(out, "align"), _published(out, "render")))
    print(f"complete align and render chunks on the store after each kill: {seen}")
    assert kills >= 3
    result = subprocess.run(command(tmp_path / "last"), env=s3, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-3000:]
    assert_same_files(store_tree(out), expected)


def test_a_second_writer_of_an_s3_out_is_refused_in_one_line(s3, s3_panoramas, tmp_path):
    out = f"s3://{BUCKET}/busy"
    with StoreLease(Store(out), command="puffin4m run (the holder)"):
        result = s3_cli(s3, "run", "--pano-dir", s3_panoramas, "--out", out, "--work-dir", tmp_path)
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.returncode == 2, result.stderr[-2000:]
    assert len(lines) == 1 and lines[0].startswith("Error: "), result.stderr[-2000:]
    assert f"pid {os.getpid()}" in lines[0] and "the holder" in lines[0]
    assert Store(out).read("ingest/panoramas.parquet") is None


def test_a_stale_lease_on_s3_is_taken_over(s3, s3_panoramas, tmp_path):
    out = f"s3://{BUCKET}/stale"
    stale = {
        "host": "elsewhere", "pid": 1, "started": "2026-01-01T00:00:00Z", "mode": "exclusive",
        "command": "puffin4m run", "token": "elsewhere_1_0", "expires": time.time() - 1,
    }  # fmt: skip
    Store(out).write(StoreLease.KEY, json.dumps(stale).encode())
    result = s3_cli(s3, "ingest", "--pano-dir", s3_panoramas, "--out", out, "--work-dir", tmp_path)
    assert result.returncode == 0, result.stderr[-2000:]
    assert Store(out).read("ingest/panoramas.parquet") is not None
    assert Store(out).read(StoreLease.KEY) is None  # released at the end


def test_an_existing_ray_cluster_on_s3_gives_the_same_bytes(
    s3, s3_run, s3_panoramas, config_path, tmp_path, ray_cluster
):
    _, expected, _ = s3_run
    address, environment, temp = ray_cluster  # started with the store's environment
    out = f"s3://{BUCKET}/ray"
    result = cli(
        "run", "--pano-dir", s3_panoramas, "--out", out, "--work-dir", tmp_path,
        "--config", config_path, "--executor", "ray", "--ray-address", address,
        env=environment, timeout=900,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    assert_same_files(store_tree(out), expected)
    assert list(temp.glob("session_*/logs/worker-*.out"))  # the chunks ran in the cluster


def test_an_export_to_s3_is_the_local_export(s3, s3_run, reference, config_path, tmp_path):
    out, _, _ = s3_run
    dest = f"s3://{BUCKET}/exported"
    local = tmp_path / "exported"
    for source, target in ((out, dest), (reference, local)):
        result = s3_cli(
            s3, "export", "--layout", "webdataset", "--out", source, "--dest", target,
            "--config", config_path, "--work-dir", tmp_path / "staging",
        )  # fmt: skip
        assert result.returncode == 0, result.stderr[-3000:]
    exported, expected = store_tree(dest), local_tree(local)
    assert sorted(exported) == sorted(expected)
    tars = [key for key in expected if key.endswith(".tar")]
    assert tars and all(exported[key] == expected[key] for key in tars)
    assert Store(dest).read(f"{STATE_DIR}/published.json") is not None  # its record, last


def test_a_report_and_a_preview_of_an_s3_out_are_written_to_s3(s3, s3_run, config_path, tmp_path):
    out, _, _ = s3_run
    page, sheet = f"s3://{BUCKET}/pages/report.html", f"s3://{BUCKET}/pages/sheet.jpg"
    for command in (["report", "--html", page], ["preview", "--sheet", sheet, "--n", "4"]):
        result = s3_cli(
            s3, *command, "--out", out, "--config", config_path, "--work-dir", tmp_path / "staging",
            timeout=600,
        )  # fmt: skip
        assert result.returncode == 0, result.stderr[-3000:]
    pages = store_tree(f"s3://{BUCKET}/pages")
    assert pages["report.html"].lstrip().lower().startswith(b"<!doctype html")
    assert pages["sheet.jpg"][:3] == b"\xff\xd8\xff"  # a JPEG
    assert "sheet-cross_view.jpg" in pages  # the sheets beside it
