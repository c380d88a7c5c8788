"""One path for every stage that asks a model: the requests of each view and pass, answered
through one source (an endpoint online, a batch file exported, or one imported), with the
response cache in front so nothing settled is asked twice.

`answer` is what a stage calls; it returns each pass's `Result` or `Skipped` per view, in the
views' order, and statistics of what was sent, exported or imported.
"""

from __future__ import annotations

import asyncio
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Protocol

from tqdm import tqdm

from puffin4m.engine.config import CaptionConfig
from puffin4m.engine.stage import AnswerSource
from puffin4m.vlm import batch
from puffin4m.vlm.cache import ResponseCache, settled_record
from puffin4m.vlm.client import ChatClient, RetryPolicy
from puffin4m.vlm.online import Answerer
from puffin4m.vlm.requests import Request, Result, Skipped, result_of


class RequestBuilder(Protocol):
    """Builds the request of any pass for any view (`puffin4m.text.passes.ViewRequests`)."""

    def input_pass(self, pass_name: str) -> str | None: ...

    def item(self, pass_name: str, label: dict, given: dict | None = None) -> Request | Skipped: ...

    def input_of(self, pass_name: str, label: dict, cache: ResponseCache) -> dict | None: ...

    def items(
        self, pass_name: str, labels: Sequence[dict], cache: ResponseCache
    ) -> Iterator[Request | Skipped]: ...


def as_input(result: Result | Skipped) -> dict:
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
    requests: RequestBuilder,
    labels: list[dict],
    passes: Sequence[str],
    cache: ResponseCache,
    client: ChatClient,
    retry_failed: bool,
    desc: str = "answers",
) -> dict[str, list]:
    """Every pass of every view, a view's passes concurrently where they are independent
    (distill waits for its caption), twice as many views in flight as request slots."""
    results: dict[str, list] = {name: [] for name in passes}
    answerer = Answerer(client, cache, retry_failed)

    async def view(label: dict) -> None:
        started: dict[str, asyncio.Task] = {}

        async def one(pass_name: str) -> Result | Skipped:
            input_pass = requests.input_pass(pass_name)
            given = None
            if input_pass in started:
                given = as_input(await started[input_pass])
            elif input_pass is not None:
                given = requests.input_of(pass_name, label, cache)
            item = requests.item(pass_name, label, given)
            return item if isinstance(item, Skipped) else await answerer.answer(item)

        for pass_name in passes:  # in PASS_ORDER: an input pass starts first
            started[pass_name] = asyncio.ensure_future(one(pass_name))
        try:
            done = [await started[pass_name] for pass_name in passes]
        finally:  # a pass that raised (the endpoint refuses): the view's other passes stop too
            await _cancelled(started.values())
        for pass_name, result in zip(passes, done):
            results[pass_name].append(result)

    stream = iter(labels)
    async with client:
        with tqdm(
            total=len(labels), desc=desc, unit="view", dynamic_ncols=True, leave=False
        ) as bar:

            async def worker() -> None:
                for label in stream:  # one event loop: each next() runs alone
                    await view(label)
                    bar.update()

            workers = [asyncio.ensure_future(worker()) for _ in range(2 * client.concurrency)]
            try:
                await asyncio.gather(*workers)
            finally:
                await _cancelled(workers)
    return results


async def _cancelled(tasks) -> None:
    """Cancel the tasks not finished and wait for them, so that none is left running (on a
    closed session) or with an exception nobody retrieves."""
    tasks = list(tasks)
    for task in tasks:
        task.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)


def export_requests(
    path: Path,
    requests: RequestBuilder,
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
    requests: RequestBuilder,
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


def answer(
    source: AnswerSource,
    requests: RequestBuilder,
    labels: list[dict],
    passes: Sequence[str],
    cache_path: Path,
    client_settings: CaptionConfig,
    retry_failed: bool,
    desc: str,
) -> tuple[dict[str, list], dict]:
    """Every pass of every view through the one source of answers `source` names, with the
    client's concurrency, retries and timeouts from `client_settings`."""
    stats: dict = {}
    with ResponseCache(cache_path) as cache:
        if source.endpoint is not None:
            policy = RetryPolicy(
                client_settings.max_attempts,
                client_settings.timeout_s,
                client_settings.backoff_s,
                client_settings.max_backoff_s,
            )
            client = ChatClient(
                source.endpoint, source.api_key, policy, client_settings.concurrency
            )
            results = asyncio.run(
                answer_online(requests, labels, passes, cache, client, retry_failed, desc)
            )
            stats["requests_sent"] = client.requests_sent
        elif source.export_batch is not None:
            results, stats["exported"] = export_requests(
                source.export_batch, requests, labels, passes, cache, retry_failed
            )
        else:
            assert source.import_batch is not None
            results, stats["import"] = import_results(
                source.import_batch, requests, labels, passes, cache
            )
        if cache.torn_lines:
            stats["cache_torn_lines"] = cache.torn_lines
    return results, stats
