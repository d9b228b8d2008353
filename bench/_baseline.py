"""The in-process baseline the benchmarks report ratios against: one skfmm.distance on 240x240.

On a shared machine the load changes while a benchmark runs, so the benchmarks interleave
baseline calls with the measured work (``Baseline.sample``) and divide medians taken over the
same stretch of time.
"""

from __future__ import annotations

import statistics
import time

import numpy as np
import skfmm


class Baseline:
    def __init__(self):
        self.phi = np.ones((240, 240))
        self.phi[120, 120] = -1
        self.times_ms: list[float] = []

    def sample(self) -> float:
        t0 = time.perf_counter()
        skfmm.distance(self.phi, dx=1)
        ms = (time.perf_counter() - t0) * 1e3
        self.times_ms.append(ms)
        return ms

    def median_ms(self) -> float:
        return statistics.median(self.times_ms)


def skfmm_240_ms(reps: int) -> float:
    base = Baseline()
    for _ in range(reps):
        base.sample()
    return base.median_ms()
