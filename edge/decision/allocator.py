"""Decentralized sequential-greedy frontier allocation (Eq. 4) with commitment hysteresis.

Every agent runs this on the same shared map with the peers' current targets; agents earlier in
the fixed order (j < i) penalise the frontiers near their targets. No central controller: agent
i needs only its own scores and the targets its predecessors announced.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from edge.config.schema import AllocatorConfig


def separation_factors(
    anchors: np.ndarray, peer_targets: list[tuple[int, int]], cfg: AllocatorConfig
) -> np.ndarray:
    """prod_j phi(d(f, f_j*)): ``separation_penalty`` per peer target closer than ``separation_px``."""
    factors = np.ones(len(anchors))
    for pr, pc in peer_targets:
        d = np.hypot(anchors[:, 0] - pr, anchors[:, 1] - pc)
        factors *= np.where(d < cfg.separation_px, cfg.separation_penalty, 1.0)
    return factors


@dataclass(frozen=True)
class Allocation:
    index: int  # chosen frontier
    adjusted: np.ndarray  # s(f) * prod phi
    held: bool  # the previous target was kept
    reason: str


def reidentify(anchors: np.ndarray, prev: tuple[int, int] | None, radius_px: float) -> int | None:
    """The frontier that is the previous target: the nearest anchor within ``radius_px``."""
    if prev is None or len(anchors) == 0:
        return None
    d = np.hypot(anchors[:, 0] - prev[0], anchors[:, 1] - prev[1])
    k = int(np.argmin(d))
    return k if d[k] <= radius_px else None


def allocate(
    scores: np.ndarray,
    anchors: np.ndarray,
    peer_targets: list[tuple[int, int]],
    prev_target: tuple[int, int] | None,
    cfg: AllocatorConfig,
) -> Allocation:
    """Agent i's pick: argmax of the penalised score, switching from its previous target only
    when the new one scores at least ``hysteresis`` times as much (both penalised the same way)."""
    adjusted = scores * separation_factors(anchors, peer_targets, cfg)
    best = int(np.argmax(adjusted))  # first maximum: ties go to the lower index, deterministically
    prev = reidentify(anchors, prev_target, cfg.reidentify_radius_px)
    if prev is None:
        why = "no previous target" if prev_target is None else "previous target vanished"
        return Allocation(best, adjusted, False, why)
    if best == prev:
        return Allocation(prev, adjusted, True, "previous target is still the best")
    if adjusted[best] >= cfg.hysteresis * adjusted[prev]:
        return Allocation(
            best,
            adjusted,
            False,
            f"switched: {adjusted[best]:.4f} >= {cfg.hysteresis} x {adjusted[prev]:.4f}",
        )
    return Allocation(
        prev, adjusted, True, f"held: {adjusted[best]:.4f} < {cfg.hysteresis} x {adjusted[prev]:.4f}"
    )
