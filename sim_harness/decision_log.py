"""What a run logs for calibration, with the simulator's ground truth beside it (never fed back).

Per run directory:
- ``decisions.jsonl``: one line per frontier decision of every agent: pose, frontiers (map-frame
  position, the judge's probability, UCB, score, the value map's mean and variance averaged
  over the disk of ``frontier_stat_radius_px`` at the anchor, and ``path_m``, the reach
  field's geodesic distance: unknown cells counted free, block-quantised on a coarse field),
  the gate score and threshold, the marked
  frontiers and the one the gate judged (the marked frontier nearest the heading), the choice,
  the answer status; and ``truth``: the geodesic distance to the goal from each frontier and
  from the robot.
- ``confirms.jsonl`` (``vlm.confirm_stops``): one line per stop confirmation: where, P(Yes),
  the threshold, the outcome (confirmed, refused, asked_again, unanswered), and ``truth``: the
  candidate's distance to the nearest goal instance and, when on one, whether it was in plain
  sight from the robot (``in_sight``, the simulated judge's truth).
- ``detections.jsonl``: one line per goal detection on detector steps: confidence, label, the
  projector's verdict, where its projection landed (projected even below the confidence
  threshold, so a threshold can be tuned from the log), and ``truth``: its distance to the
  nearest goal instance, and how many of its mask's pixels lie on a goal instance (``goal_px``).
- ``funnel.jsonl``: one line per subtask, the steps the goal was in view (truth) and the runtime's
  stop proposals, holds and end (``funnel_log``), what ``python -m sim_harness explain`` reads.

The same object tells the simulated VLM the current subtask's ground truth (``begin_subtask``),
and sums up how many decisions got an answer (``summary``).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections import Counter
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from calibration.labels import asked_on_goal, landed_on_goal
from calibration.readers import detection_record
from edge.config.schema import EdgeConfig
from edge.mapping.goal_projector import check_detection
from edge.vlm.markers import judged_frontier
from sim_harness.funnel_log import SubtaskTrack, mask_goal_pixels
from sim_harness.sim_vlm import SubtaskTruth

ANSWERED = ("vlm", "vlm_gate_closed", "vlm_judged_vetoed")
LOGS = ("decisions", "detections", "confirms", "funnel")  # NAME.jsonl in the run directory, in episode order
LOG_FILES = (*(f"{n}.jsonl" for n in LOGS), "sim_vlm_counts.jsonl")  # what resume and merge reorder


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def geodesic_near(backend, field, x: float, y: float, reach_m: float = 0.3) -> float:
    """Geodesic distance to the goal from (x, y), or from the nearest navigable point within
    ``reach_m`` plus the way there: a frontier anchor on the runtime's map can sit closer to a wall
    than the simulator's robot-radius clearance allows."""
    d = backend.geodesic(field, x, y)
    if math.isfinite(d):
        return d
    for r in np.arange(0.05, reach_m + 1e-9, 0.05):
        angles = np.arange(16) * math.pi / 8
        ring = [backend.geodesic(field, x + r * math.cos(a), y + r * math.sin(a)) for a in angles]
        if any(math.isfinite(v) for v in ring):
            return min(ring) + float(r)
    return math.inf


def instance_distance(backend, instances):
    """(x, y) -> Euclidean metres to the nearest of the goal's instances (inf without any)."""
    return lambda x, y: min((backend.distance_to_instance(x, y, g) for g in instances), default=math.inf)


def instance_in_sight(backend, instances):
    """(pose, x, y) -> whether an instance within ON_GOAL_M of (x, y) is in plain sight from the
    camera at pose: the simulated VLM's stop confirmation truth. None for a backend that cannot
    test sight from an arbitrary pose (Habitat's ray cast starts at the agent's sensor): distance
    alone there."""
    if not hasattr(backend, "sees_instance_from"):
        return None

    def in_sight(pose, x: float, y: float) -> bool:
        near = (g for g in instances if landed_on_goal(backend.distance_to_instance(x, y, g)))
        return any(backend.sees_instance_from(pose, g) for g in near)

    return in_sight


