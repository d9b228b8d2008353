"""Record a run's observation stream and decisions; replay the observations through the runtime.

Format (a directory, no pickle anywhere): ``meta.json`` (effective config, agents), ``events.jsonl``
(goal switches and per-step actions + traces, one JSON object per line, flushed as it goes, so a
crash loses at most the current step; with a VLM, each step also carries the judge's answers under
``judge``, one list per agent) and ``obs/NNNNNN.npz`` (the exact arrays each agent was given:
depth, pose, stamp, relevance, detection masks). Replaying feeds those arrays to a fresh Team and
compares every action and trace (the judge's recorded answers stand in for the VLM).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from edge.config.loader import apply_overrides, to_dict
from edge.config.schema import EdgeConfig
from edge.decision.agent import Observation, StepResult
from edge.decision.goals import Goal
from edge.geometry.transforms import Pose2D
from edge.mapping.goal_projector import GoalDetection
from sim_harness.judge_record import ReplayJudge
from sim_harness.team import Team


def _pack_dets(prefix: str, dets, out: dict) -> None:
    if dets is None:
        out[f"{prefix}_n"] = np.array(-1)
        return
    out[f"{prefix}_n"] = np.array(len(dets))
    if dets:
        out[f"{prefix}_masks"] = np.packbits(np.stack([np.asarray(d.mask, bool) for d in dets]), axis=-1)
        out[f"{prefix}_conf"] = np.array([d.confidence for d in dets], np.float64)
        out[f"{prefix}_labels"] = np.array([d.label for d in dets], dtype=str)


def _unpack_dets(prefix: str, z, shape) -> tuple[GoalDetection, ...] | None:
    n = int(z[f"{prefix}_n"])
    if n < 0:
        return None
    if n == 0:
        return ()
    masks = np.unpackbits(z[f"{prefix}_masks"], axis=-1, count=shape[1]).astype(bool)
    return tuple(
        GoalDetection(masks[i], float(z[f"{prefix}_conf"][i]), str(z[f"{prefix}_labels"][i]))
        for i in range(n)
    )


class Recorder:
    def __init__(self, root: str | Path, cfg: EdgeConfig, n_agents: int):
        self.root = Path(root)
        (self.root / "obs").mkdir(parents=True, exist_ok=True)
        (self.root / "meta.json").write_text(
            json.dumps({"config": to_dict(cfg), "agents": n_agents}, indent=1)
        )
        self._events = (self.root / "events.jsonl").open("w", encoding="utf-8")
        self._step = 0

    def goal(self, goal: Goal, stamp: float, max_steps: int) -> None:
        rec = {
            "type": "goal",
            "modality": goal.modality,
            "category": goal.category,
            "text": goal.text,
            "stamp": stamp,
            "max_steps": max_steps,
            "image": None,
        }
        if goal.image is not None:
            name = f"goal_{self._step:06d}.npy"
            np.save(self.root / "obs" / name, goal.image, allow_pickle=False)
            rec["image"] = name
        self._write(rec)

    def step(
        self,
        observations: list[Observation],
        results: list[StepResult],
        judged: list[list[dict]] | None = None,
    ) -> None:
        arrays: dict[str, np.ndarray] = {}
        for i, o in enumerate(observations):
            arrays[f"a{i}_depth"] = np.asarray(o.depth)
            arrays[f"a{i}_pose"] = np.array([o.pose.x, o.pose.y, o.pose.yaw])
            arrays[f"a{i}_stamp"] = np.array(o.stamp)
            arrays[f"a{i}_relevance"] = np.array(np.nan if o.relevance is None else o.relevance)
            _pack_dets(f"a{i}_goal", o.goal_detections, arrays)
            _pack_dets(f"a{i}_obj", o.object_detections, arrays)
        np.savez_compressed(self.root / "obs" / f"{self._step:06d}.npz", **arrays)
        rec = {
            "type": "step",
            "index": self._step,
            "actions": [None if r.action is None else r.action.name for r in results],
            "traces": [r.trace for r in results],
        }
        if judged and any(judged):
            rec["judge"] = judged
        self._write(rec)
        self._step += 1

    def _write(self, rec: dict) -> None:
        self._events.write(json.dumps(rec) + "\n")
        self._events.flush()

    def close(self) -> None:
        self._events.close()


@dataclass(frozen=True)
class ReplayReport:
    steps: int
    mismatches: list[str]

    @property
    def identical(self) -> bool:
        return not self.mismatches


def load_observations(z, n_agents: int) -> list[Observation]:
    obs = []
    for i in range(n_agents):
        depth = z[f"a{i}_depth"]
        x, y, yaw = (float(v) for v in z[f"a{i}_pose"])
        rel = float(z[f"a{i}_relevance"])
        obs.append(
            Observation(
                depth=depth,
                pose=Pose2D(x, y, yaw),
                stamp=float(z[f"a{i}_stamp"]),
                goal_detections=_unpack_dets(f"a{i}_goal", z, depth.shape),
                object_detections=_unpack_dets(f"a{i}_obj", z, depth.shape) or (),
                relevance=None if math.isnan(rel) else rel,
            )
        )
    return obs


def replay(root: str | Path, max_report: int = 10) -> ReplayReport:
    """Feed a recording's observations to fresh agents; every action and trace must match."""
    root = Path(root)
    meta = json.loads((root / "meta.json").read_text())
    cfg = apply_overrides(EdgeConfig(), meta["config"], source=str(root / "meta.json"))
    n = int(meta["agents"])
    judges = [ReplayJudge(i) for i in range(n)] if cfg.vlm.enabled else None
    team = Team(cfg, n, judges=judges)
    mismatches: list[str] = []
    steps = 0
    with (root / "events.jsonl").open(encoding="utf-8") as f:
        for line_no, line in enumerate(f, 1):
            rec = json.loads(line)
            if rec["type"] == "goal":
                image = np.load(root / "obs" / rec["image"], allow_pickle=False) if rec["image"] else None
                team.start_goal(
                    Goal(rec["modality"], rec["category"], rec["text"], image), rec["stamp"], rec["max_steps"]
                )
                continue
            for i, j in enumerate(judges or ()):
                j.expect((rec.get("judge") or [[]] * n)[i], f"events.jsonl:{line_no}")
            with np.load(root / "obs" / f"{rec['index']:06d}.npz", allow_pickle=False) as z:
                results = team.step(load_observations(z, n))
            steps += 1
            for j in judges or ():
                j.expect([], f"events.jsonl:{line_no}")  # every answer recorded for this step was asked for
                mismatches.extend(j.drain())
            actions = [None if r.action is None else r.action.name for r in results]
            if actions != rec["actions"]:
                mismatches.append(
                    f"events.jsonl:{line_no}: step {rec['index']}: "
                    f"actions {actions} != recorded {rec['actions']}"
                )
            elif json.dumps([r.trace for r in results]) != json.dumps(rec["traces"]):
                mismatches.append(f"events.jsonl:{line_no}: step {rec['index']}: decision trace differs")
            if len(mismatches) >= max_report:
                break
    return ReplayReport(steps, mismatches)
