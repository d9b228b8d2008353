"""``edge replay FILE``: run the runtime on an MCAP recording; the actions must equal the recorded ones.

The recording's own config, frames and goals go through the very pipeline ``edge run`` uses, in
lockstep (each frame through perception, mapping, decision and the sink before the next, on a
ManualClock set to the frame stamps). What the robot's environment decided is handed back as
recorded: the frames that were mapped and the pose each was mapped at, perception's output for
each frame (``RecordedPerception``), the VLM's answer to each frontier decision (``ReplayJudge``)
and when each goal arrived. The decisions are then the runtime's own, and must match: same
action and status, same frame, same decision trace.

Limitation: a safety hold during the recorded run interrupted the agent at a moment the
recording does not pin down; such a run replays exactly up to its first hold.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import sys
from collections.abc import AsyncIterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from edge.decision.goals import Goal
from edge.perception.interface import PerceptionInput, PerceptionOutput
from edge.runtime.clock import ManualClock
from edge.runtime.interfaces import ActionCommand, CameraFrame, PoseSample
from edge.runtime.judges import ReplayJudge
from edge.runtime.recording_mcap import Recording, RecordingError, dumps, read_recording, seconds_to_ns

log = logging.getLogger("edge.replay")

EXIT_IDENTICAL, EXIT_MISMATCH, EXIT_BAD_RECORDING = 0, 1, 2


class RecordedPerception:
    """Perception that answers each frame with what perception produced for it when recorded."""

    name = "recorded"

    def __init__(self, rec: Recording):
        self._by_stamp = {seconds_to_ns(p.stamp): p for p in rec.perception}
        self.missing = 0

    def describe(self) -> dict[str, Any]:
        return {"name": "RECORDED", "summary": "perception outputs replayed from the recording", "params": {}}

    def prepare_goal(self, goal: Goal) -> Goal:
        return goal

    def perceive(self, frame: PerceptionInput, goal: Goal, detect: bool) -> PerceptionOutput:
        rec = self._by_stamp.get(seconds_to_ns(frame.stamp))
        if rec is None:
            self.missing += 1
            raise RecordingError(f"no recorded perception output for the frame at {frame.stamp!r}")
        if rec.detect != detect:
            log.warning("frame %r: detector %s now, %s when recorded", frame.stamp, detect, rec.detect)
        return rec.output


class ReplayIO:
    """Frame source and action sink of a replay: the mapped frames, each with its recorded pose,
    goals submitted where they arrived among the frames, and every command collected."""

    name = "replay"

    def __init__(self, rec: Recording, clock: ManualClock):
        self.rec, self.clock = rec, clock
        self.submit = None  # the runtime's goal API, bound before run()
        self.commands: list[ActionCommand] = []
        self.frames_fed = 0

    def replay_frames(self) -> list[CameraFrame]:
        rec = self.rec
        if not rec.mapped:  # no mapping record: every frame, with the pose attached to it
            return list(rec.frames)
        by_ns = {seconds_to_ns(f.stamp): f for f in rec.frames}
        out = []
        for ns, pose in rec.mapped:
            f = by_ns.get(ns)
            if f is None:
                raise RecordingError(f"{rec.path}: a mapping step at {ns} ns has no recorded frame")
            if pose is not None:
                f = replace(f, pose=PoseSample(pose, f.stamp))
            out.append(replace(f, seq=len(out)))
        return out

    async def start(self) -> None:
        if self.submit is None:
            raise RuntimeError("ReplayIO.submit must be bound to the runtime's goal API")

    async def stop(self) -> None:
        pass

    async def frames(self) -> AsyncIterator[CameraFrame]:
        goals = list(self.rec.goal_requests())
        for frame in self.replay_frames():
            ns = seconds_to_ns(frame.stamp)
            while goals and (goals[0][0] is None or goals[0][0] < ns):
                self.submit(goals.pop(0)[1])
            self.clock.set(max(self.clock.now(), frame.stamp))
            self.frames_fed += 1
            yield frame

    # --- ActionSink ----------------------------------------------------------------------------

    def send(self, command: ActionCommand) -> None:
        self.commands.append(command)

    def hold(self, reason: str) -> None:
        pass

    def close(self) -> None:
        pass


@dataclass(frozen=True)
class ReplayReport:
    decisions: int
    recorded: int
    mismatches: list[str]

    @property
    def identical(self) -> bool:
        return not self.mismatches


def _trace(t: Any) -> str:
    return dumps(json.loads(dumps(t)))  # the recorded side went through JSON once


def compare(replayed: list[ActionCommand], recorded: list[ActionCommand], max_report: int = 10) -> list[str]:
    out: list[str] = []
    for i, (a, b) in enumerate(zip(replayed, recorded, strict=False)):
        name = lambda c: None if c.action is None else c.action.name  # noqa: E731
        if (name(a), a.status, a.stamp) != (name(b), b.status, b.stamp):
            out.append(
                f"decision {i + 1}: {name(a)} ({a.status}) on the frame at {a.stamp!r}, "
                f"recorded {name(b)} ({b.status}) on the frame at {b.stamp!r}"
            )
        elif _trace(a.trace) != _trace(b.trace):
            out.append(f"decision {i + 1}: {name(a)} as recorded, but the decision trace differs")
        if len(out) >= max_report:
            return out
    if len(replayed) != len(recorded):
        out.append(f"{len(replayed)} decisions replayed, {len(recorded)} recorded")
    return out


def replay(path: str | Path, max_report: int = 10) -> ReplayReport:
    from edge.runtime.pipeline import Runtime

    rec = read_recording(path)
    if not rec.frames:
        raise RecordingError(f"{path}: the recording holds no frames")
    cfg = rec.config
    clock = ManualClock(rec.frames[0].stamp)
    io = ReplayIO(rec, clock)
    judge = ReplayJudge(rec.vlm) if cfg.vlm.enabled else None
    rt = Runtime(cfg, io, io, RecordedPerception(rec), clock=clock, lockstep=True, judge=judge)
    io.submit = rt.submit
    asyncio.run(rt.run())
    return ReplayReport(len(io.commands), len(rec.actions), compare(io.commands, rec.actions, max_report))


def add_replay_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="an MCAP recording (edge run --record): the rosbag2 folder or its .mcap")
    p.add_argument("--max-report", type=int, default=10, help="mismatches to list")
    p.set_defaults(func=main_replay)


def main_replay(args: argparse.Namespace) -> int:
    logging.basicConfig(level="WARNING", format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    try:
        report = replay(args.file, args.max_report)
    except RecordingError as exc:
        print(f"edge replay: {exc}", file=sys.stderr)
        return EXIT_BAD_RECORDING
    if report.identical:
        print(f"{args.file}: {report.decisions} decisions, identical to the recording")
        return EXIT_IDENTICAL
    print(f"{args.file}: replay differs from the recording:", file=sys.stderr)
    for line in report.mismatches:
        print(f"  {line}", file=sys.stderr)
    return EXIT_MISMATCH
