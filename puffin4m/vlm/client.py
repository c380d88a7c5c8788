"""An asynchronous chat-completions client: retries with exponential backoff and full jitter,
Retry-After honoured, a hard cap on attempts, one connection pool per run.

`ChatClient.complete(request)` sends one request until its answer is accepted or the cap is
reached, and returns an `Outcome`:

- `ok`: an answer the request's check accepted;
- `failed`: settled without a usable answer: the last answer within the cap was rejected
  (empty, truncated, a refusal, wrong terms), or the endpoint refused the request itself
  (HTTP 400, 413, 422: retrying cannot help). The cache records it;
- `error`: only timeouts, dropped connections, malformed or empty responses and HTTP 429/5xx
  up to the cap. Nothing was answered, so nothing is recorded and the next run tries again.

HTTP 401, 403 and 404 mean a wrong key, endpoint or model for every request alike: they raise
`EndpointError` at once (no retries), which stops the run instead of failing every view. Any
response body quoted in a reason or error is one line, truncated, with the API key and
anything that looks like a credential blanked out.
"""

from __future__ import annotations

import asyncio
import email.utils
import json
import random
import re
import time
from collections import Counter
from dataclasses import dataclass
from typing import TYPE_CHECKING

from puffin4m.engine.errors import UserError
from puffin4m.engine.extras import require
from puffin4m.vlm.requests import Request, Verdict, endpoint_url

if TYPE_CHECKING:
    import aiohttp

BODY_CHARS = 200  # of a response body quoted in a reason or error
_CREDENTIALS = re.compile(
    r"(?i)(bearer|basic|token|api[-_ ]?key|authorization)([\"':= ]+)[^\s\"',}]+"
)
FATAL_STATUS = {401, 403, 404}
REFUSED_STATUS = {400, 413, 422}  # the request itself is wrong: settled, never retried


class EndpointError(UserError, RuntimeError):
    """The endpoint rejects every request (authentication, URL or model name)."""


@dataclass(frozen=True)
class RetryPolicy:
    """Attempts per request, the timeout of each, and the backoff between them."""

    max_attempts: int = 6
    timeout_s: float = 120.0
    backoff_s: float = 1.0
    max_backoff_s: float = 60.0

    def __post_init__(self) -> None:
        if self.max_attempts < 1 or self.timeout_s <= 0 or self.backoff_s < 0:
            raise ValueError(f"bad retry policy {self}")

    def delay(self, failures: int, retry_after: float | None = None) -> float:
        """Seconds to wait after the n-th failed attempt: full jitter over an exponentially
        growing ceiling; at least a Retry-After (capped at max_backoff_s, spread by 10%)."""
        if retry_after is not None:
            return min(retry_after, self.max_backoff_s) * random.uniform(1.0, 1.1)
        return random.uniform(0.0, min(self.max_backoff_s, self.backoff_s * 2 ** (failures - 1)))


def retry_after_seconds(value: str | None, now: float | None = None) -> float | None:
    """A Retry-After header in seconds: delta-seconds or an HTTP date; None if absent or bad."""
    if not value:
        return None
    try:
        return max(0.0, float(value))
    except ValueError:
        pass
    try:
        when = email.utils.parsedate_to_datetime(value).timestamp()
    except (TypeError, ValueError):
        return None
    return max(0.0, when - (time.time() if now is None else now))


@dataclass(frozen=True)
class Outcome:
    status: str  # ok | failed | error
    attempts: int
    reason: str | None
    verdict: Verdict | None  # the last answer judged, if any came back

    @property
    def settled(self) -> bool:
        return self.status != "error"


@dataclass(frozen=True)
class _Attempt:
    """One try: an answer judged (verdict), or why there was none; refused: never try again."""

    verdict: Verdict | None = None
    reason: str | None = None
    refused: bool = False
    retry_after: float | None = None


