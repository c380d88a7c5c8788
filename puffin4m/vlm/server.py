"""A local OpenAI-compatible chat-completions server that answers without a model.

For dry runs of the caption stage (the whole pipeline, no GPU), for the tests and for the
benchmark. Its answers are deterministic, say plainly that they come from a dry run, and pass
validation: a reasoning request (the term lines of `prompts/reasoning.j2`) is answered with a
<think> paragraph naming the three terms in order; a scoring request (the "integer score from 1
... to 10" of `prompts/aesthetic_*.j2`) with an integer from 1 to 10 taken from the request key,
so the same view and criterion always get the same score; any other request with a short text.

It can add latency and inject faults: per request key (the SHA-256 of the body's bytes: the
client's key, as the client sends canonical JSON), the n-th request meets the n-th fault of its scenario (the last one repeats), or
faults at random with a given rate. Every request is logged (`ChatServer.log`).

    python -m puffin4m.vlm.server --port 8000 --latency 0.2 --fault-rate 0.1
    puffin4m caption out/demo --endpoint http://127.0.0.1:8000/v1 --model dry-run
"""

from __future__ import annotations

import argparse
import asyncio
import hashlib
import json
import re
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from puffin4m.engine.extras import require
from puffin4m.vlm.requests import data_key, has_image, prompt_of, request_key

if TYPE_CHECKING:
    from aiohttp import web

HTTP_FAULTS = (
    "rate_limit",
    "server_error",
    "unavailable",
    "slow",
    "drop",
    "malformed_json",
    "empty_choices",
)
ANSWER_FAULTS = ("empty_answer", "truncated", "refusal", "missing_term", "no_score")
FAULTS = HTTP_FAULTS + ANSWER_FAULTS
_TERM_LINES = {
    name: re.compile(rf"^- {label}: (.+)$", re.M)
    for name, label in (("roll", "Roll"), ("pitch", "Pitch"), ("vfov", "Field of view"))
}
_SCORE_ASKED = re.compile(r"\binteger score from 1\b.*\bto 10\b", re.S)


def _terms_asked(body: dict) -> tuple[str, str, str] | None:
    """The roll, pitch and FoV terms of a reasoning request; None for other requests."""
    prompt = prompt_of(body)
    found = [_TERM_LINES[name].search(prompt) for name in ("roll", "pitch", "vfov")]
    return tuple(m.group(1).strip() for m in found) if all(found) else None


def _asks_score(body: dict) -> bool:
    return bool(_SCORE_ASKED.search(prompt_of(body)))


def dry_run_score(key: str) -> int:
    """The dry-run score (1 to 10) of the request with this key."""
    return 1 + int(key[:8], 16) % 10


def dry_run_answer(body: dict, key: str | None = None) -> str:
    """A deterministic answer to a request (`key`: its key, computed when not given), marked
    as a dry run."""
    terms = _terms_asked(body)
    if terms:
        roll, pitch, vfov = terms
        return (
            f"<think>Dry run: the horizon and vertical edges lean as a {roll} makes them. "
            f"The ground and the upper part of the scene are framed as in a {pitch}. "
            f"The extent and depth of the scene fit a {vfov}.</think>"
        )
    key = key or request_key(body)
    if _asks_score(body):
        return str(dry_run_score(key))
    digest = key[:8]
    if has_image(body):
        return (
            f"Dry-run caption {digest}: a perspective view cut from a panorama. "
            "No model has looked at this image."
        )
    return f"Dry-run summary {digest} of the given text."


def _without_pitch_term(text: str) -> str:
    return re.sub(r"The ground and the upper part .*?\. ", "", text)


def completion_response(body: dict, content: str | None, finish_reason: str = "stop") -> dict:
    """A chat-completions response answering `body` with `content`."""
    return {
        "id": f"chatcmpl-dry-{time.time_ns()}",
        "object": "chat.completion",
        "created": int(time.time()),
        "model": body.get("model", "dry-run"),
        "choices": [
            {
                "index": 0,
                "finish_reason": finish_reason,
                "message": {"role": "assistant", "content": content},
            }
        ],
    }


