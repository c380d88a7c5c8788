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
