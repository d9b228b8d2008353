"""Frontier scores: UCB on the value map (Eq. 2), blended with the judge (Eq. 3), and the is-worth gate.

Four departures from the paper, all off by default (``scoring.gate_veto: all``,
``scoring.p_vlm_scale: raw``, ``scoring.distance_weight: 0``, ``scoring.per_metre_m: 0``): the gate
asks whether the direction in view is worth pursuing, so a closed gate can veto that frontier only
(``judged``) instead of discarding the whole frontier choice; Eq. 3 blends a min-max normalised UCB
term, spread over [0, 1], with a raw softmax whose top letters differ by a few tenths, so at w = 0.5
the UCB term decides most choices; ``minmax`` puts the judge's ranking on the same scale, which makes
w the weight it claims to be; and a path-distance term makes a far frontier pay for the walk, which
the UCB ranking alone ignores (nearest-frontier exploration beat it without one); it scales scores
down so they stay non-negative for the allocator's multiplicative penalty and hysteresis;
``per_metre_m`` instead scores a frontier's worth per metre walked (``per_metre``), keeping UCB's
ratios.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from edge.config.schema import BVMConfig, ScoringConfig
from edge.decision.frontiers import Frontier
from edge.decision.judge import JudgeAnswer
from edge.mapping.value_map import ucb


@dataclass(frozen=True)
class Scores:
    ucb: np.ndarray
    ucb_norm: np.ndarray
    p_vlm: np.ndarray
    s: np.ndarray
    gate: float | None
    gate_open: bool | None
    source: str  # "vlm", "vlm_gate_closed", "vlm_judged_vetoed", or "ucb_only:<why>"


def minmax(x: np.ndarray) -> np.ndarray:
    """Min-max normalisation; when all values tie every frontier is equally best (all ones)."""
    if x.size == 0:
        return np.zeros(0)
    lo, hi = float(x.min()), float(x.max())
    if hi - lo <= 1e-12:
        return np.ones_like(x, dtype=np.float64)
    return (x - lo) / (hi - lo)


def rank_scale(p: np.ndarray) -> np.ndarray:
    """Min-max over the frontiers the judge ranked (p > 0): its favourite gets 1, its least favoured
    0; one ranked frontier, or ties, get 1; unranked and vetoed frontiers stay at 0."""
    ranked = p > 0.0
    if not ranked.any():
        return p
    out = np.zeros_like(p)
    out[ranked] = minmax(p[ranked])
    return out


def per_metre(u: np.ndarray, path_m: np.ndarray, d0_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(UCB over its maximum, d0 / (d0 + path)): a frontier's worth per metre walked. Min-max would
    give the least of two near-tied frontiers 0 and so send the robot past it to a far one."""
    top = float(u.max()) if u.size else 0.0
    un = u / top if top > 1e-12 else np.ones_like(u)
    return un, d0_m / (d0_m + np.maximum(path_m, 0.0))


def score_frontiers(
    frontiers: list[Frontier],
    answer: JudgeAnswer | None,
    bvm: BVMConfig,
    cfg: ScoringConfig,
    why_no_answer: str = "no_judge",
    *,
    resolution_m: float,
) -> Scores:
    u = ucb([f.mu for f in frontiers], [f.var for f in frontiers], bvm.beta)  # float64, whatever the stats
    un = minmax(u)
    if cfg.per_metre_m > 0.0:
        path_m = np.array([f.distance_cells for f in frontiers], dtype=np.float64) * resolution_m
        un, near = per_metre(u, path_m, cfg.per_metre_m)
    elif cfg.distance_weight == 0.0:
        near = np.ones_like(u)  # exactly the paper's scores (minmax of ties is all ones)
    else:
        d = minmax(np.array([f.distance_cells for f in frontiers], dtype=np.float64))
        near = 1.0 - cfg.distance_weight * d  # ties (one frontier): a uniform factor
    if answer is None:
        return Scores(u, un, np.zeros_like(u), un * near, None, None, f"ucb_only:{why_no_answer}")
    if len(answer.p_vlm) != len(frontiers):
        raise ValueError(
            f"judge answered for {len(answer.p_vlm)} frontiers, the decision had {len(frontiers)}"
        )
    p = np.asarray(answer.p_vlm, dtype=np.float64)
    gate_open = True if answer.gate is None else answer.gate >= cfg.gate_threshold
    source = "vlm"
    if not gate_open:
        if cfg.gate_veto == "judged" and answer.judged is not None:
            p = p.copy()
            p[answer.judged] = 0.0
            source = "vlm_judged_vetoed"
        else:
            p = np.zeros_like(p)
            source = "vlm_gate_closed"
    if cfg.p_vlm_scale == "minmax":
        p = rank_scale(p)
    s = ((1.0 - cfg.w) * p + cfg.w * un) * near
    return Scores(u, un, p, s, answer.gate, gate_open, source)
