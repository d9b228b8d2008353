"""Newest-wins hand-off between two stages on the loop: a slot holds the latest item, a put
replaces what the consumer has not taken (counted as a drop), so a slow stage always works on the
freshest input and never makes the stage before it wait.

One slot rather than a deeper queue on purpose: a consumer that takes from a queue of N works on
data N periods old, which is exactly the latency the robot must not have.
"""

from __future__ import annotations

import asyncio
from typing import Any


class Mailbox:
    def __init__(self, name: str):
        self.name = name
        self._item: Any = None
        self._full = False
        self._event = asyncio.Event()
        self.put_count = 0
        self.dropped = 0

    def put(self, item: Any) -> None:
        if self._full:
            self.dropped += 1
        self._item, self._full = item, True
        self.put_count += 1
        self._event.set()

    async def get(self) -> Any:
        while not self._full:
            self._event.clear()
            await self._event.wait()
        item, self._item, self._full = self._item, None, False
        return item

    def peek(self) -> Any:
        return self._item if self._full else None
