"""A small Server-Sent Events reader for the tests (frames and comments, as sent)."""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import Any

import httpx


@dataclass
class Frame:
    """One SSE frame: its fields, or a comment."""

    event: str = "message"
    id: str | None = None
    data: str = ""
    retry: int | None = None
    comment: str | None = None
    extra: dict[str, str] = field(default_factory=dict)

    def json(self) -> Any:
        return json.loads(self.data)


async def frames(response: httpx.Response) -> AsyncIterator[Frame]:
    """The frames of an event-stream response, comments as frames of their own."""
    cur = Frame()
    has = False
    data: list[str] = []
    async for line in response.aiter_lines():
        if line == "":
            if has:
                cur.data = "\n".join(data)
                yield cur
            cur, has, data = Frame(), False, []
            continue
        if line.startswith(":"):
            yield Frame(event="", comment=line[1:].strip())
            continue
        name, _, value = line.partition(":")
        value = value[1:] if value.startswith(" ") else value
        has = True
        if name == "event":
            cur.event = value
        elif name == "id":
            cur.id = value
        elif name == "data":
            data.append(value)
        elif name == "retry":
            cur.retry = int(value)
        else:
            cur.extra[name] = value


class Reader:
    """Pull frames one at a time, with a timeout per frame."""

    def __init__(self, response: httpx.Response) -> None:
        self._it = frames(response).__aiter__()

    async def next(self, timeout_s: float = 5.0) -> Frame:
        return await asyncio.wait_for(self._it.__anext__(), timeout_s)

    async def events(self, n: int, timeout_s: float = 5.0) -> list[Frame]:
        """The next ``n`` event frames (comments and retry-only frames skipped), all within
        ``timeout_s`` (keep-alive comments do not extend it)."""
        out: list[Frame] = []

        async def collect() -> None:
            while len(out) < n:
                f = await self.next(timeout_s)
                if f.comment is None and f.data:
                    out.append(f)

        await asyncio.wait_for(collect(), timeout_s)
        return out

    async def until_comment(self, prefix: str, timeout_s: float = 5.0) -> list[Frame]:
        """Frames up to and including the first comment starting with ``prefix``, within
        ``timeout_s``."""
        out: list[Frame] = []

        async def collect() -> None:
            while True:
                f = await self.next(timeout_s)
                out.append(f)
                if f.comment is not None and f.comment.startswith(prefix):
                    return

        await asyncio.wait_for(collect(), timeout_s)
        return out
