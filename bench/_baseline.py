"""The in-process baseline the benchmarks report ratios against: one skfmm.distance on 240x240."""

from __future__ import annotations

import statistics
import time

import numpy as np
import skfmm


def skfmm_240_ms(reps: int) -> float:
    phi = np.ones((240, 240))
    phi[120, 120] = -1
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        skfmm.distance(phi, dx=1)
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)
