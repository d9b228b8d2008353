"""Injected time: the wall clock on the robot, a manual clock in tests and the lockstep simulator."""

from __future__ import annotations

import asyncio
import heapq
import itertools
import time
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float: ...

    async def sleep_until(self, t: float) -> None: ...


class WallClock:
    """Monotonic seconds (intervals, freshness, rates); never jumps with NTP."""

    def now(self) -> float:
        return time.monotonic()

    async def sleep_until(self, t: float) -> None:
        delay = t - time.monotonic()
        if delay > 0:
            await asyncio.sleep(delay)


class ManualClock:
    """Time moves only when ``set``/``advance`` is called (on the loop thread); sleepers whose
    deadline has passed wake in deadline order. Deterministic: the lockstep simulator sets it to
    each frame's stamp, tests step it by hand."""

    def __init__(self, t0: float = 0.0):
        self._t = float(t0)
        self._sleepers: list[tuple[float, int, asyncio.Future]] = []
        self._ids = itertools.count()

    def now(self) -> float:
        return self._t

    def set(self, t: float) -> None:
        if t < self._t:
            raise ValueError(f"ManualClock cannot go back from {self._t} to {t}")
        self._t = float(t)
        while self._sleepers and self._sleepers[0][0] <= self._t:
            _, _, fut = heapq.heappop(self._sleepers)
            if not fut.done():
                fut.set_result(None)

    def advance(self, dt: float) -> None:
        self.set(self._t + dt)

    async def sleep_until(self, t: float) -> None:
        if t <= self._t:
            await asyncio.sleep(0)  # still a scheduling point, as a real sleep would be
            return
        fut = asyncio.get_running_loop().create_future()
        heapq.heappush(self._sleepers, (t, next(self._ids), fut))
        await fut


class Pacer:
    """Ticks at ``hz`` on a clock, keeping the cadence (the next tick is one period after the
    scheduled one, not after when work finished) but never bursting to catch up after a stall."""

    def __init__(self, clock: Clock, hz: float):
        self.clock = clock
        self.period = 1.0 / hz
        self._next: float | None = None

    async def wait(self) -> None:
        due = self.clock.now() if self._next is None else self._next
        if self.clock.now() < due:
            await self.clock.sleep_until(due)
        now = self.clock.now()
        # on time (or less than a period late): keep the grid; further behind: restart it from now
        self._next = due + self.period if now - due < self.period else now + self.period

    def reset(self) -> None:
        self._next = None


class RateGate:
    """Input-driven rate limiting: an item is taken the moment it arrives, provided it arrives no
    earlier than half an input interval before the next due time; the due times keep a ``hz``
    grid. So a 15 fps stream is sampled at 2 Hz by the frame nearest each tick, and processing
    starts on arrival (no frame waits for a timer), with at most one input interval of jitter."""

    def __init__(self, hz: float):
        self.period = 1.0 / hz
        self._due: float | None = None
        self._last: float | None = None
        self._dt = 0.0  # mean input interval (exponential average)

    def admit(self, t: float) -> bool:
        if self._last is not None and t > self._last:
            d = t - self._last
            self._dt = d if self._dt == 0.0 else 0.8 * self._dt + 0.2 * d
        self._last = t
        if self._due is not None and t < self._due - 0.5 * self._dt:
            return False
        on_grid = self._due is not None and t - self._due < self.period
        self._due = self._due + self.period if on_grid else t + self.period
        return True
