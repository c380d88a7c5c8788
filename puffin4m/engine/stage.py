"""The one interface every stage implements, the context a run hands it, and the runner.

A stage reads earlier stages' published results through `Context.layout`, takes its options
from `Context.config` (its own config section), and writes its own folder under OUT. The
registry of stages (`puffin4m.stages.STAGES`, in pipeline order) is what `run`, `status`, the
CLI and the report read; a stage is one module and one entry there.
"""

from __future__ import annotations

import re
from abc import ABC, abstractmethod
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from puffin4m.engine import chunks, tables
from puffin4m.engine.config import PipelineConfig
from puffin4m.engine.executor import Executor
from puffin4m.engine.layout import Layout
from puffin4m.engine.mirror import publish


@dataclass(frozen=True)
class Inputs:
    """Where the panoramas come from, and what the ingest stage records about them."""

    pano_dir: str | Path | None = None  # a folder, or a URL on an object store
    source: str | None = None
    license: str | None = None
    meta: Path | None = None


@dataclass(frozen=True)
class AnswerSource:
    """Where a model stage's answers come from: exactly one of an OpenAI-compatible endpoint,
    a batch file to export requests to, or one to import results from; the model of each pass
    and the prompt folder (None: the templates shipped with the package)."""

    models: Mapping[str, str] = field(default_factory=dict)
    endpoint: str | None = None
    api_key: str | None = field(default=None, repr=False)
    export_batch: Path | None = None
    import_batch: Path | None = None
    prompts: Path | None = None

    @property
    def given(self) -> bool:
        return any(s is not None for s in (self.endpoint, self.export_batch, self.import_batch))


@dataclass(frozen=True)
class Context:
    """Everything a stage run may read: OUT, the config, where work runs, which slice of the
    chunks (`--shard I/N`), whether failed work is redone, the inputs, the answer source."""

    layout: Layout
    config: PipelineConfig = field(default_factory=PipelineConfig)
    executor: Executor = field(default_factory=Executor)
    shard: tuple[int, int] | None = None
    retry_failed: bool = False
    inputs: Inputs = field(default_factory=Inputs)
    answers: AnswerSource | None = None

    @property
    def out(self) -> Path:
        return self.layout.root


class Stage(ABC):
    """A pipeline stage.

    name: its folder under OUT and its command name.
    reads: the stages whose results it reads.
    chunked: it works chunk by chunk, so `--shard I/N` jobs run it on their slice; the others
      run once over the whole dataset, in the run without `--shard`.
    in_shard_jobs: `--shard` jobs run it too (the chunked stages, and ingest, whose table
      every job plans its chunks from).
    """

    name: str
    reads: tuple[str, ...] = ()
    chunked: bool = False

    @property
    def in_shard_jobs(self) -> bool:
        return self.chunked

    def enabled(self, ctx: Context) -> bool:
        """Whether `run` includes this stage (an optional stage may be switched off)."""
        return True

    @abstractmethod
    def run(self, ctx: Context) -> dict:
        """Do what is not done yet; a summary of what was done."""

    @abstractmethod
    def status(self, ctx: Context) -> dict:
        """{"state": done | pending | not run, counts..., "reasons": Counter} from what is
        on disk."""


def run_stages(stages: Mapping[str, Stage], ctx: Context) -> dict[str, dict]:
    """Every enabled stage in order; with `--shard` only those of shard jobs, the
    dataset-level stages following in a run without `--shard`. Each stage's folder is
    published when it is done, when OUT is on a store."""
    summary = {}
    for name, stage in stages.items():
        if stage.enabled(ctx) and (ctx.shard is None or stage.in_shard_jobs):
            summary[name] = stage.run(ctx)
            publish(ctx.out, name)
    return summary


def stage_status(stages: Mapping[str, Stage], ctx: Context) -> dict[str, dict]:
    """Per stage, in order: what is done, failed (reasons counted) or pending."""
    if not ctx.layout.panoramas_table.exists():
        return {"ingest": {"state": "pending"}}
    return {name: stage.status(ctx) for name, stage in stages.items()}


def table_status(path: Path) -> dict:
    """Rows by status, and the reasons of the failed ones, of a status-carrying table."""
    rows = tables.read_rows(path)
    if not rows:
        return {"state": "not run"}
    counts = Counter(row["status"] for row in rows)
    reasons = Counter(row["reason"] for row in rows if row["status"] == "failed")
    return {"state": "pending" if counts.get("pending") else "done", **counts, "reasons": reasons}


def chunk_status(
    folder: Path, planned: list[chunks.Chunk], status_table: str | None = None
) -> dict:
    """Chunks done (their manifests match the plan) and pending; with a per-chunk status table,
    panoramas by status and the reasons of those not ok, a chunk whose worker died counting
    each of its panoramas as failed with that reason."""
    done = [c for c in planned if chunks.is_done(folder, c)]
    report: dict[str, Any] = {
        "state": "done" if len(done) == len(planned) else "pending",
        "chunks_done": len(done),
        "chunks_pending": len(planned) - len(done),
    }
    if not status_table:
        return report
    rows: list[dict] = []
    for chunk in done:
        failed = chunks.failure(folder, chunk)
        if failed:
            rows += [{"status": "failed", "reason": failed, "path": ""} for _ in chunk.pano_ids]
        else:
            rows += tables.read_rows(folder / chunk.chunk_id / status_table)
    if rows:
        counts = Counter(r["status"] for r in rows)
        report.update(
            ok=counts.pop("ok", 0),
            failed=counts.pop("failed", 0),
            **counts,
            reasons=Counter(
                reason_kind(r["reason"], r["path"]) for r in rows if r["status"] != "ok"
            ),
        )
    return report


def reason_kind(reason: str | None, path: str) -> str:
    """A failure reason without the file name, so equal problems count together."""
    return re.sub(r"^" + re.escape(path) + r":\s*", "", reason or "unknown")


def format_status(report: dict) -> str:
    """A readable block per stage."""
    lines = []
    for stage, facts in report.items():
        counts = ", ".join(f"{k} {v}" for k, v in facts.items() if k not in ("state", "reasons"))
        lines.append(f"{stage:18s} {facts['state']:8s} {counts}")
        for reason, count in sorted(facts.get("reasons", {}).items(), key=lambda kv: -kv[1]):
            lines.append(f"{'':18s}   {count:6d} x {reason}")
    return "\n".join(lines)
