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
        from edge.runtime.recording_mcap import (  # needs the 'ros' extra
            RecordingError,
            read_recording,
            seconds_to_ns,
        )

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
        self._ns = seconds_to_ns
        # Frames by stamp: the live frame numbers count every camera frame, the recording keeps only
        # the frames perception ran on (``frames="used"``) and read_recording renumbers them.
        self.frames = {seconds_to_ns(f.stamp): f for f in self.rec.frames}
        self.mapped = dict(self.rec.mapped)  # frame stamp ns -> the pose that frame was mapped at
        self.categories = {}  # goal text (as Goal.describe()) -> category, from the accepted requests
        for e in self.rec.goal_events:
            r = e.get("request")
            if e.get("kind") == "accepted" and r is not None:
                text = r["text"] if r["kind"] == "description" and r.get("text") else r["name"]
                self.categories[f"{r['kind']}: {text}"] = r["name"]
        self.pursuit = self._pursuits()

    @classmethod
    def accepts(cls, path: Path) -> bool:
        if path.suffix == ".mcap" and path.is_file():
            return True
        return path.is_dir() and (path / "metadata.yaml").is_file() and any(path.glob("*.mcap"))

    def _pursuits(self) -> dict[int, tuple[str, str | None]]:
        """Action seq -> (pursuit key, goal text). A pursuit is a run of decisions under one goal:
        a new one starts where the goal id or the goal's text changes (ids are optional and may
        repeat), numbered in order like the other readers' (``goal0``, ``goal1``, ...)."""
        out, last, k = {}, None, -1
        for cmd in self.rec.actions:
            text = (cmd.trace or {}).get("goal")
            if (cmd.goal_id, text) != last:
                last, k = (cmd.goal_id, text), k + 1
            out[cmd.seq] = (f"goal{k}", text)
        return out

    def _fields(self, seq: int, where: str) -> dict[str, Any]:
        key, text = self.pursuit.get(seq, ("?", None))
        return {"where": where, "goal_key": key, "goal": text, "category": self.categories.get(text or "")}

    def _frame_pose(self, stamp: float) -> Pose2D | None:
        ns = self._ns(stamp)
        pose = self.mapped.get(ns)
        if pose is not None:
            return pose
        frame = self.frames.get(ns)
        return frame.pose.pose if frame is not None and frame.pose is not None else None

    def decisions(self) -> Iterator[dict[str, Any]]:
        threshold = self.cfg.scoring.gate_threshold
        for cmd in self.rec.actions:
            ev = (cmd.trace or {}).get("eval") or {}
            if not ev.get("frontiers"):
                continue
            pose = self._frame_pose(cmd.stamp)
            if pose is None:
                continue  # a decision without a mapped frame has no pose to judge from
            yield {
                **self._fields(cmd.seq, f"{self.path}:action {cmd.seq}"),
                "agent": 0,
                **trace_decision(ev, pose, self.grid, threshold),
            }

    def confirmations(self) -> Iterator[dict[str, Any]]:
        for cmd in self.rec.actions:
            c = (cmd.trace or {}).get("confirm")
            if c:
                yield {
                    **self._fields(cmd.seq, f"{self.path}:action {cmd.seq}"),
                    "agent": 0,
                    **c,
                    "truth": None,
                }

    def confirmed_goals(self) -> dict[str, tuple[float, float]]:
        """Per goal: where its first accepted STOP said the goal was (the candidate it drove to)."""
        out: dict[str, tuple[float, float]] = {}
        for cmd in self.rec.actions:
            t = cmd.trace or {}
            key = self.pursuit[cmd.seq][0]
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
        seq_of_frame = {self._ns(cmd.stamp): cmd.seq for cmd in self.rec.actions}  # the decision on it
        mapper, goal = None, None
        for p in self.rec.perception:
            ns = self._ns(p.stamp)
            seq, frame, pose = seq_of_frame.get(ns), self.frames.get(ns), self._frame_pose(p.stamp)
            if seq is None or frame is None or pose is None:
                continue  # no decision on it (before the first goal) or no frame recorded
            key = self.pursuit[seq][0]
            if mapper is None:
                mapper = Mapper(cfg, frame.intrinsics)
            if key != goal:
                mapper.start_goal()  # as the runtime: the maps persist, the goal's layer does not
                goal = key
            dets = list(p.output.goal_detections or ())
            report = mapper.update(frame.depth, pose, p.output.relevance, dets or None)
            for det, proj in zip(dets, report.projections, strict=True):
                yield {
                    **self._fields(seq, f"{self.path}:frame at {ns} ns"),
                    "agent": 0,
                    **detection_record(det, proj, self.grid, threshold),
                }

    def outcome(self) -> dict[str, Any] | None:
        return None  # the robot does not know whether its STOPs succeeded
