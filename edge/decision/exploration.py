"""Exploration: choose a frontier and follow the plan to it.

Every ``allocator.reeval_interval_steps`` steps (or when the target is reached, vanished,
unreachable or given up) frontiers are extracted in a window around the agent
(``decision.frontier_window_m``, within the explored bounding box; retried on the whole explored
area when the window has none), scored (UCB ⊕ the judge's answer, ``scoring``) and allocated with
the peers' targets (``allocator``). When nothing unknown is left, the free space this goal has not
seen is toured instead ("revisit"). Collision marks that cut the agent off from every frontier are
forgotten (they are guesses). A judge's answer that arrives after its decision's budget
(``vlm.late_answers: apply``, ``late``) re-scores and re-allocates at the step it arrives.

``explore`` returns None when nothing is left to explore (stopping decides what then).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

import numpy as np

from edge.decision.actions import Action
from edge.decision.allocator import allocate, reidentify
from edge.decision.frontiers import Frontier, extract_frontiers, frontier_mask
from edge.decision.late import LateAnswers
from edge.decision.motion import Motion
from edge.decision.questions import Questions
from edge.decision.scoring import score_frontiers
from edge.decision.shared_map import MapCrop, SharedMap
from edge.decision.state import Cell, GoalState, Observation, Target, mark_seen, point
from edge.mapping.mapper import MappingReport
from edge.mapping.tiles import Rect, grow, intersect

if TYPE_CHECKING:  # the config only as a type: at run time, geometry, mapping and decision alone
    from edge.config.schema import EdgeConfig


class Exploration:
    """``questions``: the agent's judge (shared with stopping); ``late``: its late answers. In the
    calls below ``frame`` is the last mapped frame (``Mapper.last_frame``: its visible cells start
    a fresh revisit tour) and ``report`` the last mapping report (the labels the detector saw, told
    to the judge)."""

    def __init__(self, cfg: EdgeConfig, grid, motion: Motion, questions: Questions, late: LateAnswers):
        self.cfg = cfg
        self.grid = grid
        self.motion = motion
        self.questions = questions
        self.late = late  # polled by the agent at the start of every step (``LateAnswers``)
        self.frontier_half = max(1, round(cfg.decision.frontier_window_m / 2 / cfg.map.resolution_m))

    def explore(
        self,
        st: GoalState,
        obs: Observation,
        start: Cell,
        shared: SharedMap,
        peer_targets,
        trace,
        *,
        blocked: bool,
        frame=None,
        report: MappingReport | None = None,
    ) -> Action | None:
        """Towards the target frontier (re-evaluated when due); None: nothing to explore."""
        trace["mode"] = "explore"
        for _ in range(2):  # at most one immediate re-evaluation when the target fails
            due = self.eval_due(st, shared)
            late = self.late.take()
            if due is not None or late is not None:
                self.evaluate(st, start, obs, shared, peer_targets, due, trace, late, frame, report)
            if st.target is None:
                trace["nothing_to_explore"] = True
                return None
            cell = st.target.cell

            def goal_mask(crop: MapCrop, cell=cell) -> np.ndarray:
                g = np.zeros(crop.grid.shape, dtype=bool)
                g[crop.local(cell)] = True
                return g

            key = b"target" + bytes(str(cell), "ascii")
            plan = self.motion.plan(start, point(cell), goal_mask, key, shared, st.session.steps, trace)
            if plan.reached:
                if st.target.kind == "frontier":
                    # Still a frontier once the agent stands on it: what lies behind cannot be
                    # seen from here (occluded), so it is not chosen again for this goal.
                    st.exhausted.append(st.target.cell)
                st.force_eval = "target reached"
            elif not plan.reachable or plan.stg is None:
                st.blacklist.append(st.target.cell)
                st.force_eval = "target unreachable"
            elif blocked and plan.distance_cells * self.cfg.map.resolution_m <= self.cfg.nav.forward_m:
                # Minimal fix (issue 14): a FORWARD that did not move with the target closer than
                # one step marks the obstacle beyond the target, so the plan would not change and
                # the agent would repeat the blocked motion forever.
                st.blacklist.append(st.target.cell)
                st.force_eval = "target blocked"
            else:
                return self.motion.move(obs.pose, plan, shared, trace)
            st.target = None
        return Action.TURN_LEFT  # two targets failed in one step: look around, decide next step

    def eval_due(self, st: GoalState, shared: SharedMap) -> str | None:
        """Why the frontiers are to be evaluated afresh now, or None."""
        if st.force_eval is not None:
            return st.force_eval
        if st.target is None or st.target.kind not in ("frontier", "revisit"):
            return "no target"
        if (
            st.last_eval is None
            or st.session.steps - st.last_eval >= self.cfg.allocator.reeval_interval_steps
        ):
            return "interval"
        r = self.cfg.allocator.reidentify_radius_px
        win = grow(point(st.target.cell), r)
        crop = shared.crop(win)
        if st.target.kind == "revisit":
            seen = st.seen.read(win)["on"]
            free, unknown = crop.free & seen, crop.free & ~seen
        else:
            free, unknown = crop.free, crop.unknown
        if not frontier_mask(free, unknown).any():
            return "target vanished"
        return None

    def evaluate(
        self,
        st: GoalState,
        start: Cell,
        obs: Observation,
        shared: SharedMap,
        peer_targets,
        due: str | None,
        trace,
        late=None,
        frame=None,
        report: MappingReport | None = None,
    ) -> None:
        """Extract, score and allocate. ``due``: why an evaluation is due (None: only ``late``, an
        answer that arrived after its decision's budget, is to be applied: re-score and
        re-allocate now, keeping the evaluation schedule; nothing changes if it is dropped)."""
        cfg = self.cfg
        region = self.motion.region(shared, point(start))
        window = intersect(grow(point(start), self.frontier_half), region)
        crop, frontiers, kind = self.find_frontiers(st, start, shared, window, frame, trace)
        if not frontiers and window != region:
            crop, frontiers, kind = self.find_frontiers(st, start, shared, region, frame, trace)
            window = region
        anchors = np.array([f.anchor for f in frontiers], dtype=np.float64).reshape(-1, 2)
        carried = None if late is None else self.late.carry(late, anchors, kind, trace)
        if carried is None and due is None:
            return  # a dropped late answer: the target and the schedule stay
        if due is not None:
            st.force_eval = None
            st.last_eval = st.session.steps
        ev: dict[str, Any] = {"due": due or "late answer", "n_frontiers": len(frontiers), "kind": kind}
        if window != region:
            ev["window"] = list(window)
        trace["eval"] = ev
        prev = st.target.cell if st.target is not None and st.target.kind == kind else None
        if not frontiers:
            st.target = None
            return
        if cfg.decision.policy == "nearest_frontier":
            k = int(np.argmin([f.distance_cells for f in frontiers]))
            ev.update(policy="nearest_frontier", frontiers=[frontier_record(f) for f in frontiers], choice=k)
            st.target = Target(frontiers[k].anchor, kind, -frontiers[k].distance_cells)
            return
        if carried is not None:
            prev = late[1].prev if late[1].prev is not None and late[1].kind == kind else None
            answer, why = carried[0], ""
            detail = {**(late[0].detail or {}), "marked": carried[1]}
            ev["late"] = {
                "decision": late[0].decision_id,
                "p_vlm": list(answer.p_vlm),
                "matched": carried[1],
                "prev": None if prev is None else list(prev),
            }
        else:
            answer, why = self.ask_judge(st, obs, frontiers, crop, report)
            detail = self.questions.detail() if why != "no_judge" else None
            self.late.track(why, self.questions.decisions, anchors, kind, st.goal_index, prev, trace)
        scores = score_frontiers(
            frontiers, answer, cfg.bvm, cfg.scoring, why, resolution_m=cfg.map.resolution_m
        )
        if detail:
            ev["vlm"] = detail
        alloc = allocate(scores.s, anchors, list(peer_targets), prev, cfg.allocator)
        ev.update(
            policy="anygoal",
            scoring=scores.source,
            gate=scores.gate,
            gate_open=scores.gate_open,
            peers=[list(p) for p in peer_targets],
            frontiers=[
                {
                    **frontier_record(f),
                    "ucb": float(scores.ucb[i]),
                    "ucb_norm": float(scores.ucb_norm[i]),
                    "p_vlm": float(scores.p_vlm[i]),
                    "s": float(scores.s[i]),
                    "s_alloc": float(alloc.adjusted[i]),
                }
                for i, f in enumerate(frontiers)
            ],
            choice=alloc.index,
            held=alloc.held,
            reason=alloc.reason,
        )
        st.target = Target(frontiers[alloc.index].anchor, kind, float(alloc.adjusted[alloc.index]))

    def find_frontiers(self, st: GoalState, start: Cell, shared: SharedMap, rect: Rect, frame, trace):
        """Frontiers in ``rect`` (anchors in lattice cells): unknown ones, else (revisit) free
        space this goal has not seen. Returns (crop, frontiers, kind)."""
        motion = self.motion
        crop = shared.crop(rect)
        f = 1 if motion.fits(rect) else self.cfg.fmm.coarse_factor  # a large window: coarse reach
        reach = motion.reach(crop, start, f)
        if np.isfinite(reach).sum() < 100 and motion.has_marks():
            motion.forget_marks_near(start, 1.0)
            reach = motion.reach(crop, start, f)
            trace["unstuck"] = "collision marks around the agent forgotten"
        kind = "frontier"
        frontiers = self.frontiers(st, crop.free, crop.unknown, reach, crop, "frontier")
        if not frontiers and motion.has_marks() and "unstuck" not in trace:
            # Collision marks are guesses (a blocked FORWARD marks the cells ahead, wherever the
            # contact was): when they cut the agent off from every frontier, they go.
            cut = self.frontiers(st, crop.free, crop.unknown, np.full_like(reach, 1e6), crop, "frontier")
            if cut:
                motion.forget_marks_near(start, 2.0)
                reach = motion.reach(crop, start, f)
                frontiers = self.frontiers(st, crop.free, crop.unknown, reach, crop, "frontier")
                trace["unstuck"] = "collision marks cutting the agent off from every frontier forgotten"
        if not frontiers and self.cfg.decision.revisit:
            # Nothing unknown is left: the goal may still be somewhere not looked at since it was
            # given (the maps persist, the goal evidence does not). Tour the free space this goal has
            # not seen; when that is exhausted too, start a fresh tour from here.
            kind = "revisit"
            seen = st.seen.read(rect)["on"]
            frontiers = self.frontiers(st, crop.free & seen, crop.free & ~seen, reach, crop, kind)
            if not frontiers:
                st.seen.clear()
                mark_seen(st, frame)
                seen = st.seen.read(rect)["on"]
                frontiers = self.frontiers(st, crop.free & seen, crop.free & ~seen, reach, crop, kind)
        return crop, frontiers, kind

    def frontiers(self, st: GoalState, free, unknown, reach, crop: MapCrop, kind: str) -> list[Frontier]:
        """The frontiers of ``crop`` the agent can reach, but for those it stands on and (within
        the re-identification radius) this goal's blacklisted and, for unknown ones, exhausted."""
        cfg = self.cfg
        found = extract_frontiers(
            free,
            unknown,
            reach,
            crop.mu,
            crop.var,
            cfg.nav.min_frontier_cells,
            cfg.nav.frontier_spacing_m / cfg.map.resolution_m,
            cfg.decision.frontier_stat_radius_px,
        )
        r0, c0 = crop.grid.row0, crop.grid.col0
        found = [dataclasses.replace(f, anchor=(f.anchor[0] + r0, f.anchor[1] + c0)) for f in found]
        skip = st.blacklist + (st.exhausted if kind == "frontier" else [])
        black = np.array(skip).reshape(-1, 2)
        return [
            f
            for f in found
            if f.distance_cells > cfg.fmm.stop_threshold_cells  # one the agent stands on is reached at once
            and reidentify(black, f.anchor, cfg.allocator.reidentify_radius_px) is None
        ]

    def ask_judge(self, st: GoalState, obs: Observation, frontiers: list[Frontier], crop: MapCrop, report):
        """(answer or None, why there is none). The judge returns within its own budget."""
        if self.questions.none:
            return None, "no_judge"
        xs, ys = self.grid.lattice_to_world(
            [f.anchor[0] for f in frontiers], [f.anchor[1] for f in frontiers]
        )
        occupancy = np.where(self.motion.obstacles(crop), 1, np.where(crop.explored, 0, -1)).astype(np.int8)
        labels = () if report is None else tuple(d.label for d, p in report.others if p.accepted and d.label)
        request = self.questions.request(
            st,
            obs,
            frontiers,
            zip(map(float, xs), map(float, ys), strict=True),
            occupancy=occupancy,
            grid=crop.grid,
            detections=labels,
        )
        answer = self.questions.ask(request)
        if answer is None:
            return None, self.questions.status()
        if answer.decision_id != request.decision_id:
            return None, "stale"  # an answer to an earlier decision is never applied to this one
        return answer, ""


def frontier_record(f: Frontier) -> dict[str, Any]:
    return {"anchor": list(f.anchor), "size": f.size, "mu": f.mu, "var": f.var, "dist": f.distance_cells}
