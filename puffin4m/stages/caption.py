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

import asyncio
from collections import Counter
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
from tqdm import tqdm

from puffin4m.engine import tables
from puffin4m.engine.config import CaptionConfig, PipelineConfig
from puffin4m.geometry.terms import Vocabulary, load_vocabulary
from puffin4m.stages import render
from puffin4m.text.passes import (
    PASS_ORDER,
    PASSES,
    Request,
    Result,
    Skipped,
    build_request,
    result_of,
)
from puffin4m.vlm import batch
from puffin4m.vlm.cache import ResponseCache, settled_record
from puffin4m.vlm.client import ChatClient, RetryPolicy
from puffin4m.vlm.online import Answerer

STAGE = "caption"


def stage_dir(out: str | Path) -> Path:
    return Path(out) / STAGE


def table_path(out: str | Path) -> Path:
    return stage_dir(out) / "captions.parquet"


def cache_path(out: str | Path) -> Path:
    return stage_dir(out) / "cache.jsonl"


def load_captions(out: str | Path) -> dict[str, dict[str, str]]:
    """view id -> {pass: text} of the answers that are ok; {} when the stage has not run."""
    if not table_path(out).exists():
        return {}
    table = tables.read_table(table_path(out)).filter(pc.field("status") == "ok")
    captions: dict[str, dict[str, str]] = {}
    for row in table.select(["view_id", "pass", "text"]).to_pylist():
        captions.setdefault(row["view_id"], {})[row["pass"]] = row["text"]
    return captions


@dataclass(frozen=True)
class ViewRequests:
    """Builds the request of any pass for any view of one output folder."""

    render_folder: Path
    settings: CaptionConfig
    models: Mapping[str, str]
    vocabulary: Vocabulary
    prompts: Path | None

    def build(self, pass_name: str, label: dict, input_text: str | None = None) -> Request:
        return build_request(
            PASSES[pass_name],
            label,
            self.render_folder / label["file"],
            self.models[pass_name],
            self.settings.params(pass_name),
            self.vocabulary,
            input_text,
            self.prompts,
        )

    def item(self, pass_name: str, label: dict, given: dict | None = None) -> Request | Skipped:
        """The request of one pass for one view, or Skipped: the crop is unreadable, or the
        pass's input (`given`: the input pass's record, or its status and reason) is not ok."""
        input_pass = PASSES[pass_name].input_pass
        if input_pass is not None and (given is None or given["status"] != "ok"):
            return Skipped(
                label["view_id"],
                pass_name,
                given["status"] if given else "pending",
                f"needs the {input_pass} pass: " + (given["reason"] if given else "no answer yet"),
            )
        try:
            return self.build(pass_name, label, given["text"] if input_pass else None)
        except OSError as error:
            return Skipped(label["view_id"], pass_name, "failed", f"cannot read the crop: {error}")

    def input_of(self, pass_name: str, label: dict, cache: ResponseCache) -> dict | None:
        """The cache record of a pass's input for one view (None: not answered)."""
        item = self.item(PASSES[pass_name].input_pass, label)
        return _as_input(item) if isinstance(item, Skipped) else cache.get(item.key)

    def items(
        self, pass_name: str, labels: Sequence[dict], cache: ResponseCache
    ) -> Iterator[Request | Skipped]:
        """The item of every view, built lazily, inputs taken from the cache."""
        for label in labels:
            given = self.input_of(pass_name, label, cache) if PASSES[pass_name].input_pass else None
            yield self.item(pass_name, label, given)


def _as_input(result: Result | Skipped) -> dict:
    """What a later pass needs to know of an earlier one's result: its record, or its status
    and reason."""
    if isinstance(result, Result) and result.record is not None:
        return result.record
    return {"status": result.status, "reason": result.reason}


def _settled(cache: ResponseCache, request: Request, retry_failed: bool) -> dict | None:
    """The cache record that answers a request for this run (a failed one only without
    --retry-failed)."""
    record = cache.get(request.key)
    if record is None or (record["status"] == "failed" and retry_failed):
        return None
    return record