def room_lookup(scene):
    """(x, y) -> the name of the scene room containing the point, or None."""
    if scene is None or not getattr(scene, "rooms", None):
        return None
    polys = [(r.name, r.polygon.astype(np.float32)) for r in scene.rooms]

    def room(x: float, y: float) -> str | None:
        for name, poly in polys:
            if cv2.pointPolygonTest(poly, (float(x), float(y)), False) >= 0:
                return name
        return None

    return room


def _read_jsonl(path: Path) -> list[dict]:
    """The whole lines of a log (a run cut off mid-line leaves a partial last one, skipped)."""
    if not path.exists():
        return []
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


class RunLog:
    def __init__(self, out_dir: Path, cfg: EdgeConfig, vlm=None, keep: set | None = None):
        """``keep``: on a resumed run, the (scene, episode) pairs it skips; their lines stay (and
        count in the summary), those of episodes it runs again go."""
        self.cfg, self.vlm = cfg, vlm
        self.counts: Counter[str] = Counter()
        self.waits: list[float] = []  # how long each decision waited for the judge (vlm.latency_clock)
        kept: dict[str, list[dict]] = {name: [] for name in LOGS}
        if keep is not None:
            for name in kept:
                recs = _read_jsonl(out_dir / f"{name}.jsonl")
                kept[name] = [r for r in recs if (r.get("scene"), r.get("episode")) in keep]
            for rec in kept["decisions"]:
                self._count(
                    rec.get("asked", False), rec.get("status"), rec.get("scoring"), rec.get("vlm_wait_s")
                )
            self.counts["detections"] += len(kept["detections"])
            for rec in kept["confirms"]:
                self._count_confirm(rec)
        self.files: dict[str, Any] = {}
        for name in LOGS:
            self.files[name] = (out_dir / f"{name}.jsonl").open("w", encoding="utf-8")
            for rec in kept[name]:
                self._write(self.files[name], rec)
        self._projector = dataclasses.replace(cfg.projector, confidence_threshold=0.0)
        self._sim = None
        self._position = -1
        self._truth: SubtaskTruth | None = None
        self._subtask = None
        self._track: SubtaskTrack | None = None

    # --- runner hooks --------------------------------------------------------------------------

    def begin_subtask(self, sim, subtask) -> None:
        if sim is not self._sim:
            self._sim, self._position = sim, -1
        self._position += 1
        b = sim.backend
        field = b.view_point_field(subtask.instances)
        self._subtask = subtask
        self._truth = SubtaskTruth(
            self._position,
            subtask.category,
            lambda x, y: geodesic_near(b, field, x, y),
            room_lookup(getattr(b, "scene", None)),
            instance_distance(b, subtask.instances),
            f"{sim.episode.scene_id}/{sim.episode.episode_id}/{self._position}",
            instance_in_sight(b, subtask.instances),
        )
        if self.vlm is not None:
            self.vlm.begin_subtask(self._truth)
        base = {"episode": sim.episode.episode_id, "scene": sim.episode.scene_id, "subtask": self._position}
        self._track = SubtaskTrack(base, subtask, b, self.cfg, sim.n_agents)

    def end_subtask(self, sim, outcome) -> None:
        """The subtask's funnel line (``funnel.jsonl``), with how it ended."""
        if self._track is not None:
            self._write(self.files["funnel"], self._track.record(outcome))
        self._track = None

    def step(self, sim, team, observations, results) -> None:
        base = {
            "episode": sim.episode.episode_id,
            "scene": sim.episode.scene_id,
            "subtask": self._position,
        }
        frames = getattr(sim, "truth_frames", None) or [None] * len(results)
        for i, (agent, obs, res) in enumerate(zip(team.agents, observations, results, strict=True)):
            trace = res.trace or {}
            if self._track is not None:
                step = trace.get("step", sim.ticks)
                self._track.step(i, step, trace, frames[i] if i < len(frames) else None, agent.grid)
            if "late_vlm" in trace:
                self.counts[f"late:{trace['late_vlm']['outcome']}"] += 1
            if "confirm" in trace:
                rec = self._confirm(base, i, trace, obs.pose)
                self._count_confirm(rec)
                self._write(self.files["confirms"], rec)
            ev = trace.get("eval")
            if ev and ev.get("frontiers"):
                # The step's last record of a frontier decision (not a stop confirmation's).
                frontier_recs = [r for r in team.judged[i] if r.get("n_frontiers") != 0]
                judged = frontier_recs[-1] if frontier_recs else None
                self._write(self.files["decisions"], self._decision(base, i, agent, obs, trace, ev, judged))
            if obs.goal_detections:
                frame = frames[i] if i < len(frames) else None
                for rec in self._detections_of(base, i, agent, obs, trace, frame):
                    self._write(self.files["detections"], rec)

    def close(self) -> None:
        for f in self.files.values():
            f.close()

    # --- records -------------------------------------------------------------------------------

    def _decision(self, base, i, agent, obs, trace, ev, judged) -> dict[str, Any]:
        fr = ev["frontiers"]
        xs, ys = agent.grid.cell_to_world([f["anchor"][0] for f in fr], [f["anchor"][1] for f in fr])
        xy = [(float(x), float(y)) for x, y in zip(np.atleast_1d(xs), np.atleast_1d(ys), strict=True)]
        marked = list((ev.get("vlm") or {}).get("marked") or [])
        pose = obs.pose
        answer = (judged or {}).get("answer")
        p_raw = answer["p_vlm"] if answer else None
        late = ev.get("late")
        if late is not None:  # a late answer carried over to this step's frontiers
            p_raw = late["p_vlm"]
        scoring = ev.get("scoring", ev.get("policy"))
        status = (judged or {}).get("status") if judged else None
        wait = (ev.get("vlm") or {}).get("wait_s")
        if late is not None:
            self.counts["late_applied_evals"] += 1
        else:
            self._count(judged is not None, status, scoring, wait)
        t = self._truth
        return {
            **base,
            "goal": trace.get("goal"),
            "category": None if t is None else t.category,
            "agent": i,
            "step": trace.get("step"),
            "pose": [pose.x, pose.y, pose.yaw],
            "kind": ev.get("kind"),
            "due": ev.get("due"),
            "policy": ev.get("policy"),
            "scoring": scoring,
            "asked": judged is not None and late is None,
            "status": status,
            "late_decision": None if late is None else late["decision"],
            "vlm_wait_s": wait,
            "gate": ev.get("gate"),
            "gate_open": ev.get("gate_open"),
            "gate_threshold": self.cfg.scoring.gate_threshold,
            "marked": marked,
            "judged": judged_frontier(pose, xy, marked),
            "choice": ev.get("choice"),
            "frontiers": [
                {
                    "xy": list(xy[k]),
                    "p_vlm": None if p_raw is None else p_raw[k],
                    "ucb_norm": f.get("ucb_norm"),
                    "s": f.get("s"),
                    "mu": f.get("mu"),
                    "var": f.get("var"),
                    "path_m": None if f.get("dist") is None else f["dist"] * agent.grid.resolution,
                }
                for k, f in enumerate(fr)
            ],
            "truth": None
            if t is None
            else {
                "d_goal": [_finite(t.distance(x, y)) for x, y in xy],
                "d_goal_robot": _finite(t.distance(pose.x, pose.y)),
            },
        }

    def _detections_of(self, base, i, agent, obs, trace, truth_frame=None):
        mapper, frame = agent.mapper, agent.mapper.last_frame
        if frame is None:
            return
        threshold = self.cfg.projector.confidence_threshold
        instances = () if self._subtask is None else self._subtask.instances
        to_goal = instance_distance(self._sim.backend, instances)
        goal_ids = sorted({g.object_id for g in instances})
        robot = self._sim.backend.pose(i)
        d_robot = _finite(to_goal(robot.x, robot.y))
        # The frame's view on the tiled map, as the mapper checked the detection against it.
        rect = frame.view[0] if frame.view is not None else (0, 0, 0, 0)
        explored = mapper.occupancy.window(rect).explored
        window = mapper.geometry.window(rect)
        for det in obs.goal_detections:
            proj = check_detection(
                self._projector,
                frame,
                mapper.projector.strided(np.asarray(det.mask, dtype=bool)),
                det.confidence,
                explored,
                window,
            )
            rec = detection_record(det, proj, agent.grid, threshold)
            d_goal = None if rec["xy"] is None else to_goal(*rec["xy"])
            self.counts["detections"] += 1
            yield {
                **base,
                "goal": trace.get("goal"),
                "agent": i,
                "step": trace.get("step"),
                **rec,
                "match_score": det.match_score,
                "truth": {
                    "d_goal_m": None if d_goal is None else _finite(d_goal),
                    "d_goal_robot": d_robot,
                    "goal_px": mask_goal_pixels(det.mask, truth_frame, goal_ids),
                },
            }

    def _count(self, asked: bool, status, scoring, wait=None) -> None:
        self.counts["decisions"] += 1
        if wait is not None:
            self.waits.append(float(wait))
        if asked:
            self.counts["asked"] += 1
            self.counts[f"status:{status}"] += 1
            if scoring in ANSWERED:
                self.counts["answered"] += 1

    def _confirm(self, base, i, trace, pose) -> dict[str, Any]:
        """A stop confirmation, with its candidate's distance to the goal and whether that goal was
        in plain sight from the pose asked at (ground truth: the simulated judge's own truth)."""
        c, t = trace["confirm"], self._truth
        d = None if t is None or t.on_goal is None else _finite(t.on_goal(*c["xy"]))
        truth: dict[str, Any] = {"d_goal_m": d}
        if t is not None and t.in_sight is not None and landed_on_goal(d):
            truth["in_sight"] = bool(t.in_sight(pose, *c["xy"]))
        return {
            **base,
            "goal": trace.get("goal"),
            "agent": i,
            "step": trace.get("step"),
            **c,
            "threshold": self.cfg.vlm.confirm_threshold,
            "truth": truth,
        }

    def _count_confirm(self, rec: dict) -> None:
        outcome = rec["outcome"]
        self.counts[f"confirm:{outcome}"] += 1
        if outcome in ("confirmed", "refused", "asked_again") and "truth" in rec:
            self.counts[f"confirm:{outcome}:on_goal_{asked_on_goal(rec['truth'])}"] += 1

    @staticmethod
    def _write(f, rec: dict) -> None:
        f.write(json.dumps(rec) + "\n")
        f.flush()

    # --- summary -------------------------------------------------------------------------------

    def summary(self) -> dict[str, Any]:
        c = self.counts
        asked = c["asked"]
        out: dict[str, Any] = {
            "decisions": c["decisions"],
            "asked_judge": asked,
            "answered": c["answered"],
            "answered_share": c["answered"] / asked if asked else None,
            "status": {k[7:]: v for k, v in sorted(c.items()) if k.startswith("status:")},
            "late": {k[5:]: v for k, v in sorted(c.items()) if k.startswith("late:")},
            "late_applied": c["late:applied"],
            "answer_used_share": (c["answered"] + c["late:applied"]) / asked if asked else None,
            "wait_s": _wait_summary(self.waits),
            "detections_logged": c["detections"],
        }
        asked = sum(c[f"confirm:{k}"] for k in ("confirmed", "refused", "asked_again", "unanswered"))
        if asked or c["confirm:skipped"]:
            # a No that only asked again is judged like a refusal
            no_on = c["confirm:refused:on_goal_True"] + c["confirm:asked_again:on_goal_True"]
            no_off = c["confirm:refused:on_goal_False"] + c["confirm:asked_again:on_goal_False"]
            right = c["confirm:confirmed:on_goal_True"] + no_off
            judged = right + c["confirm:confirmed:on_goal_False"] + no_on
            out["confirm"] = {
                "asked": asked,
                "confirmed": c["confirm:confirmed"],
                "refused": c["confirm:refused"],
                **({"asked_again": c["confirm:asked_again"]} if c["confirm:asked_again"] else {}),
                "unanswered": c["confirm:unanswered"],
                "skipped_few_steps_left": c["confirm:skipped"],
                "refused_on_goal": c["confirm:refused:on_goal_True"],  # held off (not a first No asked again)
                "confirmed_off_goal": c["confirm:confirmed:on_goal_False"],
                "right_share": right / judged if judged else None,
            }
        stats = getattr(self.vlm, "stats", None)
        if stats is not None and stats() is not None:
            out["sim_vlm"] = stats()
        return out


def _wait_summary(waits: list[float]) -> dict | None:
    """How long decisions waited for the judge: simulated seconds on the simulated clock."""
    if not waits:
        return None
    w = np.array(waits)
    return {
        "n": int(w.size),
        "mean": float(w.mean()),
        "median": float(np.median(w)),
        "p90": float(np.percentile(w, 90)),
        "max": float(w.max()),
    }
