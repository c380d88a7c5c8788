"""`pip install puffin4m` is enough for the core pipeline: in an environment where only the core
dependencies import (ray, aiohttp, matplotlib, torch and every other installed package fail as
if absent), the demo recipe runs, and each command that needs an extra says which in one
`Error:` line."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from importlib import metadata
from pathlib import Path

import pytest
from packaging.requirements import Requirement

from puffin4m.engine.extras import EXTRAS

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

REPO = Path(__file__).resolve().parents[1]
PROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
DEMO = REPO / "pipelines" / "demo.toml"

# runs the CLI in this process, then lists the top-level modules that running it imported
CORE_RUN = """
import json, sys
before = set(sys.modules)
from puffin4m.cli import main
for argv in json.loads(sys.argv[1]):
    main(argv, standalone_mode=False)
with open(sys.argv[2], "w") as handle:
    json.dump(sorted({name.partition(".")[0] for name in set(sys.modules) - before}), handle)
"""


def _name(distribution: str) -> str:
    return distribution.lower().replace("_", "-")


def _distributions(requirements: list[str], extras: tuple[str, ...] = ()) -> set[str]:
    """The installed distributions these requirements bring, transitively (normalised names)."""
    found: set[str] = set()
    pending = [(Requirement(r), extras) for r in requirements]
    while pending:
        requirement, wanted = pending.pop()
        markers = [{"extra": extra} for extra in wanted or ("",)]
        if requirement.marker and not any(requirement.marker.evaluate(m) for m in markers):
            continue
        name = _name(metadata.distribution(requirement.name).metadata["Name"])
        if name in found:
            continue
        found.add(name)
        pending += [
            (Requirement(r), tuple(requirement.extras))
            for r in metadata.requires(requirement.name) or []
        ]
    return found


def _outside_core() -> list[str]:
    """Top-level modules that only distributions outside the core dependencies provide."""
    core = _distributions(PROJECT["dependencies"]) | {"puffin4m"}
    return sorted(
        module
        for module, owners in metadata.packages_distributions().items()
        if module.isidentifier() and not {_name(d) for d in owners} & core
    )


@pytest.fixture(scope="module")
def core_only(tmp_path_factory) -> dict[str, str]:
    """An environment in which nothing outside the core dependencies imports, as if absent."""
    folder = tmp_path_factory.mktemp("core-only")
    assert set(EXTRAS) <= set(_outside_core())
    (folder / "sitecustomize.py").write_text(
        textwrap.dedent(
            f"""\
            import sys

            ABSENT = set({_outside_core()!r})


            class Absent:
                \"\"\"A finder that finds nothing of ABSENT: those imports fail as if not
                installed (ModuleNotFoundError; importlib.util.find_spec gives None).\"\"\"

                def __init__(self, finder):
                    self.finder = finder

                def find_spec(self, name, path=None, target=None):
                    if name.partition(".")[0] in ABSENT:
                        return None
                    return self.finder.find_spec(name, path, target)

                def __getattr__(self, name):
                    return getattr(self.finder, name)


            sys.meta_path[:] = [Absent(finder) for finder in sys.meta_path]
            """
        )
    )
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(folder), str(REPO)])}


@pytest.fixture(scope="module")
def core_run(tmp_path_factory, core_only) -> tuple[Path, list[str]]:
    """The demo recipe (`make shards`) run with the core dependencies only: (OUT, modules)."""
    work = tmp_path_factory.mktemp("core-run")
    panoramas, out, listing = work / "panoramas", work / "out", work / "modules.json"
    commands = [
        ["synth", "--out", str(panoramas), "--width", "1024"],
        ["run", "--pano-dir", str(panoramas), "--out", str(out), "--config", str(DEMO)],
    ]
    result = subprocess.run(
        [sys.executable, "-c", CORE_RUN, json.dumps(commands), str(listing)],
        env=core_only,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    return out, json.loads(listing.read_text())


def test_the_demo_recipe_runs_with_the_core_dependencies_only(core_run):
    out, imported = core_run
    assert {"cv2", "numpy", "pyarrow", "OpenImageIO", "webdataset"} <= set(imported)
    assert not set(imported) & set(_outside_core())
    assert sorted(p.name for p in (out / "shards").glob("single-*.tar"))
    assert (out / "shards" / "README.md").is_file()


def test_every_optional_module_has_its_extra_and_no_pins():
    extras = PROJECT["optional-dependencies"]
    for module, extra in EXTRAS.items():
        assert module in _distributions(extras[extra]), (module, extra)
        assert module not in _distributions(PROJECT["dependencies"]), module
    assert set(extras["all"][0].partition("[")[2].rstrip("]").split(",")) == {
        "ray",
        "vlm",
        "plots",
        "puffin",
        "s3",
        "gcs",
    }
    everything = PROJECT["dependencies"] + [r for rs in extras.values() for r in rs]
    assert not [r for r in everything if "==" in r]


@pytest.mark.parametrize(
    ("extra", "command"),
    [
        (
            "ray",
            ["run", "--pano-dir", "{out}/../panoramas", "--out", "{tmp}/out", "--executor", "ray"],
        ),
        (
            "vlm",
            ["caption", "--out", "{out}", "--endpoint", "http://127.0.0.1:9/v1", "--model", "m"],
        ),
        ("plots", ["report", "--out", "{out}", "--html", "{tmp}/report.html"]),
        ("puffin", ["export", "--layout", "puffin", "--out", "{out}", "--dest", "{tmp}/puffin"]),
        ("s3", ["run", "--pano-dir", "s3://bucket/panoramas", "--out", "{tmp}/out"]),
        ("gcs", ["run", "--pano-dir", "{out}/../panoramas", "--out", "gs://bucket/out"]),
    ],
)
def test_a_command_needing_a_missing_extra_names_it_in_one_line(
    extra, command, core_run, core_only, tmp_path
):
    out, _ = core_run
    result = subprocess.run(
        [sys.executable, "-m", "puffin4m", *(a.format(out=out, tmp=tmp_path) for a in command)],
        env=core_only,
        capture_output=True,
        text=True,
        timeout=300,
    )
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.returncode == 2, result.stderr[-2000:]
    assert len(lines) == 1 and lines[0].startswith("Error: "), result.stderr[-2000:]
    assert f"pip install 'puffin4m[{extra}]'" in lines[0]
