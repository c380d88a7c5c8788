"""A non-editable install is complete: built as a wheel and installed into a fresh virtual
environment, puffin4m runs a captioning dry run from another directory, with the prompt
templates it carries as package data (not the checkout's)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest
from test_caption import make_views

from puffin4m.engine import tables
from puffin4m.vlm.server import ChatServer

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """A fresh environment with puffin4m installed from a wheel; its dependencies are taken
    from this environment's site-packages (no network)."""
    work = tmp_path_factory.mktemp("install")
    build = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "--no-index",
            "-q",
            "-w",
            str(work / "dist"),
            str(REPO),
        ],
        capture_output=True,
        text=True,
    )
    if build.returncode != 0:
        pytest.fail(f"building the wheel failed:\n{build.stderr[-2000:]}")
    (wheel,) = (work / "dist").glob("puffin4m-*.whl")
    env_dir = work / "env"
    venv.create(env_dir, with_pip=False)
    python = env_dir / "bin" / "python"
    site = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    # the wheel goes into the fresh environment's own site-packages, which comes first on its
    # path; this environment's packages (and its puffin4m, never imported there) follow
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--no-deps",
            "--no-index",
            "-q",
            "--target",
            site,
            str(wheel),
        ],
        check=True,
        capture_output=True,
    )
    dependencies = sysconfig.get_path("purelib")
    (Path(site) / "dependencies.pth").write_text(dependencies + "\n")
    return python


def test_the_wheel_carries_its_prompts_and_captions_from_another_directory(installed, tmp_path):
    out = tmp_path / "out"
    views = make_views(out, 3)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    environment = {
        k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PUFFIN4M_PROMPTS")
    }
    where = subprocess.run(
        [str(installed), "-c", "import puffin4m.text.prompts as p; print(p.DEFAULT_DIR)"],
        cwd=elsewhere,
        env=environment,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    assert not Path(where).is_relative_to(REPO) and (Path(where) / "caption.j2").is_file()
    with ChatServer() as server:
        result = subprocess.run(
            [
                str(installed),
                "-m",
                "puffin4m",
                "caption",
                "--out",
                str(out),
                "--endpoint",
                server.url,
                "--model",
                "m",
            ],
            cwd=elsewhere,
            env=environment,
            capture_output=True,
            text=True,
        )
    assert result.returncode == 0, result.stderr[-2000:]
    stats = json.loads(result.stdout)
    assert {name: facts["ok"] for name, facts in stats["passes"].items()} == {
        "caption": 3,
        "distill": 3,
        "reasoning": 3,
    }
    rows = tables.read_rows(out / "caption" / "captions.parquet")
    assert {row["view_id"] for row in rows} == {view["view_id"] for view in views}
    assert all(row["template_hash"] for row in rows)
