"""Chat-completions request bodies, and the content hash that keys them.

A body is exactly what is sent: model, messages (the image as a base64 data URL, then the
prompt) and sampling parameters. Its key is the SHA-256 of its canonical JSON, so two requests
share a cached answer only when they would send the same bytes.
"""

from __future__ import annotations

import base64
import hashlib
import json
import mimetypes
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

CHAT_PATH = "/v1/chat/completions"


def canonical_json(body: dict) -> bytes:
    """The one serialisation of a body: sorted keys, no spaces, UTF-8."""
    return json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=False).encode()


def data_key(data: bytes) -> str:
    """SHA-256 (hex) of a canonical JSON body."""
    return hashlib.sha256(data).hexdigest()


def request_key(body: dict) -> str:
    """SHA-256 (hex) of the canonical JSON of a request body."""
    return data_key(canonical_json(body))


def image_data_url(path: str | Path) -> str:
    """`data:<mime>;base64,...` of an image file's bytes, sent as they are (no re-encoding)."""
    mime = mimetypes.guess_type(str(path))[0] or "image/jpeg"
    return f"data:{mime};base64,{base64.b64encode(Path(path).read_bytes()).decode('ascii')}"


def chat_body(model: str, prompt: str, params: dict, image_url: str | None = None) -> dict:
    """One user message: the image (if any) then the prompt text."""
    if image_url is None:
        content: str | list = prompt
    else:
        content = [
            {"type": "image_url", "image_url": {"url": image_url}},
            {"type": "text", "text": prompt},
        ]
    return {"model": model, "messages": [{"role": "user", "content": content}], **params}


_IMAGE_SLOT = "data:,puffin4m-image"


def chat_data(model: str, prompt: str, params: dict, image: str | Path | None = None) -> bytes:
    """canonical_json(chat_body(...)) with the image file as a data URL, made without running
    the JSON encoder over the image: its data URL (base64) needs no escaping, so it is spliced
    into the encoded body in place of a short stand-in, which comes first in the encoding."""
    if image is None:
        return canonical_json(chat_body(model, prompt, params))
    data = canonical_json(chat_body(model, prompt, params, _IMAGE_SLOT))
    return data.replace(_IMAGE_SLOT.encode(), image_data_url(image).encode(), 1)


def prompt_of(body: dict) -> str:
    """The text of the last user message of a body."""
    content = body["messages"][-1]["content"]
    if isinstance(content, str):
        return content
    return "\n".join(part["text"] for part in content if part.get("type") == "text")


def has_image(body: dict) -> bool:
    content = body["messages"][-1]["content"]
    return not isinstance(content, str) and any(p.get("type") == "image_url" for p in content)


def endpoint_url(endpoint: str) -> str:
    """The chat-completions URL of an endpoint given as a base URL (`http://host:8000/v1`) or
    as the full URL."""
    endpoint = endpoint.rstrip("/")
    if endpoint.endswith("/chat/completions"):
        return endpoint
    if endpoint.endswith("/v1"):
        return endpoint + "/chat/completions"
    return endpoint + CHAT_PATH


@dataclass(frozen=True)
class Verdict:
    """A response judged: `text` when accepted, else `reason`; `raw` is the answer as given."""

    text: str | None
    reason: str | None
    raw: str | None = None
    finish_reason: str | None = None
    model: str | None = None


@dataclass(frozen=True)
class Request:
    """One pass's request for one view: the body as sent (canonical JSON), its key, and the
    check its answers must pass."""

    view_id: str
    pass_name: str
    model: str
    data: bytes
    key: str
    template_hash: str
    check: Callable[[dict], Verdict]

    @property
    def body(self) -> dict:
        return json.loads(self.data)


@dataclass(frozen=True)
class Result:
    """Where one view's request ended: its cache record, or its status and the reason there is
    no record (`failed`: errors up to the attempt cap; `pending`: not answered yet)."""

    view_id: str
    pass_name: str
    key: str
    template_hash: str
    record: dict | None
    reason: str | None
    cached: bool  # no request was sent for this view in this run
    status_without_record: str = "failed"
    attempts_without_record: int = 0

    @property
    def status(self) -> str:
        return self.record["status"] if self.record else self.status_without_record

    @property
    def attempts(self) -> int:
        return self.record["attempts"] if self.record else self.attempts_without_record


@dataclass(frozen=True)
class Skipped:
    """A view whose request could not be built: its crop is unreadable (failed) or its input
    text is missing (failed or pending, as that input is)."""

    view_id: str
    pass_name: str
    status: str
    reason: str


def result_of(
    request: Request,
    record: dict | None,
    reason: str | None = None,
    cached: bool = True,
    status: str = "failed",
    attempts: int = 0,
) -> Result:
    return Result(
        request.view_id,
        request.pass_name,
        request.key,
        request.template_hash,
        record,
        reason,
        cached,
        status,
        attempts,
    )
