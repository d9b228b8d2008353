"""Per-stage latency records and the paper-style summary (calls, mean, median, P10-P90, total)."""

from __future__ import annotations

import threading
from collections import Counter
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class StageRecord:
    stage: str
    start: float
    duration_s: float
    outcome: str  # "ok" or a failure kind


class Telemetry:
    def __init__(self) -> None:
        self.records: list[StageRecord] = []
        self.failures: Counter[str] = Counter()
        self._logged: set[str] = set()
        self._lock = threading.Lock()

    def add(self, rec: StageRecord) -> bool:
        """Store a record; True the first time a failure kind is seen (log it once)."""
        with self._lock:
            self.records.append(rec)
            if rec.outcome == "ok":
                return False
            self.failures[rec.outcome] += 1
            first = rec.outcome not in self._logged
            self._logged.add(rec.outcome)
            return first

    def summary(self) -> dict[str, dict]:
        out = {}
        with self._lock:
            stages = sorted({r.stage for r in self.records})
            for st in stages:
                d = np.array([r.duration_s for r in self.records if r.stage == st])
                ok = sum(1 for r in self.records if r.stage == st and r.outcome == "ok")
                out[st] = {
                    "calls": int(d.size),
                    "ok": ok,
                    "mean_s": float(d.mean()),
                    "median_s": float(np.median(d)),
                    "p10_s": float(np.percentile(d, 10)),
                    "p90_s": float(np.percentile(d, 90)),
                    "total_s": float(d.sum()),
                }
        return out
