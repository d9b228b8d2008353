"""Per-stage timing and drop counters, exported in the status (and on STATUS= to systemd)."""

from __future__ import annotations

import collections

import numpy as np


class StageStats:
    """Durations (ms, real time) over a sliding window, completions, drops by reason, and since
    when the stage has been busy on its current item (the watchdog's hang detector)."""

    def __init__(self, name: str, window: int = 512):
        self.name = name
        self.ms: collections.deque[float] = collections.deque(maxlen=window)
        self.count = 0
        self.drops: dict[str, int] = {}
        self.busy_since: float | None = None

    def begin(self, now: float) -> None:
        self.busy_since = now

    def done(self, ms: float) -> None:
        self.busy_since = None
        self.count += 1
        self.ms.append(ms)

    def abort(self) -> None:
        """The item in hand failed: no longer busy, no duration recorded."""
        self.busy_since = None

    def tick(self) -> None:
        """Count an item that has no duration of its own (an arrival)."""
        self.count += 1

    def drop(self, reason: str, n: int = 1) -> None:
        self.drops[reason] = self.drops.get(reason, 0) + n

    def summary(self) -> dict:
        out: dict = {"count": self.count, "drops": dict(self.drops)}
        if self.ms:
            a = np.fromiter(self.ms, dtype=np.float64)
            out.update(
                ms_p50=round(float(np.percentile(a, 50)), 3),
                ms_p99=round(float(np.percentile(a, 99)), 3),
                ms_max=round(float(a.max()), 3),
            )
        return out
