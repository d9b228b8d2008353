"""Per subtask, what ``explain`` needs to say why it failed: ``funnel.jsonl``, one line per subtask.

The simulator's ground truth is logged beside the runtime's events, for analysis only; none of it
reaches the runtime. Per agent:

- ``in_view``: run-length ranges ``[first_step, last_step, d_first_m, d_min_m, px_max, seen_id]``
  of the steps at which at least one pixel of a goal instance was in the rendered frame with valid
  depth (``camera.min_depth_m`` to ``max_depth_m``, at the runtime's depth stride), with the
  Euclidean distance from the robot to the nearest goal instance's footprint at the range's first
  step, the least over the range, the most goal pixels in one frame, and the goal instance with
  the most pixels at the range's first step.
- ``path``: ``[step, x, y]`` where the robot's true position changed (and at the first step).
- ``stops``: every STOP proposal (DistGate's verdict, the candidate's distance, where the
  candidate is, and ``truth``: the robot's and the candidate's distances to the goal and the
  objects within the success distance of the candidate).
- ``refuted``: every refutation by multi-view verification that put a spot on hold (``verify``: its
  step, reason (``refuted`` by its hit share, ``look_alike`` by its rivals), the place's mean, the
  candidate, and the place's hits, misses and rivals); a STOP proposal's record names the verdict
  it met (``verify``), and its ``xy`` is the candidate's.
- ``goal_held`` / ``unreachable``: step ranges the runtime held off its goal (stuck or
  shuttling) or found its goal candidates unreachable.
- ``last_status``: the runtime's status at the agent's last step (``budget_exhausted:steps`` ...).

Steps are the agent's own step counter, as in ``detections.jsonl`` and ``confirms.jsonl``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from edge.config.schema import EdgeConfig
from sim_harness.frames import hab_to_map_xy


def _r(x: float | None, nd: int = 3) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), nd)


def visible_goal_pixels(frame, goal_ids: list[int], cfg: EdgeConfig) -> tuple[int, int | None]:
    """Goal-instance pixels with valid depth in a rendered frame, at the runtime's depth stride, and
    the goal instance with the most of them (None without any)."""
    inst = getattr(frame, "instance", None)
    if inst is None or not goal_ids:
        return 0, None
    s = cfg.camera.depth_downsample
    inst, depth = np.asarray(inst)[::s, ::s], np.asarray(frame.depth)[::s, ::s]
    valid = np.isfinite(depth) & (depth >= cfg.camera.min_depth_m) & (depth <= cfg.camera.max_depth_m)
    seen = inst[np.isin(inst, goal_ids) & valid]
    if seen.size == 0:
        return 0, None
    ids, counts = np.unique(seen, return_counts=True)
    return int(seen.size), int(ids[np.argmax(counts)])


def mask_goal_pixels(mask, frame, goal_ids: list[int]) -> int | None:
    """Pixels of a detection's mask on a goal instance (None without an instance frame of its size)."""
    inst = getattr(frame, "instance", None)
    m = np.asarray(mask, dtype=bool)
    if inst is None or np.shape(inst) != m.shape:
        return None
    return int((m & np.isin(inst, goal_ids)).sum())


class StepRanges:
    """Steps as run-length ranges ``[first, last, *extra]``; a step joins the open range when it
    follows its last step (or repeats it)."""

    def __init__(self) -> None:
        self.ranges: list[list[Any]] = []

    def add(self, step: int) -> bool:
        """Add ``step``; True when it opened a new range."""
        if self.ranges and step - self.ranges[-1][1] in (0, 1):
            self.ranges[-1][1] = step
            return False
        self.ranges.append([step, step])
        return True


class InView(StepRanges):
    def see(self, step: int, d_m: float, px: int, seen_id: int | None = None) -> None:
        if self.add(step):
            self.ranges[-1] += [_r(d_m), _r(d_m), px, seen_id]
            return
        last = self.ranges[-1]
        if last[3] is None or (math.isfinite(d_m) and d_m < last[3]):
            last[3] = _r(d_m)
        last[4] = max(last[4], px)


class AgentTrack:
    def __init__(self) -> None:
        self.in_view = InView()
        self.path: list[list[float]] = []
        self.stops: list[dict] = []
        self.refuted: list[dict] = []
        self.held = StepRanges()
        self.unreachable = StepRanges()
        self.last_status: str | None = None
        self.last_step: int | None = None

    def record(self) -> dict:
        return {
            "in_view": self.in_view.ranges,
            "path": self.path,
            "stops": self.stops,
            "refuted": self.refuted,
            "goal_held": self.held.ranges,
            "unreachable": self.unreachable.ranges,
            "last_status": self.last_status,
            "last_step": self.last_step,
        }


