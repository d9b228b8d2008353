"""The runtime's goal API from any thread (ROS callbacks, a service, a test): goals go to the goal
manager on the runtime's loop, parsed (and an image goal loaded) off it; before the loop runs they
go straight to the queue, serialised with the loop's start so none is lost or reordered."""

from __future__ import annotations

import asyncio
import threading
from typing import Any

from edge.runtime.goals import GoalManager
from edge.runtime.interfaces import GoalError, GoalRequest, parse_goal


class GoalInbox:
    def __init__(self, goals: GoalManager, max_text_chars: int):
        self.goals = goals
        self.max_text_chars = max_text_chars
        self._lock = threading.Lock()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._loop_thread: int | None = None

    def bind(self, loop: asyncio.AbstractEventLoop) -> None:
        """From the loop's own thread, as the runtime starts."""
        with self._lock:
            self._loop, self._loop_thread = loop, threading.get_ident()

    def _direct(self) -> asyncio.AbstractEventLoop | None:
        """None when the manager may be called here and now (no loop yet, on it, or ended)."""
        loop = self._loop
        if loop is None or threading.get_ident() == self._loop_thread or not loop.is_running():
            return None
        return loop

    def submit(self, raw: Any, source: str = "") -> GoalRequest:
        """Queue a goal; GoalError (logged, reported) when it is malformed."""
        with self._lock:
            loop = self._direct()
            if loop is None:
                return self.goals.submit(raw, source)
        try:
            req = parse_goal(raw, source, max_text_chars=self.max_text_chars)
        except GoalError as exc:
            loop.call_soon_threadsafe(self.goals.reject, exc, raw)
            raise

        async def on_loop() -> GoalRequest:
            return self.goals.submit(req, source)

        fut = asyncio.run_coroutine_threadsafe(on_loop(), loop)
        try:
            return fut.result(timeout=5.0)
        except TimeoutError:
            raise GoalError("the runtime did not take the goal within 5 s", source) from None

    def reject(self, reason: str, source: str, raw: Any = "") -> None:
        """A goal that could not even be read: logged and a 'rejected' event, as every bad goal."""
        exc = GoalError(reason, source)
        with self._lock:
            loop = self._direct()
            if loop is None:
                self.goals.reject(exc, raw)
                return
        loop.call_soon_threadsafe(self.goals.reject, exc, raw)
