"""Stage `caption`: scene captions, distilled captions and spatial reasoning for every rendered
view, from an OpenAI-compatible vision-language endpoint, online or through batch files.

Layout of OUT/caption/:
  cache.jsonl       every settled request, keyed by the hash of its body (vlm.cache): a rerun
                    or a resumed run sends no request whose answer is there
  captions.parquet  one row per view and pass (tables.CAPTIONS): status and reason, text, raw
                    answer, model, template hash, attempts. A run rewrites the rows of its own
                    passes and keeps the other passes' rows.

Passes run in the order caption, distill, reasoning; distill takes the caption pass's text, so
with batch files it needs a second export once the captions are imported. Without an endpoint
or a batch file nothing is asked and nothing is invented: views have no captions, and the
shards stage marks them absent.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc

from puffin4m.engine import tables
from puffin4m.engine.errors import BadArguments
from puffin4m.engine.stage import Context, Stage, table_status
from puffin4m.geometry.terms import load_vocabulary
from puffin4m.text.passes import PASS_ORDER, PASSES, ViewRequests
from puffin4m.vlm import answers
from puffin4m.vlm.requests import Result, Skipped


def _row(pass_name: str, model: str, item: Result | Skipped) -> dict:
    row = {name: None for name in tables.CAPTIONS.names}
    row.update(
        view_id=item.view_id,
        status=item.status,
        reason=item.reason,
        model=model,
        template=PASSES[pass_name].template,
        attempts=0,
    )
    row["pass"] = pass_name
    if isinstance(item, Result):
        row.update(request_key=item.key, template_hash=item.template_hash, attempts=item.attempts)
        if item.record is not None:
            record = item.record
            row.update(
                reason=record["reason"],
                text=record["text"],
                raw_answer=record["raw"],
                served_model=record["served_model"],
                finish_reason=record["finish_reason"],
                via=record["via"],
            )
    return row


def _reason(item: Result | Skipped) -> str:
    """Why an item failed: its own reason, or its cached record's."""
    record = getattr(item, "record", None)
    return item.reason or (record or {}).get("reason") or "no reason recorded"


def _pass_stats(items: list[Result | Skipped]) -> dict:
    statuses = Counter(item.status for item in items)
    reasons = Counter(_reason(item) for item in items if item.status == "failed")
    return {
        "views": len(items),
        **{s: statuses.get(s, 0) for s in ("ok", "failed", "pending")},
        "from_cache": sum(
            isinstance(i, Result) and i.cached and i.record is not None for i in items
        ),
        "failure_reasons": dict(reasons.most_common(5)),
    }


def _write_table(path: Path, rows: list[dict], passes: Sequence[str], view_ids: list[str]) -> None:
    """captions.parquet: this run's rows, plus an earlier table's rows of other passes."""
    table = pa.Table.from_pylist(rows, schema=tables.CAPTIONS)
    if path.exists():
        earlier = tables.read_table(path).cast(tables.CAPTIONS)
        keep = pc.and_(
            pc.invert(pc.is_in(earlier["pass"], pa.array(list(passes)))),
            pc.is_in(earlier["view_id"], pa.array(view_ids)),
        )
        table = pa.concat_tables([earlier.filter(keep), table])
    tables.write_arrow(path, table.sort_by([("view_id", "ascending"), ("pass", "ascending")]))


def caption(ctx: Context) -> dict:
    """Caption every view of OUT/render/labels.parquet (and every cross-view target) with the
    passes of [caption] passes, from the one source of answers the context names. Returns
    statistics per pass."""
    source = ctx.answers
    if (
        source is None
        or sum(s is not None for s in (source.endpoint, source.export_batch, source.import_batch))
        != 1
    ):
        raise BadArguments(
            "give exactly one of an endpoint, a batch file to export, or one to import"
        )
    unknown = sorted(set(ctx.config.caption.passes) - set(PASS_ORDER))
    if unknown:
        raise BadArguments(f"unknown passes {unknown}; passes: {list(PASS_ORDER)}")
    passes = [p for p in PASS_ORDER if p in ctx.config.caption.passes]
    models = source.models
    needed = set(passes) | {PASSES[p].input_pass for p in passes if PASSES[p].input_pass}
    missing = sorted(p for p in needed if not models.get(p))
    if missing:
        raise BadArguments(f"no model named for the passes {missing}")
    labels = ctx.layout.captionable_views()
    requests = ViewRequests(
        ctx.layout.render_dir,
        ctx.config.caption,
        dict(models),
        load_vocabulary(ctx.config.render.vocabulary),
        source.prompts,
    )
    results, stats = answers.answer(
        source,
        requests,
        labels,
        passes,
        ctx.layout.caption_cache,
        ctx.config.caption,
        ctx.retry_failed,
        "caption",
    )
    rows = [_row(p, models[p], item) for p in passes for item in results[p]]
    _write_table(ctx.layout.captions_table, rows, passes, [label["view_id"] for label in labels])
    stats["passes"] = {p: _pass_stats(results[p]) for p in passes}
    return stats


class Caption(Stage):
    """Runs in `run` only when a model is given (an endpoint or a batch file)."""

    name = "caption"
    reads = ("render",)

    def enabled(self, ctx: Context) -> bool:
        return ctx.answers is not None and ctx.answers.given

    def run(self, ctx: Context) -> dict:
        return caption(ctx)

    def status(self, ctx: Context) -> dict:
        return table_status(ctx.layout.captions_table)


STAGE = Caption()
