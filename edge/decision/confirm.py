"""Stops the judge refused (``vlm.confirm_stops``): spots whose goal candidates are held off.

A refusal names a map-frame spot and the step it expires at; while it holds, goal candidates
within ``vlm.confirm_radius_m`` of it are not driven to (a look-alike's cells, which the detector
keeps reporting), and every other candidate still is. Held for a while rather than for good: a
wrong No at the real goal must not lose the subtask, and the robot comes back once the hold ends.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Refusal:
    x: float
    y: float
    until_step: int  # held before this step


def held_spots(refusals: list[Refusal], step: int) -> list[tuple[float, float]]:
    return [(r.x, r.y) for r in refusals if step < r.until_step]


def away_from(x, y, spots: list[tuple[float, float]], radius_m: float) -> np.ndarray:
    """True where the points (x, y) (arrays of one shape) are farther than ``radius_m`` from every spot."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    keep = np.ones(np.broadcast(x, y).shape, dtype=bool)
    for sx, sy in spots:
        keep &= np.hypot(x - sx, y - sy) > radius_m
    return keep
