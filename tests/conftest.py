"""Shared fixtures and helpers: the optional real panoramas in ../shared/panoramas, whole-run
helpers, and the byte comparison of output folders."""

import subprocess
import sys
from pathlib import Path

import pytest

SHARED_PANORAMAS = Path(__file__).resolve().parents[2] / "shared" / "panoramas"


SMALL_RUN_CONFIG = """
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
"""A whole run in seconds: 96x64 crops, 4 per panorama, one hex digit of chunks, every
panorama in training, shards of 5 samples ([shards] last, so a test may add its keys)."""


@pytest.fixture
def shared_panoramas() -> Path:
    """The real panoramas folder; tests using it skip when it is absent."""
    if not SHARED_PANORAMAS.is_dir():
        pytest.skip(f"{SHARED_PANORAMAS} is absent")
    return SHARED_PANORAMAS


def puffin4m_command(*args) -> list[str]:
    """The command line of `python -m puffin4m ARGS` in this interpreter."""
    return [sys.executable, "-m", "puffin4m", *map(str, args)]


def cli(*args, **kwargs) -> subprocess.CompletedProcess:
    """`python -m puffin4m ARGS`, run to the end, its output captured as text."""
    return subprocess.run(puffin4m_command(*args), capture_output=True, text=True, **kwargs)


def run_on_synthetic_panoramas(tmp_path_factory, config_text: str, seeds: tuple[int, int]):
    """OUT of a whole-pipeline run (one local worker) on a 512-wide synthetic room and
    outdoor scene drawn with these seeds, under the given config text."""
    from puffin4m import pipeline
    from puffin4m.engine.config import load_config
    from puffin4m.engine.executor import Executor
    from puffin4m.engine.stage import Inputs
    from puffin4m.imaging import synth
    from puffin4m.imaging.panorama_io import write_image

    panos = tmp_path_factory.mktemp("panoramas")
    write_image(panos / "room.jpg", synth.to_srgb8(synth.room(512, seeds[0])))
    write_image(panos / "outdoor.png", synth.to_srgb8(synth.outdoor(512, seeds[1])))
    config_path = tmp_path_factory.mktemp("config") / "run.toml"
    config_path.write_text(config_text)
    out = tmp_path_factory.mktemp("out")
    config = load_config(config_path)
    ctx = pipeline.context(out, config, executor=Executor("local", 1), inputs=Inputs(panos))
    pipeline.run(ctx)
    return out


def tree_bytes(folder: Path) -> dict[str, bytes]:
    """Every file under a folder, by its relative path."""
    return {
        p.relative_to(folder).as_posix(): p.read_bytes()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def assert_same_tree(actual: Path, expected: Path) -> None:
    """Both folders hold the same files with the same bytes; a failure names the paths that
    are missing, extra or different (not the bytes)."""
    assert_same_files(tree_bytes(actual), tree_bytes(expected))


def assert_same_files(got: dict[str, bytes], want: dict[str, bytes]) -> None:
    """The same paths with the same bytes; a failure names the paths that differ."""
    differences = sorted(
        [f"missing {path}" for path in want.keys() - got.keys()]
        + [f"extra {path}" for path in got.keys() - want.keys()]
        + [f"different {path}" for path in want.keys() & got.keys() if got[path] != want[path]]
    )
    assert not differences, differences
