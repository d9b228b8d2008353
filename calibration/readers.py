"""Readers of logged runs: each turns one run into the same plain records.

A reader yields *decision* records (the ``decisions.jsonl`` schema the harness writes: pose,
frontiers with map-frame positions, gate score and threshold, the marked frontiers, the one the
gate judged, optional ``truth`` distances) and *detection* records (confidence, where the
projection landed, optional ``truth``), plus the goal positions the run itself confirmed and the
run's outcome when it has one. Every record carries ``where`` (file:line) and ``goal_key`` (one
goal pursuit), so a problem can be named precisely. *Confirmation* records
(``vlm.confirm_stops``) are the judge's Yes/No before a STOP: where the candidate was, P(Yes), the
outcome, optional ``truth``.

Readers: ``HarnessRun`` (a ``sim_harness run`` output directory), ``Recording`` (a parity
recording, or any directory with ``meta.json`` + ``events.jsonl``) and ``McapRun``
(``calibration/mcap_run.py``: the robot's ``edge run --record`` MCAP). Each has the same methods and
an ``accepts`` test; ``calibration/runs.py``'s ``open_run`` picks one. This module imports neither.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from edge.config.loader import load_recorded
from edge.geometry.grid import GridSpec
from edge.geometry.transforms import Pose2D
from edge.mapping.goal_projector import evidence_confidence
from edge.vlm.markers import judged_frontier


class CalibrationError(Exception):
    """One line for the user: what is missing, in which file."""


class RunReader(Protocol):
    path: Path
    log_file: Path  # the file problems are reported against

    @classmethod
    def accepts(cls, path: Path) -> bool: ...
    def decisions(self) -> Iterator[dict[str, Any]]: ...
    def detections(self) -> Iterator[dict[str, Any]]: ...
    def confirmations(self) -> Iterator[dict[str, Any]]: ...
    def confirmed_goals(self) -> dict[str, tuple[float, float]]: ...
    def outcome(self) -> dict[str, Any] | None: ...


def _jsonl(path: Path) -> Iterator[tuple[str, dict]]:
    with path.open(encoding="utf-8") as f:
        for n, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                yield f"{path}:{n}", json.loads(line)
            except json.JSONDecodeError as exc:
                raise CalibrationError(f"{path}:{n}: not JSON ({exc.msg})") from None


def trace_decision(ev: dict, pose: Pose2D, grid: GridSpec, gate_threshold: float) -> dict[str, Any]:
    """A decision record from a decision trace's ``eval`` (frontier anchors are lattice cells)."""
    cells = [f["anchor"] for f in ev["frontiers"]]
    xs, ys = grid.cell_to_world([c[0] for c in cells], [c[1] for c in cells])
    xy = [(float(x), float(y)) for x, y in zip(np.atleast_1d(xs), np.atleast_1d(ys), strict=True)]
    marked = list((ev.get("vlm") or {}).get("marked") or [])
    return {
        "pose": [pose.x, pose.y, pose.yaw],
        "scoring": ev.get("scoring", ev.get("policy")),
        "gate": ev.get("gate"),
        "gate_open": ev.get("gate_open"),
        "gate_threshold": gate_threshold,
        "marked": marked,
        "judged": judged_frontier(pose, xy, marked),
        "frontiers": [{"xy": list(p)} for p in xy],
        "truth": None,
    }


def detection_record(det, proj, grid: GridSpec, threshold: float) -> dict[str, Any]:
    """A detection record from a detection and its fresh projection (below-threshold ones too).
    ``evidence`` is what the projector's threshold is compared with (the confidence times the
    match score for image and description goals), so ``reason`` is the runtime's verdict."""
    xy = None
    if proj.accepted:
        wx, wy = grid.cell_to_world(proj.rows, proj.cols)
        xy = [float(np.median(wx)), float(np.median(wy))]
    evidence = evidence_confidence(det)
    return {
        "confidence": det.confidence,
        "evidence": evidence,
        "label": det.label,
        "reason": "low_confidence" if evidence < threshold else proj.reason,
        "projection": proj.reason,
        "xy": xy,
        "truth": None,
    }


class HarnessRun:
    """``sim_harness run --out DIR``: decisions.jsonl, detections.jsonl, metrics.json, subtasks.csv."""

    def __init__(self, path: Path):
        self.path = path
        self.log_file = path / "decisions.jsonl"

    @classmethod
    def accepts(cls, path: Path) -> bool:
        return (path / "decisions.jsonl").is_file()

    def _log(self, name: str, required: bool = False) -> Iterator[dict[str, Any]]:
        """The records of ``NAME.jsonl`` (decision_log.LOGS), each with its line and goal pursuit."""
        path = self.path / f"{name}.jsonl"
        if required or path.is_file():
            for where, rec in _jsonl(path):
                yield {**rec, "where": where, "goal_key": f"{rec['scene']}/{rec['episode']}/{rec['subtask']}"}

    def decisions(self) -> Iterator[dict[str, Any]]:
        return self._log("decisions", required=True)

    def detections(self) -> Iterator[dict[str, Any]]:
        return self._log("detections")

    def confirmations(self) -> Iterator[dict[str, Any]]:
        return self._log("confirms")

    def confirmed_goals(self) -> dict[str, tuple[float, float]]:
        return {}  # simulation logs carry the truth itself

    def outcome(self) -> dict[str, Any] | None:
        path = self.path / "metrics.json"
        if not path.is_file():
            return None
        m = json.loads(path.read_text())
        run = m.get("run", {})
        keys = set()
        csv_path = self.path / "subtasks.csv"
        if csv_path.is_file():
            with csv_path.open(newline="") as f:
                keys = {(r["scene_id"], r["episode_id"], r["index"]) for r in csv.DictReader(f)}
        sr = m.get("subtask_sr", math.nan)
        fail = 1.0 - sr
        return {
            "where": str(path),
            "gate_threshold": run.get("gate_threshold"),
            "confirm_threshold": run.get("confirm_threshold"),
            "vlm": run.get("vlm"),
            "subtask_sr": sr,
            "spl": m.get("spl"),
            "false_stop_share": m.get("false_stop_share"),
            "budget_exhausted_share": m.get("budget_exhausted_share"),
            "false_stop_rate": fail * m.get("false_stop_share", math.nan),
            "budget_exhausted_rate": fail * m.get("budget_exhausted_share", math.nan),
            "n_subtasks": m.get("n_subtasks"),
            "subtasks": sorted(keys),
        }