async def answer_online(
    requests: ViewRequests,
    labels: list[dict],
    passes: Sequence[str],
    cache: ResponseCache,
    client: ChatClient,
    retry_failed: bool,
) -> dict[str, list]:
    """Every pass of every view, a view's passes concurrently where they are independent
    (distill waits for its caption), twice as many views in flight as request slots."""
    results: dict[str, list] = {name: [] for name in passes}
    answerer = Answerer(client, cache, retry_failed)

    async def view(label: dict) -> None:
        started: dict[str, asyncio.Task] = {}

        async def one(pass_name: str) -> Result | Skipped:
            input_pass = PASSES[pass_name].input_pass
            given = None
            if input_pass in started:
                given = _as_input(await started[input_pass])
            elif input_pass is not None:
                given = requests.input_of(pass_name, label, cache)
            item = requests.item(pass_name, label, given)
            return item if isinstance(item, Skipped) else await answerer.answer(item)

        for pass_name in passes:  # in PASS_ORDER: an input pass starts first
            started[pass_name] = asyncio.ensure_future(one(pass_name))
        for pass_name in passes:
            results[pass_name].append(await started[pass_name])

    stream = iter(labels)
    async with client:
        with tqdm(
            total=len(labels), desc="caption", unit="view", dynamic_ncols=True, leave=False
        ) as bar:

            async def worker() -> None:
                for label in stream:  # one event loop: each next() runs alone
                    await view(label)
                    bar.update()

            workers = [asyncio.ensure_future(worker()) for _ in range(2 * client.concurrency)]
            try:
                await asyncio.gather(*workers)
            finally:
                for task in workers:
                    task.cancel()
    return results


def export_requests(
    path: Path,
    requests: ViewRequests,
    labels: list[dict],
    passes: Sequence[str],
    cache: ResponseCache,
    retry_failed: bool,
) -> tuple[dict[str, list], int]:
    """Write the unsettled requests of every pass to one batch file; their rows are pending."""
    results: dict[str, list] = {name: [] for name in passes}

    def unsettled() -> Iterator[Request]:
        for pass_name in passes:
            for item in requests.items(pass_name, labels, cache):
                if isinstance(item, Skipped):
                    results[pass_name].append(item)
                elif (record := _settled(cache, item, retry_failed)) is not None:
                    results[pass_name].append(result_of(item, record))
                else:
                    results[pass_name].append(
                        result_of(
                            item,
                            None,
                            f"exported to {path.name}, not imported yet",
                            cached=False,
                            status="pending",
                        )
                    )
                    yield item

    return results, batch.write_requests(path, unsettled())


def _attach(
    request: Request, line: batch.ResultLine | None, cache: ResponseCache
) -> tuple[Result, bool]:
    """The result of a request given its batch result line, if any; True when the line came
    for a request that is already ok (and is not attached)."""
    record = cache.get(request.key)
    if record is not None and record["status"] == "ok":
        return result_of(request, record), line is not None
    if line is None:
        if record is not None:
            return result_of(request, record), False
        return result_of(request, None, "not in the batch results", status="pending"), False
    verdict = batch.judge_line(line, request)
    attempts = 1 + (record["attempts"] if record else 0)
    new = settled_record(
        request,
        "ok" if verdict.text is not None else "failed",
        attempts,
        verdict.reason,
        verdict,
        "batch",
    )
    cache.append(new)
    return result_of(request, new, cached=False), False


def import_results(
    path: Path,
    requests: ViewRequests,
    labels: list[dict],
    passes: Sequence[str],
    cache: ResponseCache,
) -> tuple[dict[str, list], dict]:
    """Judge and record the results of a batch output file; returns per-pass results and a
    report of what the file held that was not attached."""
    malformed: list[int] = []
    lines: dict[str, batch.ResultLine] = {}
    duplicates = 0
    for line in batch.read_results(path, malformed):
        duplicates += line.custom_id in lines
        lines[line.custom_id] = line
    results: dict[str, list] = {name: [] for name in passes}
    already_ok = 0
    for pass_name in passes:
        for item in requests.items(pass_name, labels, cache):
            if not isinstance(item, Skipped):
                item, late = _attach(item, lines.pop(batch.custom_id(item), None), cache)
                already_ok += late
            results[pass_name].append(item)
    report = {
        "malformed_lines": malformed,
        "duplicate_lines": duplicates,
        "already_settled": already_ok,
        "unknown_ids": len(lines),
        "unknown_examples": sorted(lines)[:5],
    }
    return results, report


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