@dataclass(frozen=True)
class FaultPlan:
    """Which fault, if any, the n-th request (n = 0, 1, ...) for a request key meets.

    Scripted: `scenarios`, each a sequence of fault names or None (no fault) whose last entry
    repeats; a key's scenario is chosen by the key. Random: each request meets a fault with
    probability `rate`, drawn from `kinds`, deterministically from (seed, key, n).
    """

    scenarios: tuple[tuple[str | None, ...], ...] = ()
    rate: float = 0.0
    kinds: tuple[str, ...] = HTTP_FAULTS
    seed: int = 0

    def __post_init__(self) -> None:
        unknown = {f for s in self.scenarios for f in s if f is not None} | set(self.kinds)
        if unknown - set(FAULTS):
            raise ValueError(f"unknown faults {sorted(unknown - set(FAULTS))}; known: {FAULTS}")

    def scenario_of(self, key: str) -> tuple[str | None, ...]:
        return self.scenarios[int(key[:12], 16) % len(self.scenarios)]

    def fault(self, key: str, n: int) -> str | None:
        if self.scenarios:
            scenario = self.scenario_of(key)
            return scenario[min(n, len(scenario) - 1)]
        draw = int(hashlib.sha256(f"{self.seed}:{key}:{n}".encode()).hexdigest()[:12], 16)
        if (draw % 10**6) / 10**6 < self.rate:
            return self.kinds[draw // 10**6 % len(self.kinds)]
        return None


@dataclass(frozen=True)
class Served:
    """One request as the server saw it."""

    time: float
    key: str
    fault: str | None


@dataclass
class ChatServer:
    """The server: `start()` runs it in a background thread on 127.0.0.1 and returns its base
    URL; `serve()` runs it in the foreground."""

    faults: FaultPlan = field(default_factory=FaultPlan)
    latency_s: float = 0.0
    slow_s: float = 30.0  # how long a "slow" answer takes (past the client's timeout)
    retry_after: str = "1"
    host: str = "127.0.0.1"
    port: int = 0
    keep_log: bool = True  # a long dry run can turn it off
    log: list[Served] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._seen: Counter = Counter()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._runner: web.AppRunner | None = None
        self._web = require("aiohttp.web", "the dry-run chat server")

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/v1"

    def requests_for(self, key: str) -> list[Served]:
        return [s for s in self.log if s.key == key]

    async def _handle(self, request: web.Request) -> web.StreamResponse:
        web = self._web
        data = await request.read()
        key = data_key(data)  # the client's key: it sends canonical JSON
        try:
            body = json.loads(data)
        except ValueError:
            return web.json_response({"error": {"message": "the body is not JSON"}}, status=400)
        fault = self.faults.fault(key, self._seen[key])
        if (fault == "missing_term" and _terms_asked(body) is None) or (
            fault == "no_score" and not _asks_score(body)
        ):
            fault = (
                None  # only a reasoning answer has terms, a scoring answer a score, to leave out
            )
        self._seen[key] += 1
        if self.keep_log:
            self.log.append(Served(time.time(), key, fault))
        if self.latency_s:
            await asyncio.sleep(self.latency_s)
        if fault == "rate_limit":
            return web.json_response(
                {"error": {"message": "rate limited"}},
                status=429,
                headers={"Retry-After": self.retry_after},
            )
        if fault in ("server_error", "unavailable"):
            return web.json_response(
                {"error": {"message": fault}}, status=500 if fault == "server_error" else 503
            )
        if fault == "slow":
            await asyncio.sleep(self.slow_s)
        if fault == "drop":
            request.transport.close()
            raise asyncio.CancelledError()
        if fault == "malformed_json":
            return web.Response(text='{"choices": [{"message": ', content_type="application/json")
        if fault == "empty_choices":
            return web.json_response(completion_response(body, None) | {"choices": []})
        return web.json_response(completion_response(body, *self._answer(body, key, fault)))

    @staticmethod
    def _answer(body: dict, key: str, fault: str | None) -> tuple[str, str]:
        """(content, finish_reason) of an answer, as the fault changes it."""
        text = dry_run_answer(body, key)
        if fault == "empty_answer":
            return "", "stop"
        if fault == "truncated":
            return text[: len(text) // 2], "length"
        if fault == "refusal":
            return "I'm sorry, but I can't help with that request.", "stop"
        if fault == "missing_term":
            return _without_pitch_term(text), "stop"
        if fault == "no_score":
            return "A carefully framed photograph.", "stop"
        return text, "stop"

    async def _start(self) -> None:
        web = self._web
        app = web.Application(client_max_size=64 * 2**20)
        for path in ("/v1/chat/completions", "/chat/completions"):
            app.router.add_post(path, self._handle)
        self._runner = web.AppRunner(app, access_log=None)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        await site.start()
        self.port = self._runner.addresses[0][1]

    def start(self) -> str:
        """Serve in a background thread; returns the base URL."""
        self._loop = asyncio.new_event_loop()
        self._loop.run_until_complete(self._start())
        self._thread = threading.Thread(target=self._loop.run_forever, daemon=True)
        self._thread.start()
        return self.url

    def stop(self) -> None:
        asyncio.run_coroutine_threadsafe(self._runner.cleanup(), self._loop).result()
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join()
        self._loop.close()

    def __enter__(self) -> ChatServer:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def serve(self) -> None:
        """Serve in the foreground until interrupted, after printing the base URL."""

        async def forever() -> None:
            await self._start()
            print(f"serving chat completions at {self.url}", flush=True)
            await asyncio.Event().wait()

        asyncio.run(forever())


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--port", type=int, default=8000, help="0: any free port")
    parser.add_argument("--latency", type=float, default=0.0, help="seconds added to each answer")
    parser.add_argument("--fault-rate", type=float, default=0.0, help="share of faulty requests")
    parser.add_argument(
        "--faults",
        default=",".join(HTTP_FAULTS),
        help=f"comma-separated kinds to draw from: {', '.join(FAULTS)}",
    )
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    plan = FaultPlan(rate=args.fault_rate, kinds=tuple(args.faults.split(",")), seed=args.seed)
    try:
        ChatServer(faults=plan, latency_s=args.latency, port=args.port, keep_log=False).serve()
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":
    main()
