"""The OpenAI Batch JSONL files: requests out, results in, judged as online answers are.

Export writes one line per request not settled yet, `{"custom_id", "method": "POST",
"url": "/v1/chat/completions", "body"}`: the input of OpenAI's Batch API and of vLLM's
`run_batch`. The custom_id is `<pass>:<view_id>:<first 24 hex digits of the request key>`, so
a result is attached only to the request it answers; a result for a request that has changed
since (template, model, parameters or crop) is unknown, never attached to the wrong text.

Import reads their output lines, `{"custom_id", "response": {"status_code", "body"},
"error"}`. A line with an error, a status other than 200 or a rejected answer is settled as
failed with its reason (batch answers are paid for: they are asked again only with
--retry-failed, through a new export). Lines that are not JSON, unknown custom_ids and results
for requests already settled are counted, not attached.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from puffin4m.engine.atomic import atomic_path
from puffin4m.vlm.requests import CHAT_PATH, Request, Verdict

KEY_CHARS = 24


def custom_id(request: Request) -> str:
    return f"{request.pass_name}:{request.view_id}:{request.key[:KEY_CHARS]}"


def pass_of(custom: str) -> str:
    """The pass named by a custom_id ('' when it names none)."""
    return custom.split(":", 1)[0] if ":" in custom else ""


def write_requests(path: str | Path, requests: Iterable[Request]) -> int:
    """Write the batch input file (atomically); returns the number of lines."""
    count = 0
    with atomic_path(path) as tmp, tmp.open("wb") as file:
        for request in requests:
            head = {"custom_id": custom_id(request), "method": "POST", "url": CHAT_PATH}
            file.write(
                json.dumps(head, separators=(",", ":")).encode()[:-1]
                + b',"body":'
                + request.data
                + b"}\n"
            )  # the body exactly as sent
            count += 1
    return count


@dataclass(frozen=True)
class ResultLine:
    """One line of a batch output file: the response body, or why there is none."""

    number: int
    custom_id: str
    body: dict | None
    error: str | None


def _line_error(line: dict) -> str | None:
    if line.get("error"):
        error = line["error"]
        if isinstance(error, dict):
            return f"batch error {error.get('code')}: {error.get('message')}"
        return f"batch error: {error}"
    response = line.get("response")
    if not isinstance(response, dict):
        return "batch line has no response"
    status = response.get("status_code")
    if status != 200:
        body = response.get("body")
        return f"HTTP {status} in batch: {body.get('error') if isinstance(body, dict) else body}"
    return None


def read_results(path: str | Path, malformed: list[int]) -> Iterator[ResultLine]:
    """The lines of a batch output file; numbers of lines that are not JSON objects with a
    custom_id go to `malformed`."""
    with Path(path).open(encoding="utf-8") as file:
        for number, text in enumerate(file, 1):
            if not text.strip():
                continue
            try:
                line = json.loads(text)
                custom = line["custom_id"]
            except (ValueError, KeyError, TypeError):
                malformed.append(number)
                continue
            error = _line_error(line)
            yield ResultLine(
                number, str(custom), None if error else line["response"]["body"], error
            )


def judge_line(line: ResultLine, request: Request) -> Verdict:
    """A result line judged by its request's check (an error line is a rejection)."""
    if line.error is not None:
        return Verdict(None, line.error)
    return request.check(line.body)
