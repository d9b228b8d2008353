"""The robot's own logs: an ``edge run --record`` MCAP recording (rosbag2 directory or ``.mcap``).

The same records as the other readers (``readers.py``), from what the robot recorded: frontier
decisions from the decision traces, at the pose each frame was mapped at; detections from the
perception records, projected again through a fresh mapper with the frame's own depth, pose and
intrinsics (a real D455 need not match the config's camera); stop confirmations from the traces;
goals confirmed by accepted STOPs. There is no simulator truth, so labels come from goal positions:
the operator's ``--goals`` YAML, else (decisions and detections only) the run's own STOPs.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from calibration.readers import CalibrationError, detection_record, trace_decision
from edge.geometry.grid import GridSpec
from edge.geometry.transforms import Pose2D


class McapRun:
    def __init__(self, path: Path):
        from edge.runtime.recording_mcap import RecordingError, read_recording  # needs the 'ros' extra

        self.path = path
        self.log_file = path
        try:
            self.rec = read_recording(path)
        except RecordingError as exc:
            raise CalibrationError(str(exc)) from None
        except ImportError:
            raise CalibrationError(f"{path}: reading MCAP needs rosbags (pip install -e '.[ros]')") from None
        self.cfg = self.rec.config
        self.grid = GridSpec.lattice(self.cfg.map.resolution_m)  # trace cells are lattice cells
        self.goals = {}  # goal id -> (goal text as Goal.describe(), category)
        for e in self.rec.goal_events:
            r = e.get("request")
            if e.get("kind") == "accepted" and r is not None:
                text = r["text"] if r["kind"] == "description" and r.get("text") else r["name"]
                self.goals[r["id"] or r["name"]] = (f"{r['kind']}: {text}", r["name"])
        self.mapped = dict(self.rec.mapped)  # frame stamp ns -> the pose that frame was mapped at

    @classmethod
    def accepts(cls, path: Path) -> bool:
        if path.suffix == ".mcap" and path.is_file():
            return True
        return path.is_dir() and (path / "metadata.yaml").is_file() and any(path.glob("*.mcap"))

    def _fields(self, seq: int, goal_id: str | None) -> dict[str, Any]:
        text, category = self.goals.get(goal_id or "", (None, None))
        where = f"{self.path}:action {seq}"
        return {"where": where, "goal_key": goal_id or "?", "goal": text, "category": category}

    def _frame_pose(self, frame_seq: int) -> Pose2D | None:
        from edge.runtime.recording_mcap import seconds_to_ns

        if not 0 <= frame_seq < len(self.rec.frames):
            return None
        frame = self.rec.frames[frame_seq]
        pose = self.mapped.get(seconds_to_ns(frame.stamp))
        return pose if pose is not None else (frame.pose.pose if frame.pose else None)

    def decisions(self) -> Iterator[dict[str, Any]]:
        threshold = self.cfg.scoring.gate_threshold
        for cmd in self.rec.actions:
            ev = (cmd.trace or {}).get("eval") or {}
            if not ev.get("frontiers"):
                continue
            pose = self._frame_pose(cmd.frame_seq)
            if pose is None:
                continue  # a decision without a mapped frame has no pose to judge from
            yield {
                **self._fields(cmd.seq, cmd.goal_id),
                "agent": 0,
                **trace_decision(ev, pose, self.grid, threshold),
            }

    def confirmations(self) -> Iterator[dict[str, Any]]:
        for cmd in self.rec.actions:
            c = (cmd.trace or {}).get("confirm")
            if c:
                yield {**self._fields(cmd.seq, cmd.goal_id), "agent": 0, **c, "truth": None}

    def confirmed_goals(self) -> dict[str, tuple[float, float]]:
        """Per goal: where its first accepted STOP said the goal was (the candidate it drove to)."""
        out: dict[str, tuple[float, float]] = {}
        for cmd in self.rec.actions:
            t = cmd.trace or {}
            key = cmd.goal_id or "?"
            if key in out or cmd.action is None or cmd.action.name != "STOP":
                continue
            if t.get("mode") == "goal" and t.get("target"):
                x, y = self.grid.cell_to_world(*t["target"])
                out[key] = (float(x), float(y))
        return out

    def detections(self) -> Iterator[dict[str, Any]]:
        from edge.mapping.mapper import Mapper

        cfg = dataclasses.replace(
            self.cfg, projector=dataclasses.replace(self.cfg.projector, confidence_threshold=0.0)
        )
        threshold = self.cfg.projector.confidence_threshold
        goal_of_frame = self._goal_of_frame()
        mapper, goal = None, None
        for p in self.rec.perception:
            goal_id = goal_of_frame.get(p.frame_seq)
            pose = self._frame_pose(p.frame_seq)
            if goal_id is None or pose is None:
                continue
            frame = self.rec.frames[p.frame_seq]
            if mapper is None:
                mapper = Mapper(cfg, frame.intrinsics)
            if goal_id != goal:
                mapper.start_goal()  # as the runtime: the maps persist, the goal's layer does not
                goal = goal_id
            dets = list(p.output.goal_detections or ())
            report = mapper.update(frame.depth, pose, p.output.relevance, dets or None)
            for det, proj in zip(dets, report.projections, strict=True):
                yield {
                    **self._fields(p.frame_seq, goal_id),
                    "where": f"{self.path}:frame {p.frame_seq}",
                    "agent": 0,
                    **detection_record(det, proj, self.grid, threshold),
                }

    def _goal_of_frame(self) -> dict[int, str]:
        """The goal each frame was decided under (the goal of the action taken on it)."""
        return {cmd.frame_seq: cmd.goal_id for cmd in self.rec.actions if cmd.goal_id is not None}

    def outcome(self) -> dict[str, Any] | None:
        return None  # the robot does not know whether its STOPs succeeded
