"""Late judge answers: carry an answer that missed its decision's budget over to the frontiers of
the step it arrived at, when the frontiers it judged still exist.

The judge's probabilities are aligned with the frontiers of the decision it answered. By the time
the answer arrives the agent has moved and the frontiers are extracted afresh: every frontier the
judge saw (probability > 0: the marked ones) must be found again, its anchor within ``radius``
cells of a current anchor (one-to-one, the most probable first); then each current frontier takes
the probability of the judged frontier it re-identifies, and the others get 0 (as unmarked
frontiers do in time); the frontier the gate judged moves with its match. If one of them is gone,
the answer is about a choice that no longer exists and is dropped. The answer completes its
decision: the re-allocation weighs it against the target that decision replaced (the hysteresis
reference), not against the stand-in the decision took on UCB alone for lack of it, so the result
is what waiting would have chosen, one arrival later.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from edge.decision.judge import JudgeAnswer


@dataclass(frozen=True)
class LatePending:
    """A decision the agent asked about and that went unanswered within the budget."""

    decision_id: int
    anchors: np.ndarray  # (n, 2) lattice cells of the frontiers the judge was asked about
    kind: str  # "frontier" or "revisit"
    goal_index: int
    prev: tuple[int, int] | None = None  # the target the decision replaced (hysteresis reference)


def carry_over(
    answer: JudgeAnswer, judged: np.ndarray, current: np.ndarray, radius: float
) -> tuple[JudgeAnswer, list[int]] | None:
    """The answer re-aligned with ``current`` anchors and, per judged frontier with p > 0, the
    current index it matched; None when one of them has no current frontier within ``radius``."""
    p = np.asarray(answer.p_vlm, dtype=np.float64)
    if len(p) != len(judged):
        raise ValueError(f"late answer for {len(p)} frontiers, the decision had {len(judged)}")
    out = np.zeros(len(current))
    taken = np.zeros(len(current), dtype=bool)
    matched: list[int] = []
    judged_now = None
    for j in sorted(np.flatnonzero(p > 0), key=lambda j: (-p[j], j)):
        if len(current) == 0:
            return None
        d = np.hypot(current[:, 0] - judged[j, 0], current[:, 1] - judged[j, 1])
        d[taken] = np.inf
        k = int(np.argmin(d))
        if not d[k] <= radius:
            return None
        taken[k] = True
        out[k] = p[j]
        matched.append(k)
        if j == answer.judged:
            judged_now = k
    carried = JudgeAnswer(
        answer.decision_id, tuple(float(v) for v in out), answer.gate, answer.source, judged_now
    )
    return carried, matched
