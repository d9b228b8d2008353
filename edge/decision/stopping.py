"""Stopping: when a STOP is proposed, whether DistGate lets it through, and whether the judge
confirms it (``vlm.confirm_stops``).

A STOP is proposed within the stop distance of a goal candidate (``at_goal``) or when nothing is
left to explore (``nothing_left``). DistGate (``stop_gate``) allows it from the candidate's
distance and the best match score of this goal's sightings near the agent; a refused stop sends
``stop_gate.rejected_action`` instead. Then, with ``vlm.confirm_stops``, the judge is asked whether
the candidate is the goal: no answer stops as without the check, and so does a goal with less than
``vlm.confirm_min_budget_left`` of its budget left; with ``vlm.confirm_prior`` the Yes is weighed by
what the detector saw of the candidate (``stop_evidence``); a No holds the spot off for
``vlm.confirm_hold_steps`` (``confirm``) and re-plans; with ``vlm.confirm_second_look`` the first No
at a spot closes in instead (``Closer``) and asks once more, and only a second No there holds it.
With ``verify.enabled`` a STOP DistGate allows must first be backed by the candidate's views
(``verification``): short of views the agent closes in for another look (``Closer``), a refuted
candidate is held off until new evidence.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from edge.decision.actions import Action
from edge.decision.confirm import Refusal, away_from
from edge.decision.questions import Questions
from edge.decision.state import GoalState, Observation
from edge.decision.stop_evidence import features, posterior, within
from edge.decision.stop_gate import check_stop
from edge.decision.verification import Verification
from edge.geometry.transforms import Pose2D
from edge.mapping.goal_projector import nearest_cell

if TYPE_CHECKING:  # the config only as a type: at run time, geometry, mapping and decision alone
    from edge.config.schema import EdgeConfig

Near = tuple[float, float, float]  # a candidate's (x, y) and its distance from the agent


@dataclass(frozen=True)
class Closer:
    """The candidate needs another view before a STOP: close in on it."""

    near: Near


class Stopping:
    """``questions``: the agent's judge (shared with exploration); ``replan`` drops the planner's
    cached distance field after a refusal. ``seen_from`` in the calls below is the pose of the last
    mapped observation (None before any): the sightings near it weigh DistGate."""

    def __init__(self, cfg: EdgeConfig, grid, questions: Questions, replan: Callable[[], None]):
        self.cfg = cfg
        self.grid = grid
        self.questions = questions
        self.replan = replan
        # stop confirmations: confirmed, refused, asked_again, unanswered, skipped
        self.counts: Counter[str] = Counter()
        self.verification = Verification(cfg.verify, grid, cfg.vlm.confirm_radius_m)

    def at_goal(
        self, st: GoalState, obs: Observation, seen_from: Pose2D | None, near: Near, trace, own: bool = True
    ) -> Action | Closer | None:
        """Within the stop distance of the nearest candidate ``near``: STOP, DistGate's rejected
        action, ``Closer`` (another view first), or None when the candidate was refuted or the judge
        refused the stop (explore, or drive to another candidate). ``own``: the candidate is on the
        agent's own goal evidence, not only a peer's."""
        action = self.propose(st, seen_from, trace, trace["proj_dist"])
        if action != Action.STOP:
            return action
        if self.cfg.verify.enabled:
            verdict = self.verification.verdict(st, near[0], near[1], own)
            trace["verify"] = {
                **verdict.record(self.cfg.verify),
                "candidate": [round(near[0], 3), round(near[1], 3)],
            }
            if verdict.reason == "more_views":
                return Closer(near)
            if not verdict.ok:
                self.held_off(st, "stop refuted")
                return None
        answer = self.confirm(st, obs, near, trace)
        if answer == "again":
            return Closer(near)
        return action if answer == "yes" else None

    def held_off(self, st: GoalState, why: str) -> None:
        st.target = None
        st.force_eval = why
        self.replan()

    def nothing_left(self, st: GoalState, obs: Observation, seen_from: Pose2D | None, cands, trace) -> Action:
        """Nothing left to explore: STOP subject to DistGate and, near a candidate (``cands``, the
        lattice cells the agent may drive to), to the judge's Yes like any other stop (never a
        second question in a step that was just refused)."""
        pose = obs.pose
        near = nearest_cell(cands, self.grid, pose.x, pose.y)
        trace["proj_dist"] = None if near is None else near[2]
        action = self.propose(st, seen_from, trace, trace["proj_dist"])
        if action != Action.STOP or near is None:
            return action
        if "confirm" in trace or self.confirm(st, obs, near, trace) != "yes":
            return self.rejected_action()
        return action

    def rejected_action(self) -> Action:
        return Action.FORWARD if self.cfg.stop_gate.rejected_action == "forward" else Action.TURN_LEFT

    def propose(self, st: GoalState, seen_from: Pose2D | None, trace, proj_dist: float | None) -> Action:
        """DistGate on a STOP at ``proj_dist`` from the candidate."""
        gate = check_stop(
            proj_dist, self.cfg.stop_gate, self.match_near(st, seen_from), self.cfg.perception.match_threshold
        )
        trace["stop_gate"] = {"allowed": gate.allowed, "reason": gate.reason}
        if gate.allowed:
            return Action.STOP
        return self.rejected_action()

    def match_near(self, st: GoalState, seen_from: Pose2D | None) -> float | None:
        """Best match score of this goal's accepted detections within the stop-gate distance."""
        p, limit = seen_from, self.cfg.stop_gate.max_stop_distance_m
        if p is None:
            return None
        matches = [s.match for s in within(st.sightings, p.x, p.y, limit) if s.match is not None]
        return max(matches) if matches else None

    def confirm(self, st: GoalState, obs: Observation, near: Near, trace) -> str:
        """Ask the judge whether the candidate about to be stopped at is the goal (see above): "yes"
        (stop; also without an answer), "no" (held off), or "again" (``vlm.confirm_second_look``:
        the first No at this spot, so close in and ask once more)."""
        v = self.cfg.vlm
        if not v.confirm_stops or self.questions.none:
            return "yes"
        steps_left = st.session.max_steps - st.session.steps
        if steps_left < v.confirm_min_budget_left * st.session.max_steps:
            trace["confirm"] = {"xy": [near[0], near[1]], "outcome": "skipped", "steps_left": steps_left}
            self.counts["skipped"] += 1
            return "yes"
        request = self.questions.request(st, obs, (), [(near[0], near[1])], purpose="confirm")
        answer = self.questions.ask(request)
        rec: dict[str, Any] = {"decision": self.questions.decisions, "xy": [near[0], near[1]]}
        trace["confirm"] = rec
        if answer is None or answer.decision_id != request.decision_id or answer.gate is None:
            if answer is None:
                rec["status"] = self.questions.status()
            else:
                rec["status"] = "stale" if answer.decision_id != request.decision_id else "no_gate"
            rec["outcome"] = "unanswered"
            self.counts["unanswered"] += 1
            return "yes"
        rec["p_yes"] = answer.gate
        f = features(st.sightings, near[0], near[1], v.confirm_radius_m)
        rec["evidence"] = list(f)  # logged either way: what calibration.gate fits the prior from
        if any(v.confirm_prior):  # the detector's evidence on this candidate weighs the Yes
            rec["posterior"] = posterior(answer.gate, f, v.confirm_prior)
            ok = rec["posterior"] >= v.confirm_threshold
        else:
            ok = answer.gate >= v.confirm_threshold
        if (
            not ok
            and v.confirm_second_look
            and bool(away_from(near[0], near[1], st.asked_again, v.confirm_radius_m))
        ):
            st.asked_again.append((near[0], near[1]))
            rec["outcome"] = "asked_again"
            self.counts["asked_again"] += 1
            return "again"
        rec["outcome"] = "confirmed" if ok else "refused"
        self.counts[rec["outcome"]] += 1
        if not ok:
            st.refused.append(Refusal(near[0], near[1], st.session.steps + 1 + v.confirm_hold_steps))
            self.held_off(st, "stop refused")
        return "yes" if ok else "no"
