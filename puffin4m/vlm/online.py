"""Answering requests online: the cache first, and each request key sent at most once per run.

Views whose requests are identical share one answer: a request whose key is in flight waits for
that answer instead of sending its own. A key that met only errors is not sent again in the same
run (the next run tries it again), nor is a key that settled as failed (unless retry_failed,
and then once).
"""

from __future__ import annotations

import asyncio

from puffin4m.vlm.cache import ResponseCache, settled_record
from puffin4m.vlm.client import ChatClient
from puffin4m.vlm.requests import Request, Result, result_of


class Answerer:
    """Answers requests through one client, recording settled answers in the cache."""

    def __init__(self, client: ChatClient, cache: ResponseCache, retry_failed: bool = False):
        self.client = client
        self.cache = cache
        self.retry_failed = retry_failed
        self._inflight: dict[str, asyncio.Future] = {}
        self._sent: set[str] = set()
        self._errors: dict[str, str] = {}

    async def answer(self, request: Request) -> Result:
        key = request.key
        if key in self._inflight:
            shared = await asyncio.shield(self._inflight[key])
            return result_of(request, shared.record, shared.reason)
        record = self.cache.get(key)
        if record is not None and (
            record["status"] == "ok" or not self.retry_failed or key in self._sent
        ):
            return result_of(request, record)
        if key in self._errors:
            return result_of(request, None, self._errors[key])
        future = asyncio.get_running_loop().create_future()
        self._inflight[key] = future
        self._sent.add(key)
        try:
            outcome = await self.client.complete(request)
        except BaseException:
            future.cancel()
            raise
        finally:
            del self._inflight[key]
        if outcome.settled:
            record = settled_record(
                request, outcome.status, outcome.attempts, outcome.reason, outcome.verdict, "online"
            )
            await self.cache.append_async(record)
            result = result_of(request, record, cached=False)
        else:
            self._errors[key] = outcome.reason
            result = result_of(
                request, None, outcome.reason, cached=False, attempts=outcome.attempts
            )
        future.set_result(result)
        return result