class Recording:
    """A parity recording (``meta.json`` + ``events.jsonl`` + ``obs/``): decisions from the traces,
    poses from the recorded observations, detections projected again through a fresh mapper (the
    recording holds the very arrays the runtime was given), goals confirmed by accepted STOPs."""

    def __init__(self, path: Path):
        self.path = path
        self.log_file = path / "events.jsonl"
        meta = json.loads((path / "meta.json").read_text())
        self.cfg = load_recorded(meta["config"], source=str(path / "meta.json"))
        self.n = int(meta["agents"])
        self.grid = GridSpec.lattice(self.cfg.map.resolution_m)  # proj cells are lattice cells

    @classmethod
    def accepts(cls, path: Path) -> bool:
        return (path / "meta.json").is_file() and (path / "events.jsonl").is_file()

    def _steps(self) -> Iterator[tuple[str, int, dict]]:
        """(where, goal pursuit index, event); ``self.goals[g]`` is (goal text, category)."""
        goal = -1
        self.goals: list[tuple[str, str]] = []
        for where, rec in _jsonl(self.path / "events.jsonl"):
            if rec.get("type") == "goal":
                goal += 1
                text = rec.get("text") if rec["modality"] == "description" else rec["category"]
                self.goals.append((f"{rec['modality']}: {text}", rec["category"]))  # as Goal.describe()
            yield where, goal, rec

    def _goal_fields(self, where: str, g: int) -> dict[str, Any]:
        return {
            "where": where,
            "goal_key": f"goal{g}",
            "goal": self.goals[g][0],
            "category": self.goals[g][1],
        }

    def _obs(self, index: int):
        return np.load(self.path / "obs" / f"{index:06d}.npz", allow_pickle=False)

    def decisions(self) -> Iterator[dict[str, Any]]:
        threshold = self.cfg.scoring.gate_threshold
        for where, g, rec in self._steps():
            if rec.get("type") != "step":
                continue
            evals = [(i, t["eval"]) for i, t in enumerate(rec["traces"]) if t and (t.get("eval") or {})]
            evals = [(i, ev) for i, ev in evals if ev.get("frontiers")]
            if not evals:
                continue
            with self._obs(rec["index"]) as z:
                poses = [tuple(float(v) for v in z[f"a{i}_pose"]) for i in range(self.n)]
            for i, ev in evals:
                yield {
                    **self._goal_fields(where, g),
                    "agent": i,
                    **trace_decision(ev, Pose2D(*poses[i]), self.grid, threshold),
                }

    def confirmations(self) -> Iterator[dict[str, Any]]:
        for where, g, rec in self._steps():
            if rec.get("type") != "step":
                continue
            for i, trace in enumerate(rec["traces"]):
                c = (trace or {}).get("confirm")
                if c:
                    yield {**self._goal_fields(where, g), "agent": i, **c, "truth": None}

    def confirmed_goals(self) -> dict[str, tuple[float, float]]:
        """Per goal pursuit: where its first accepted STOP said the goal was (the candidate it drove to)."""
        out: dict[str, tuple[float, float]] = {}
        for _, g, rec in self._steps():
            if rec.get("type") != "step" or f"goal{g}" in out:
                continue
            for action, trace in zip(rec["actions"], rec["traces"], strict=True):
                if action == "STOP" and trace and trace.get("mode") == "goal" and trace.get("target"):
                    x, y = self.grid.cell_to_world(*trace["target"])
                    out[f"goal{g}"] = (float(x), float(y))
                    break
        return out

    def detections(self) -> Iterator[dict[str, Any]]:
        from edge.mapping.mapper import Mapper
        from sim_harness.recording import load_observations

        cfg = dataclasses.replace(
            self.cfg, projector=dataclasses.replace(self.cfg.projector, confidence_threshold=0.0)
        )
        mappers = [Mapper(cfg) for _ in range(self.n)]
        threshold = self.cfg.projector.confidence_threshold
        for where, g, rec in self._steps():
            if rec.get("type") == "goal":
                for m in mappers:
                    m.start_goal()
                continue
            with self._obs(rec["index"]) as z:
                obs = load_observations(z, self.n)
            for i, (m, o) in enumerate(zip(mappers, obs, strict=True)):
                dets = None if o.goal_detections is None else list(o.goal_detections)
                report = m.update(o.depth, o.pose, o.relevance, dets)
                for det, proj in zip(dets or (), report.projections, strict=True):
                    yield {
                        **self._goal_fields(where, g),
                        "agent": i,
                        **detection_record(det, proj, self.grid, threshold),
                    }

    def outcome(self) -> dict[str, Any] | None:
        return None  # a recording does not know whether its STOPs succeeded
