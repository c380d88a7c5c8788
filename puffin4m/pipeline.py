"""The whole pipeline: every stage in order, and what is done, failed or pending.

`run` is resumable by construction: each stage skips the chunks it has finished, so running the
same command again after a crash (or after more panoramas arrive) does only what is missing.
With `--shard I/N` only the per-panorama stages run, on their slice of chunks; the dataset-level
merges and the shards follow in a run without --shard.
"""

from __future__ import annotations

import json
import re
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from puffin4m.engine import chunks, tables
from puffin4m.engine.config import PipelineConfig
from puffin4m.engine.executor import Executor
from puffin4m.stages import (
    aesthetic,
    align,
    caption,
    ingest,
    perspective_field,
    render,
    shards,
    split,
)


@dataclass(frozen=True)
class ModelEndpoint:
    """Where the vision-language model answers: an OpenAI-compatible base URL, the model of
    each caption pass, and the API key (if any)."""

    url: str
    models: dict
    api_key: str | None = None


def run(
    pano_dir: str | Path,
    out: str | Path,
    config: PipelineConfig,
    executor: Executor = Executor(),
    shard: tuple[int, int] | None = None,
    retry_failed: bool = False,
    model: ModelEndpoint | None = None,
) -> dict:
    """Ingest, split, render, perspective-field (when stored), then without --shard the merges,
    the captions (with a model endpoint), the aesthetic scores (by the model's caption pass
    model with an endpoint, else by the offline scorer) and the shards."""
    summary = {"ingest": ingest.run(pano_dir, out, config, executor)}
    if shard is None:
        summary["split"] = split.run(out, config, executor)
    summary["align"] = align.run(out, config, executor, shard)
    summary["render"] = render.run(out, config, executor, shard, retry_failed)
    if config.perspective_field.store:
        summary["perspective_field"] = perspective_field.run(
            out, config, executor, shard, config.perspective_field.dtype
        )
    if shard is None and model is not None:
        summary["caption"] = caption.run(
            out,
            config,
            model.models,
            endpoint=model.url,
            api_key=model.api_key,
            retry_failed=retry_failed,
        )
    if shard is None:
        summary["aesthetic"] = (
            aesthetic.run(
                out,
                config,
                executor,
                endpoint=model.url,
                model=aesthetic.scoring_model(model.models),
                api_key=model.api_key,
                retry_failed=retry_failed,
            )
            if model is not None
            else aesthetic.run(out, config, executor)
        )
        summary["shards"] = shards.run(out, config, executor)
    return summary


def reason_kind(reason: str, path: str) -> str:
    """A failure reason without the file name, so equal problems count together."""
    return re.sub(r"^" + re.escape(path) + r":\s*", "", reason or "unknown")


def status(out: str | Path, config: PipelineConfig) -> dict:
    """Per stage: chunks done and pending, panoramas failed with their reasons counted."""
    report = {}
    if not ingest.table_path(out).exists():
        return {"ingest": {"state": "pending"}}
    rejected = ingest.failures(out)
    report["ingest"] = {
        "state": "done",
        "ok": len(ingest.panoramas(out)),
        "failed": len(rejected),
        "reasons": Counter(reason_kind(r, i.path) for i, r in rejected),
    }
    planned = render.plan(out, config)
    report["render"] = _chunk_report(render.chunks_dir(out), planned)
    if config.perspective_field.store:
        report["perspective_field"] = _chunk_report(perspective_field.chunks_dir(out), planned)
    for stage, path in (
        ("align", align.table_path(out)),
        ("caption", caption.table_path(out)),
        ("aesthetic", aesthetic.labels_path(out)),
    ):
        report[stage] = _table_report(path)
    plans = sorted(shards.stage_dir(out).glob("*.wids.json"))
    report["shards"] = (
        {
            "state": "done",
            **{
                p.name.split(".")[0]: sum(
                    s["nsamples"] for s in json.loads(p.read_text())["shardlist"]
                )
                for p in plans
            },
        }
        if plans
        else {"state": "pending"}
    )
    return report


def _table_report(path: Path) -> dict:
    """Rows by status, and the reasons of the failed ones, of a stage's status-carrying table."""
    rows = tables.read_rows(path)
    if not rows:
        return {"state": "not run"}
    counts = Counter(row["status"] for row in rows)
    reasons = Counter(row["reason"] for row in rows if row["status"] == "failed")
    return {"state": "pending" if counts.get("pending") else "done", **counts, "reasons": reasons}


def _chunk_report(folder: Path, planned: list[chunks.Chunk]) -> dict:
    done = [c for c in planned if (folder / c.chunk_id / chunks.MANIFEST).is_file()]
    report = {
        "state": "done" if len(done) == len(planned) else "pending",
        "chunks_done": len(done),
        "chunks_pending": len(planned) - len(done),
    }
    statuses = [folder / c.chunk_id / "status.parquet" for c in done]
    statuses = [p for p in statuses if p.is_file()]
    if statuses:
        rows = tables.concat_tables(statuses, tables.RENDER_STATUS, ["path"]).to_pylist()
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


def format_status(report: dict) -> str:
    """A readable block per stage."""
    lines = []
    for stage, facts in report.items():
        counts = ", ".join(f"{k} {v}" for k, v in facts.items() if k not in ("state", "reasons"))
        lines.append(f"{stage:18s} {facts['state']:8s} {counts}")
        for reason, count in sorted(facts.get("reasons", {}).items(), key=lambda kv: -kv[1]):
            lines.append(f"{'':18s}   {count:6d} x {reason}")
    return "\n".join(lines)