def _pass_stats(items: list[Result | Skipped]) -> dict:
    statuses = Counter(item.status for item in items)
    reasons = Counter(item.reason for item in items if item.status == "failed")
    return {
        "views": len(items),
        **{s: statuses.get(s, 0) for s in ("ok", "failed", "pending")},
        "from_cache": sum(
            isinstance(i, Result) and i.cached and i.record is not None for i in items
        ),
        "failure_reasons": dict(reasons.most_common(5)),
    }


def _write_table(
    out: str | Path, rows: list[dict], passes: Sequence[str], view_ids: list[str]
) -> None:
    """captions.parquet: this run's rows, plus an earlier table's rows of other passes."""
    table = pa.Table.from_pylist(rows, schema=tables.CAPTIONS)
    if table_path(out).exists():
        earlier = tables.read_table(table_path(out)).cast(tables.CAPTIONS)
        keep = pc.and_(
            pc.invert(pc.is_in(earlier["pass"], pa.array(list(passes)))),
            pc.is_in(earlier["view_id"], pa.array(view_ids)),
        )
        table = pa.concat_tables([earlier.filter(keep), table])
    tables.write_arrow(
        table_path(out), table.sort_by([("view_id", "ascending"), ("pass", "ascending")])
    )


def run(
    out: str | Path,
    config: PipelineConfig,
    models: Mapping[str, str],
    passes: Sequence[str] = PASS_ORDER,
    *,
    endpoint: str | None = None,
    api_key: str | None = None,
    export_batch: str | Path | None = None,
    import_batch: str | Path | None = None,
    retry_failed: bool = False,
    prompts: str | Path | None = None,
) -> dict:
    """Caption every view of OUT/render/labels.parquet with one source of answers: an endpoint
    (online), or a batch file to export requests to or import results from. `models` names the
    model of each pass (and of the caption pass when distill runs). Returns statistics per pass."""
    sources = [s for s in (endpoint, export_batch, import_batch) if s is not None]
    if len(sources) != 1:
        raise ValueError(
            "give exactly one of an endpoint, a batch file to export, or one to import"
        )
    unknown = sorted(set(passes) - set(PASS_ORDER))
    if unknown:
        raise ValueError(f"unknown passes {unknown}; passes: {list(PASS_ORDER)}")
    passes = [p for p in PASS_ORDER if p in passes]
    needed = set(passes) | {PASSES[p].input_pass for p in passes if PASSES[p].input_pass}
    missing = sorted(p for p in needed if not models.get(p))
    if missing:
        raise ValueError(f"no model named for the passes {missing}")
    labels = render.captionable_views(out)
    requests = ViewRequests(
        render.stage_dir(out),
        config.caption,
        dict(models),
        load_vocabulary(config.render.vocabulary),
        Path(prompts) if prompts else None,
    )
    stats: dict = {}
    with ResponseCache(cache_path(out)) as cache:
        if endpoint is not None:
            settings = config.caption
            policy = RetryPolicy(
                settings.max_attempts,
                settings.timeout_s,
                settings.backoff_s,
                settings.max_backoff_s,
            )
            client = ChatClient(endpoint, api_key, policy, settings.concurrency)
            results = asyncio.run(
                answer_online(requests, labels, passes, cache, client, retry_failed)
            )
            stats["requests_sent"] = client.requests_sent
        elif export_batch is not None:
            results, stats["exported"] = export_requests(
                Path(export_batch), requests, labels, passes, cache, retry_failed
            )
        else:
            results, stats["import"] = import_results(
                Path(import_batch), requests, labels, passes, cache
            )
        if cache.torn_lines:
            stats["cache_torn_lines"] = cache.torn_lines
    rows = [_row(p, models[p], item) for p in passes for item in results[p]]
    _write_table(out, rows, passes, [label["view_id"] for label in labels])
    stats["passes"] = {p: _pass_stats(results[p]) for p in passes}
    return stats