def quoted_body(payload: bytes, secret: str | None = None) -> str:
    """A response body fit for a message: one line, at most BODY_CHARS characters, the key
    (`secret`) and anything that looks like a credential replaced by '***'."""
    text = payload.decode(errors="replace")
    if secret:
        text = text.replace(secret, "***")
    text = _CREDENTIALS.sub(lambda m: f"{m.group(1)}{m.group(2)}***", text)
    text = " ".join(text.split())
    return text if len(text) <= BODY_CHARS else text[:BODY_CHARS] + "..."


def _summary(reasons: list[str]) -> str:
    """'HTTP 503 (x3), timeout after 2 s': each distinct reason once, in order of appearance."""
    return ", ".join(r if n == 1 else f"{r} (x{n})" for r, n in Counter(reasons).items())


class ChatClient:
    """One endpoint, at most `concurrency` requests in flight (a waiting request holds no
    connection and no timeout runs for it; backoff sleeps hold no slot)."""

    def __init__(
        self,
        endpoint: str,
        api_key: str | None = None,
        policy: RetryPolicy = RetryPolicy(),
        concurrency: int = 16,
    ):
        self.url = endpoint_url(endpoint)
        self.policy = policy
        self.concurrency = concurrency
        self.requests_sent = 0
        self._secret = api_key
        self._headers = {"Content-Type": "application/json"}
        if api_key:
            self._headers["Authorization"] = f"Bearer {api_key}"
        self._session: aiohttp.ClientSession | None = None
        self._slots: asyncio.Semaphore | None = None
        self._aiohttp = require("aiohttp", "a vision-language model endpoint")

    async def __aenter__(self) -> ChatClient:
        aiohttp = self._aiohttp
        self._slots = asyncio.Semaphore(self.concurrency)
        connector = aiohttp.TCPConnector(limit=self.concurrency)
        timeout = aiohttp.ClientTimeout(total=self.policy.timeout_s)
        self._session = aiohttp.ClientSession(
            connector=connector, timeout=timeout, headers=self._headers
        )
        return self

    async def __aexit__(self, *exc) -> None:
        await self._session.close()

    async def complete(self, request: Request) -> Outcome:
        """Send one request until accepted, settled or out of attempts."""
        reasons: list[str] = []
        answered: Verdict | None = None
        for attempt in range(1, self.policy.max_attempts + 1):
            async with self._slots:
                step = await self._attempt(request)
            if step.verdict is not None and step.verdict.text is not None:
                return Outcome("ok", attempt, None, step.verdict)
            if step.verdict is not None and step.verdict.raw is not None:
                answered = step.verdict
            reasons.append(step.reason)
            if step.refused:
                return Outcome("failed", attempt, step.reason, None)
            if attempt < self.policy.max_attempts:
                await asyncio.sleep(self.policy.delay(attempt, step.retry_after))
        reason = f"gave up after {self.policy.max_attempts} attempts: {_summary(reasons)}"
        return Outcome(
            "failed" if answered else "error", self.policy.max_attempts, reason, answered
        )

    async def _attempt(self, request: Request) -> _Attempt:
        self.requests_sent += 1
        try:
            async with self._session.post(self.url, data=request.data) as response:
                status, payload = response.status, await response.read()
                retry_after = retry_after_seconds(response.headers.get("Retry-After"))
        except asyncio.TimeoutError:
            return _Attempt(reason=f"timeout after {self.policy.timeout_s:g} s")
        except self._aiohttp.ClientError as error:
            return _Attempt(reason=f"connection error ({type(error).__name__})")
        if status in FATAL_STATUS:
            raise EndpointError(
                f"HTTP {status} from {self.url} (check the endpoint, model "
                f"and API key): {quoted_body(payload, self._secret)}"
            )
        if status in REFUSED_STATUS:
            return _Attempt(
                reason=f"HTTP {status}: {quoted_body(payload, self._secret)}", refused=True
            )
        if status != 200:
            return _Attempt(reason=f"HTTP {status}", retry_after=retry_after)
        try:
            verdict = request.check(json.loads(payload))
        except ValueError:
            return _Attempt(reason="malformed JSON in a 200 response")
        return _Attempt(verdict=verdict, reason=verdict.reason)