class SubtaskTrack:
    """One subtask's funnel record, built step by step from the traces and the truth frames."""

    def __init__(self, base: dict, subtask, backend, cfg: EdgeConfig, n_agents: int):
        self.base, self.backend, self.cfg = base, backend, cfg
        self.instances = tuple(subtask.instances)
        self.goal_ids = sorted({g.object_id for g in self.instances})
        self.agents = [AgentTrack() for _ in range(n_agents)]
        self.head = {
            "index": subtask.index,
            "modality": subtask.modality,
            "category": subtask.category,
            "instances": [
                [g.object_id, *(_r(v) for v in hab_to_map_xy(g.position[0], g.position[2]))]
                for g in self.instances
            ],
            "thresholds": {
                "success_m": cfg.nav.success_distance_m,
                "stop_m": cfg.nav.stop_distance_m,
                "confirm": cfg.vlm.confirm_threshold if cfg.vlm.confirm_stops else None,
                "confirm_hold_steps": cfg.vlm.confirm_hold_steps,
                "match": cfg.perception.match_threshold,
                "confidence": cfg.projector.confidence_threshold,
                "depth_m": [cfg.camera.min_depth_m, cfg.camera.max_depth_m],
            },
        }

    def distance(self, x: float, y: float) -> float:
        """Euclidean metres from (x, y) to the nearest goal instance's footprint."""
        return min((self.backend.distance_to_instance(x, y, g) for g in self.instances), default=math.inf)

    def step(self, i: int, step: int, trace: dict, frame, grid) -> None:
        """Agent ``i``'s step ``step``: its true pose and frame (truth), and its trace."""
        a, p = self.agents[i], self.backend.pose(i)
        if not a.path or (a.path[-1][1], a.path[-1][2]) != (_r(p.x), _r(p.y)):
            a.path.append([step, _r(p.x), _r(p.y)])
        if frame is not None:
            px, seen_id = visible_goal_pixels(frame, self.goal_ids, self.cfg)
            if px > 0:
                a.in_view.see(step, self.distance(p.x, p.y), px, seen_id)
        if trace.get("goal_held"):
            a.held.add(step)
        if trace.get("goal_unreachable"):
            a.unreachable.add(step)
        v = trace.get("verify")
        if v and v.get("new_hold"):
            keep = ("reason", "xy", "candidate", "hits", "misses", "rivals")
            a.refuted.append({"step": step, **{k: v[k] for k in keep if k in v}})
        if "stop_gate" in trace:
            a.stops.append(self._stop(step, trace, p, grid))
        a.last_status, a.last_step = trace.get("status"), step

    def _stop(self, step: int, trace: dict, pose, grid) -> dict:
        gate = trace["stop_gate"]
        xy = (trace.get("confirm") or {}).get("xy") or (trace.get("verify") or {}).get("candidate")
        if xy is None and trace.get("mode") == "goal" and trace.get("target") is not None:
            wx, wy = grid.lattice_to_world(*trace["target"])
            xy = [float(wx), float(wy)]
        r = self.cfg.nav.success_distance_m
        near = [] if xy is None else [[oid, cat] for oid, cat in self.backend.objects_near(xy[0], xy[1], r)]
        return {
            "step": step,
            "allowed": bool(gate.get("allowed")),
            "reason": gate.get("reason"),
            "proj_dist": _r(trace.get("proj_dist")),
            "xy": None if xy is None else [_r(xy[0]), _r(xy[1])],
            "action": trace.get("action"),
            "verify": (trace.get("verify") or {}).get("reason"),
            "truth": {
                "d_goal_robot": _r(self.distance(pose.x, pose.y)),
                "d_goal_xy": None if xy is None else _r(self.distance(xy[0], xy[1])),
                "near": near,
            },
        }

    def record(self, outcome=None) -> dict:
        out: dict[str, Any] = {**self.base, **self.head, "agents": [a.record() for a in self.agents]}
        if outcome is not None:
            out["end"] = {
                "stopped": outcome.stopped,
                "success": outcome.success,
                "agent": outcome.agent,
                "steps": outcome.steps,
                "false_stop_kind": outcome.false_stop_kind,
                "measured": outcome.measured,
            }
            if outcome.stopped:
                p = self.backend.pose(outcome.agent)
                r = self.cfg.nav.success_distance_m
                out["end"]["xy"] = [_r(p.x), _r(p.y)]
                out["end"]["near"] = [[oid, cat] for oid, cat in self.backend.objects_near(p.x, p.y, r)]
        return out
