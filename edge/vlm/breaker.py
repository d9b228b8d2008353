"""Circuit breaker: after K consecutive failed calls stop calling for a back-off, then probe once."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable


class CircuitBreaker:
    def __init__(self, failures: int, backoff_s: float, clock: Callable[[], float] = time.monotonic):
        self.limit, self.backoff, self.clock = failures, backoff_s, clock
        self.consecutive = 0
        self.open_until: float | None = None
        self.probing = False
        self._lock = threading.Lock()

    @property
    def state(self) -> str:
        if self.open_until is None:
            return "closed"
        return "half_open" if self.clock() >= self.open_until else "open"

    def allow(self) -> bool:
        """May a call go out now? In half-open state exactly one probe is let through."""
        with self._lock:
            if self.open_until is None:
                return True
            if self.clock() < self.open_until or self.probing:
                return False
            self.probing = True
            return True

    def record(self, ok: bool) -> None:
        with self._lock:
            if ok:
                self.consecutive, self.open_until, self.probing = 0, None, False
                return
            self.consecutive += 1
            if self.probing or self.consecutive >= self.limit:
                self.open_until = self.clock() + self.backoff
                self.probing = False
