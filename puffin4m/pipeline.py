"""The whole pipeline from Python: the registry's stages run in order, or one by name.

`run` is resumable by construction: each stage skips the work it has finished, so running the
same command again after a crash (or after more panoramas arrive) does only what is missing.
With `--shard I/N` only the per-panorama stages run, on their slice of chunks; the
dataset-level merges and the shards follow in a run without --shard.
"""

from __future__ import annotations

import os

from puffin4m.engine.config import PipelineConfig
from puffin4m.engine.layout import Layout
from puffin4m.engine.stage import Context, format_status, run_stages, stage_status
from puffin4m.stages import STAGES

__all__ = ["Context", "context", "format_status", "run", "run_stage", "status"]


def context(out: str | os.PathLike, config: PipelineConfig | None = None, **fields) -> Context:
    """A run context for OUT (`Context`'s other fields by keyword)."""
    return Context(Layout(out), config or PipelineConfig(), **fields)


def run(ctx: Context) -> dict[str, dict]:
    """Every enabled stage in order; their summaries by stage name."""
    return run_stages(STAGES, ctx)


def status(ctx: Context) -> dict[str, dict]:
    """Per stage: what is done, failed (reasons counted) or pending."""
    return stage_status(STAGES, ctx)


def run_stage(name: str, out: str | os.PathLike, config: PipelineConfig | None = None, **fields):
    """One stage by name, e.g. run_stage("render", out, config, shard=(0, 4))."""
    return STAGES[name].run(context(out, config, **fields))
