"""The whole pipeline from Python: the registry's stages run in order, or one by name.

`run` is resumable by construction: each stage skips the work it has finished, so running the
same command again after a crash (or after more panoramas arrive) does only what is missing.
With `--shard I/N` only the per-panorama stages run, on their slice of chunks; the
dataset-level merges and the shards follow in a run without --shard.

Whatever writes OUT holds its lock (`engine.lease.OutputLock`): a run alone, `--shard` jobs
together (they claim their chunks), so a second writer is refused with the holder's name. A new
holder first removes the temporaries that killed writers left in OUT's stage folders.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

from puffin4m.engine.atomic import remove_temporaries
from puffin4m.engine.config import PipelineConfig
from puffin4m.engine.errors import BadArguments
from puffin4m.engine.layout import Layout
from puffin4m.engine.lease import OutputLock
from puffin4m.engine.mirror import mirrored, publish
from puffin4m.engine.stage import Context, format_status, run_stages, stage_status
from puffin4m.stages import STAGES

__all__ = ["Context", "context", "format_status", "run", "run_one", "run_stage", "status"]


def context(out: str | os.PathLike, config: PipelineConfig | None = None, **fields) -> Context:
    """A run context for OUT (`Context`'s other fields by keyword)."""
    return Context(Layout(out), config or PipelineConfig(), **fields)


# OUT/<stage>/<folder>: chunk folders and the shards' groups are listed, not entered
_TEMPORARY_DEPTH = 2


@contextmanager
def _writing(ctx: Context) -> Iterator[None]:
    if ctx.shard is not None and mirrored(ctx.out) is not None:
        raise BadArguments(
            "--shard jobs need an OUT on a file system they share; on an object store, "
            "run without --shard (with --executor ray for many machines)"
        )
    with OutputLock(ctx.out, shared=ctx.shard is not None):
        remove_temporaries(ctx.out, depth=_TEMPORARY_DEPTH)
        yield


def run(ctx: Context) -> dict[str, dict]:
    """Every enabled stage in order; their summaries by stage name."""
    with _writing(ctx):
        return run_stages(STAGES, ctx)


def run_one(name: str, ctx: Context) -> dict:
    """One stage by name, holding OUT's lock."""
    with _writing(ctx):
        summary = STAGES[name].run(ctx)
        publish(ctx.out, name)
        return summary


def status(ctx: Context) -> dict[str, dict]:
    """Per stage: what is done, failed (reasons counted) or pending."""
    return stage_status(STAGES, ctx)


def run_stage(name: str, out: str | os.PathLike, config: PipelineConfig | None = None, **fields):
    """One stage by name, e.g. run_stage("render", out, config, shard=(0, 4))."""
    return run_one(name, context(out, config, **fields))
