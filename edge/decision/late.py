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

``LateAnswers`` is the agent's side of it: the decision still waiting for an answer, the one that
arrived this step, and what became of each (applied, or why it was dropped), counted and traced.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from edge.decision.judge import FrontierJudge, JudgeAnswer, LateAnswer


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


class LateAnswers:
    """Late answers for one agent's judge. ``apply``: ``vlm.late_answers`` is "apply" (otherwise
    no decision waits for one, and any that arrives is dropped); ``match_px``: ``vlm.late_match_px``.
    Per step: ``poll`` at its start, ``take`` when exploring, ``unclaimed`` at its end."""

    def __init__(self, judge: FrontierJudge, apply: bool, match_px: float):
        self.judge = judge
        self.apply = apply
        self.match_px = match_px
        self.pending: LatePending | None = None  # the decision still waiting for its answer
        self.arrived: tuple[LateAnswer, LatePending] | None = None  # this step's, not yet taken
        self.counts: Counter[str] = Counter()

    def poll(self, now: float, goal_index: int, trace) -> None:
        """The late answer that arrived for the pending decision, if any (never waits)."""
        self.arrived = self._poll(now, goal_index, trace)

    def _poll(self, now: float, goal_index: int, trace) -> tuple[LateAnswer, LatePending] | None:
        poll = getattr(self.judge, "late_answer", None)
        if poll is None:
            return None
        late = poll(now)
        if late is None:
            return None
        pend = self.pending
        if pend is None or pend.decision_id != late.decision_id:
            self.outcome(trace, late.decision_id, "dropped:not_pending")
            return None
        self.pending = None
        if late.answer is None:
            self.outcome(trace, late.decision_id, f"dropped:{late.status}")
            return None
        if pend.goal_index != goal_index:
            self.outcome(trace, late.decision_id, "dropped:goal_changed")
            return None
        return late, pend

    def take(self) -> tuple[LateAnswer, LatePending] | None:
        """This step's arrival, for the evaluation to apply (once)."""
        late, self.arrived = self.arrived, None
        return late

    def carry(
        self, late: tuple[LateAnswer, LatePending], anchors: np.ndarray, kind: str, trace
    ) -> tuple[JudgeAnswer, list[int]] | None:
        """The arrival re-aligned with this step's frontiers (``carry_over``), or None (dropped)."""
        arrived, pend = late
        carried = None
        if kind == pend.kind:
            carried = carry_over(arrived.answer, pend.anchors, anchors, self.match_px)
        self.outcome(trace, arrived.decision_id, "applied" if carried else "dropped:frontiers_gone")
        return carried

    def track(
        self, why: str, decision_id: int, anchors: np.ndarray, kind: str, goal_index: int, prev, trace
    ) -> None:
        """After asking the judge (``why``: why there is no answer, "" if there is one): a newer
        decision supersedes the pending one; an unanswered one (late) waits for its answer when
        late answers are applied."""
        if why == "no_judge":
            return
        if self.pending is not None:
            self.outcome(trace, self.pending.decision_id, "dropped:superseded")
            self.pending = None
        if why == "late" and self.apply and hasattr(self.judge, "late_answer"):
            self.pending = LatePending(decision_id, anchors.copy(), kind, goal_index, prev)

    def unclaimed(self, trace) -> None:
        """At the end of a step: an arrival the agent did not take (it was not exploring) is dropped."""
        if self.arrived is not None:
            self.outcome(trace, self.arrived[0].decision_id, "dropped:not_exploring")
            self.arrived = None

    def outcome(self, trace, decision: int, outcome: str) -> None:
        self.counts[outcome] += 1
        trace["late_vlm"] = {"decision": decision, "outcome": outcome}
