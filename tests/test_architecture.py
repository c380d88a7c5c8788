"""The layers of the package hold: every module imports only its own layer and those below,
no stage imports another stage, and every subpackage says what its role is."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "puffin4m"

# lowest first; a module may import its own layer and any layer before it
LAYERS = (
    "engine",
    "geometry",
    "imaging",
    "vlm",
    "text",
    "outputs",
    "stages",
    "pipeline",
    "benchmarks",
    "inspect",
    "cli",
)


def layer_of(module: str) -> int | None:
    parts = module.split(".")
    if parts[0] != "puffin4m" or len(parts) < 2:
        return None
    return LAYERS.index(parts[1]) if parts[1] in LAYERS else None


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported(path: Path) -> set[str]:
    """Every puffin4m module a file imports, at the top or inside functions."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
        elif isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
    return {name for name in names if name.startswith("puffin4m.")}


MODULES = sorted(p for p in PACKAGE.rglob("*.py") if layer_of(module_name(p)) is not None)


@pytest.mark.parametrize("path", MODULES, ids=lambda p: module_name(p))
def test_modules_import_only_their_layer_and_below(path):
    own = layer_of(module_name(path))
    upward = sorted(name for name in imported(path) if (layer_of(name) or 0) > own)
    assert not upward, f"{module_name(path)} imports higher layers: {upward}"


def test_no_stage_imports_another_stage():
    stages = PACKAGE / "stages"
    for path in sorted(stages.glob("*.py")):
        if path.name == "__init__.py":
            continue
        others = {
            name
            for name in imported(path)
            if name.startswith("puffin4m.stages") and name != module_name(path)
        }
        assert not others, f"{path.name} imports {sorted(others)}"


def test_every_stage_is_in_the_registry_once_with_its_module_name():
    from puffin4m.stages import STAGES

    modules = sorted(p.stem for p in (PACKAGE / "stages").glob("*.py") if p.stem != "__init__")
    assert sorted(STAGES) == modules
    for name, stage in STAGES.items():
        assert stage.name == name
        assert set(stage.reads) <= set(STAGES), f"{name} reads unknown stages"
        assert list(STAGES).index(name) > max(
            (list(STAGES).index(r) for r in stage.reads), default=-1
        ), f"{name} runs before a stage it reads"


@pytest.mark.parametrize("name", [layer for layer in LAYERS if layer != "pipeline"])
def test_every_subpackage_states_its_role(name):
    module = importlib.import_module(f"puffin4m.{name}")
    assert module.__doc__ and len(module.__doc__.split()) >= 8


def test_a_new_stage_is_one_class_and_one_registry_entry(tmp_path):
    """The worked example of docs/architecture.md: a stage that counts the rendered views per
    panorama, run and reported by the engine with no other change."""
    import json

    from puffin4m.engine.config import PipelineConfig, RenderConfig, RunConfig
    from puffin4m.engine.layout import Layout
    from puffin4m.engine.stage import Context, Inputs, Stage, run_stages, stage_status
    from puffin4m.imaging import synth
    from puffin4m.imaging.panorama_io import write_image
    from puffin4m.stages import STAGES

    class ViewCounts(Stage):
        name = "view_counts"
        reads = ("render",)

        def run(self, ctx: Context) -> dict:
            counts: dict[str, int] = {}
            for row in ctx.layout.render_rows("labels"):
                counts[row["pano_id"]] = counts.get(row["pano_id"], 0) + 1
            folder = ctx.layout.stage_dir(self.name)
            folder.mkdir(parents=True, exist_ok=True)
            (folder / "counts.json").write_text(json.dumps(counts, sort_keys=True))
            return {"panoramas": len(counts)}

        def status(self, ctx: Context) -> dict:
            done = (ctx.layout.stage_dir(self.name) / "counts.json").is_file()
            return {"state": "done" if done else "pending"}

    registry = {name: STAGES[name] for name in ("ingest", "split", "align", "render")}
    registry["view_counts"] = ViewCounts()
    panoramas = tmp_path / "panoramas"
    write_image(panoramas / "room.jpg", synth.to_srgb8(synth.room(256, 0)))
    config = PipelineConfig(
        render=RenderConfig(width=32, height=32, cross_view_targets=0, photography_groups=0),
        pipeline=RunConfig(chunk_digits=1),
    )
    ctx = Context(Layout(tmp_path / "out"), config, inputs=Inputs(panoramas))
    assert stage_status(registry, ctx) == {"ingest": {"state": "pending"}}
    summary = run_stages(registry, ctx)
    assert summary["view_counts"] == {"panoramas": 1}
    assert stage_status(registry, ctx)["view_counts"] == {"state": "done"}
    counts = json.loads((tmp_path / "out" / "view_counts" / "counts.json").read_text())
    assert list(counts.values()) == [summary["render"]["views"]]
