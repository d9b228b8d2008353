"""Percentile-bootstrap intervals for subtask SR and SPL, resampling whole episodes.

The subtasks of one episode share a scene, a start and the map built so far, so they are not independent
draws: the unit of resampling is the episode with all its subtasks (GOAT-Bench draws episodes, not
subtasks). Each statistic is a ratio over the drawn episodes, successes (or SPL) summed / subtasks
counted, so a long episode weighs what it weighs in the point estimate. The seeds of one row are
independent runs: each is resampled within itself and the draws are pooled. Two rows that ran the same
episodes seed for seed are compared on the same draws (paired), which removes the episodes' own
difficulty from the difference.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

METRICS = ("sr", "spl")
RESAMPLES = 2000
SEED = 0
LEVEL = 0.95


@dataclass(frozen=True)
class Episode:
    """One episode's subtasks, summed: ``n`` subtasks, ``success`` of them succeeded, ``spl`` their SPL."""

    key: tuple[str, str]  # (scene_id, episode_id)
    n: int
    success: float
    spl: float


Seed = Sequence[Episode]  # one run directory, episodes sorted by key
Row = Sequence[Seed]  # one row of a table: one or more seeds


@dataclass(frozen=True)
class Interval:
    point: float
    lo: float
    hi: float

    def __str__(self) -> str:
        return f"{self.point:.3f} [{self.lo:.3f}, {self.hi:.3f}]"


def _columns(seed: Seed) -> np.ndarray:
    """(3, episodes): subtasks, successes, SPL sums."""
    if not seed:
        raise ValueError("a seed with no episodes has no rate")
    return np.array([[e.n for e in seed], [e.success for e in seed], [e.spl for e in seed]], float)


def point(row: Row) -> dict[str, float]:
    """Successes and SPL over every subtask of every seed."""
    total = sum(_columns(s).sum(axis=1) for s in row)
    return {"sr": total[1] / total[0], "spl": total[2] / total[0]}


def draws(row: Row, rng: np.random.Generator, resamples: int) -> list[np.ndarray]:
    """Per seed, a (resamples, episodes) matrix of episode indices drawn with replacement."""
    return [rng.integers(0, len(s), size=(resamples, len(s))) for s in row]


def resampled(row: Row, idx: list[np.ndarray]) -> dict[str, np.ndarray]:
    """The statistic on each resample: the drawn episodes of every seed pooled."""
    total = sum(_columns(s)[:, i].sum(axis=2) for s, i in zip(row, idx, strict=True))  # (3, resamples)
    return {"sr": total[1] / total[0], "spl": total[2] / total[0]}


def _interval(point_value: float, values: np.ndarray, level: float) -> Interval:
    lo, hi = np.quantile(values, [(1 - level) / 2, (1 + level) / 2])
    return Interval(float(point_value), float(lo), float(hi))


def row_intervals(
    row: Row, resamples: int = RESAMPLES, seed: int = SEED, level: float = LEVEL
) -> dict[str, Interval]:
    """SR and SPL of ``row`` with their percentile intervals (a fresh generator: a row's interval does
    not depend on which other rows are printed)."""
    stats = resampled(row, draws(row, np.random.default_rng(seed), resamples))
    p = point(row)
    return {m: _interval(p[m], stats[m], level) for m in METRICS}


def same_episodes(a: Row, b: Row) -> bool:
    """Paired: as many seeds, and seed k of each ran the same episodes."""
    return len(a) == len(b) and all(
        [e.key for e in sa] == [e.key for e in sb] for sa, sb in zip(a, b, strict=False)
    )


def difference_intervals(
    a: Row, b: Row, resamples: int = RESAMPLES, seed: int = SEED, level: float = LEVEL
) -> tuple[dict[str, Interval], bool]:
    """a - b for SR and SPL with intervals, and whether the bootstrap was paired (the same episode draws
    for both rows) or not (each row drawn on its own)."""
    rng = np.random.default_rng(seed)
    paired = same_episodes(a, b)
    idx_a = draws(a, rng, resamples)
    idx_b = idx_a if paired else draws(b, rng, resamples)
    sa, sb = resampled(a, idx_a), resampled(b, idx_b)
    pa, pb = point(a), point(b)
    return {m: _interval(pa[m] - pb[m], sa[m] - sb[m], level) for m in METRICS}, paired
