"""A stop candidate's evidence (``verify``): where its detections landed, and the poses that saw it.

Its own module so that ``state`` (which holds the places of the current goal) and ``verification``
(which fills and judges them) both import it, and neither the other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from edge.decision.confirm import Refusal


@dataclass
class Place:
    """One candidate: where its detections landed (their running mean) and what looked at it."""

    x: float
    y: float
    views: list[tuple[float, float, float]] = field(default_factory=list)  # robot (x, y, yaw) per hit
    misses: int = 0
    tries: int = 0  # steps spent getting another view
    # while refuted: its holds in GoalState.refused (its mean, and far cells refuted with it)
    refusals: list[Refusal] = field(default_factory=list)
    hits_at_refusal: int = 0
    # coarse map cells its goal detections covered (``verify.by_cells``, ``verify.rival_ratio``)
    cells: set[tuple[int, int]] = field(default_factory=set)
    cell_total: int = 0  # coarse cells summed over its goal detections (their typical size)
    rivals: int = 0  # as last judged (verification._rivals_of)

    @property
    def hits(self) -> int:
        return len(self.views)

    @property
    def share(self) -> float:
        n = self.hits + self.misses
        return self.hits / n if n else 0.0


def coarse_cells(rows: np.ndarray, cols: np.ndarray, step: int) -> set[tuple[int, int]]:
    """Lattice cells grouped into ``step`` x ``step`` blocks: the same object projected from two
    poses covers different cells of its surface, but mostly the same blocks."""
    rows, cols = np.asarray(rows) // step, np.asarray(cols) // step
    return set(zip(rows.tolist(), cols.tolist(), strict=True))


def distinct_views(views: list[tuple[float, float, float]], baseline_m: float, yaw_deg: float) -> int:
    """Greedy count of poses that differ from every counted one by the baseline or the heading (a
    pose near a counted one in both position and heading is the same view)."""
    kept: list[tuple[float, float, float]] = []
    limit = math.radians(yaw_deg)
    for x, y, yaw in views:
        if any(
            math.hypot(x - kx, y - ky) < baseline_m and abs(math.remainder(yaw - kyaw, 2 * math.pi)) < limit
            for kx, ky, kyaw in kept
        ):
            continue
        kept.append((x, y, yaw))
    return len(kept)
