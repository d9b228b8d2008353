"""``edge replay FILE``: run the runtime on an MCAP recording; its outputs must equal the recorded ones.

The recording's own config, frames and goals go through the very pipeline ``edge run`` uses, in
lockstep (each frame through perception, mapping, decision and the sink before the next, on a
ManualClock set to the frame stamps). What the robot's environment decided is handed back as
recorded: the frames that were mapped and the pose each was mapped at, perception's output for
each frame (``RecordedPerception``), the VLM's answer to each frontier decision (``ReplayJudge``),
when each goal arrived, and each e-stop state where it arrived among the frames (``ReplayEStop``).
The outputs are then the runtime's own, and every recorded output topic must match
(``replay_compare``: the discrete actions, each decision with its trace, the goal events, the
statuses' deterministic part). Exit status: 0 identical, 1 a difference (each listed with its
topic, message index and first differing field), 2 not a readable recording (one line naming
the file, the topic and the message index).

Where an e-stop state is put back: a state recorded after a frame's mapping step (or after a
frame the recording does not keep) is taken by the runtime before the next frame arrives; one
recorded after a frame arrived and before its step was done is there when the frame arrives,
taken at the pipeline's first wait on that frame (as in the lockstep run that made it). A robot's
free-running pipeline may take an e-stop while a step is being computed (the decision is then
made and dropped); the replay takes it before that step, so such a run differs from that
decision on.

Limitation: a hold for *stale* data (frames or poses late, judged on the wall clock as they
arrived) is not reproduced: the replay's data is always fresh. A recording with such a hold,
other than the start-up hold before the first mapping step, replays exactly up to it, and the
report names it (``/anygoal/safety``).
"""

from __future__ import annotations

import argparse
import asyncio
import bisect
import logging
import sys
from collections import deque
from collections.abc import AsyncIterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from edge.decision.goals import Goal
from edge.perception.interface import PerceptionInput, PerceptionOutput
from edge.runtime.clock import ManualClock
from edge.runtime.interfaces import ActionCommand, CameraFrame, EStopState, GoalRequest, PoseSample
from edge.runtime.judges import ReplayJudge
from edge.runtime.recording_mcap import (
    SAFETY_TOPIC,
    Recording,
    RecordingError,
    RecordTaker,
    read_recording,
    seconds_to_ns,
)
from edge.runtime.replay_compare import compare_outputs

log = logging.getLogger("edge.replay")

EXIT_IDENTICAL, EXIT_MISMATCH, EXIT_BAD_RECORDING = 0, 1, 2
AT, AFTER = 0, 1  # a moment at a frame: it had arrived, its mapping step not done / done
HANDOFF_TIMEOUT_S = 30.0  # wall seconds the runtime may take to act on a replayed e-stop state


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


class ReplayEStop:
    """EStop of a replay: yields the states the replay's frame source puts in. A state put with a
    future has it resolved once the runtime has acted on the state (it asks for the next)."""

    name = "replay"

    def __init__(self) -> None:
        self._queue: asyncio.Queue = asyncio.Queue()

    def put(self, state: EStopState, taken: asyncio.Future | None = None) -> None:
        self._queue.put_nowait((state, taken))

    async def states(self) -> AsyncIterator[EStopState]:
        while True:
            state, taken = await self._queue.get()
            yield state
            if taken is not None and not taken.done():
                taken.set_result(None)


@dataclass(frozen=True)
class _Input:
    """A recorded input of the runtime's clock, at its moment among the replayed frames."""

    moment: tuple[int, int]  # (frame index, AT or AFTER); (-1, AFTER): before any frame
    goal: GoalRequest | None = None
    estop: EStopState | None = None


def moment(after_frame_ns: int | None, stepped: bool, stamps: list[int]) -> tuple[int, int]:
    """A recorded position as a moment among the replayed frames (stamps sorted): a frame the
    replay does not feed counts as 'after' the replayed frame before it."""
    if after_frame_ns is None:
        return -1, AFTER
    k = bisect.bisect_right(stamps, after_frame_ns) - 1
    return k, AT if k >= 0 and stamps[k] == after_frame_ns and not stepped else AFTER


class ReplayIO:
    """Frame source and action sink of a replay: the mapped frames, each with its recorded pose,
    goals and e-stop states put in where they arrived among the frames, every command collected."""

    name = "replay"

    def __init__(self, rec: Recording, clock: ManualClock):
        self.rec, self.clock = rec, clock
        self.submit = None  # the runtime's goal API, bound before run()
        self.commands: list[ActionCommand] = []
        self.frames_fed = 0
        self.replayed = self.replay_frames()
        has_estop = any(s["kind"] == "estop" for s in rec.safety)
        self.estop: ReplayEStop | None = ReplayEStop() if has_estop else None
        self._inputs = self._recorded_inputs()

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

    def _recorded_inputs(self) -> list[_Input]:
        rec = self.rec
        stamps = [seconds_to_ns(f.stamp) for f in self.replayed]
        goals = iter(rec.goal_requests())
        out = []
        for kind, i in rec.timeline:
            if kind == "goal":
                if rec.goal_events[i]["kind"] == "accepted":
                    after_ns, req = next(goals)  # a goal is queued before the next frame
                    out.append(_Input(moment(after_ns, True, stamps), goal=req))
            elif rec.safety[i]["kind"] == "estop" and self.estop is not None:
                s = rec.safety[i]
                at = moment(s["after_frame_ns"], s["stepped"], stamps)
                out.append(_Input(at, estop=EStopState(s["engaged"], s["reason"])))
        return sorted(out, key=lambda e: e.moment)  # stable: recorded order within a moment

    async def start(self) -> None:
        if self.submit is None:
            raise RuntimeError("ReplayIO.submit must be bound to the runtime's goal API")

    async def stop(self) -> None:
        pass

    async def _put_in(self, pending: deque[_Input], upto: tuple[int, int]) -> None:
        """The inputs up to moment ``upto``; an e-stop state 'after' a frame is acted on now."""
        while pending and pending[0].moment <= upto:
            e = pending.popleft()
            if e.goal is not None:
                self.submit(e.goal)
            elif e.moment[1] == AT:
                self.estop.put(e.estop)  # there when the frame arrives
            else:
                taken = asyncio.get_running_loop().create_future()
                self.estop.put(e.estop, taken)
                try:
                    await asyncio.wait_for(taken, HANDOFF_TIMEOUT_S)
                except TimeoutError:
                    raise RuntimeError("the runtime did not take a replayed e-stop state") from None

    async def frames(self) -> AsyncIterator[CameraFrame]:
        pending = deque(self._inputs)
        for k, frame in enumerate(self.replayed):
            await self._put_in(pending, (k - 1, AFTER))
            self.clock.set(max(self.clock.now(), frame.stamp))
            await self._put_in(pending, (k, AT))
            self.frames_fed += 1
            yield frame
        await self._put_in(pending, (len(self.replayed), AFTER))

    # --- ActionSink ----------------------------------------------------------------------------

    def send(self, command: ActionCommand) -> None:
        self.commands.append(command)

    def hold(self, reason: str) -> None:
        pass

    def close(self) -> None:
        pass


class ReplayOutputs(RecordTaker):
    """The replay's own goal events, safety events and statuses, positioned as the recorder does."""

    def __init__(self, cfg):
        super().__init__(cfg)
        self.goal_events: list[dict] = []
        self.safety: list[dict] = []
        self.statuses: list[dict] = []
        self._lists = {cfg.ros.goal_events_topic: self.goal_events, SAFETY_TOPIC: self.safety}

    def take(self, topic: str, record: dict[str, Any]) -> None:
        self._lists.get(topic, self.statuses).append(record)


@dataclass(frozen=True)
class ReplayReport:
    decisions: int
    recorded: int
    mismatches: list[str]
    compared: dict[str, int] = field(default_factory=dict)  # messages compared per topic
    statuses: tuple[int, int] = (0, 0)  # (compared, recorded)
    notes: list[str] = field(default_factory=list)

    @property
    def identical(self) -> bool:
        return not self.mismatches


def staleness_holds(rec: Recording, stamps: list[int]) -> list[str]:
    """The recorded holds for stale data after the first mapping step, which a replay cannot
    reproduce (they depend on when data arrived)."""
    out = []
    for i, s in enumerate(rec.safety):
        if s["kind"] != "hold" or not {"frame", "pose"} & set(s["causes"]):
            continue
        if moment(s["after_frame_ns"], s["stepped"], stamps) >= (0, AFTER):
            out.append(
                f"the recorded run held for stale data ({SAFETY_TOPIC} message {i}: {s['reason']}); "
                "a replay does not reproduce such holds, so it differs from there on"
            )
    return out


def lockstep_runtime(rec: Recording, io: ReplayIO, *, source=None, estop=None, events=()):
    """The runtime of a replay: the recording's config, its perception outputs and VLM answers,
    in lockstep on ``io``'s clock, ``io`` the sink and (unless ``source``) the frame source."""
    from edge.runtime.pipeline import Runtime

    cfg = rec.config
    judge = ReplayJudge(rec.vlm) if cfg.vlm.enabled else None
    rt = Runtime(
        cfg,
        source or io,
        io,
        RecordedPerception(rec),
        estop=estop,
        events=list(events),
        clock=io.clock,
        lockstep=True,
        judge=judge,
    )
    io.submit = rt.submit
    return rt


def replay(path: str | Path, max_report: int = 10) -> ReplayReport:
    rec = read_recording(path)
    if not rec.frames:
        raise RecordingError(f"{path}: the recording holds no frames")
    if rec.config.perception.async_detector:
        raise RecordingError(
            f"{path}: recorded with perception.async_detector: true; a replay does not reproduce "
            "asynchronous detections (each one's source frame and pose are not replayed)"
        )
    io = ReplayIO(rec, ManualClock(rec.frames[0].stamp))
    outputs = ReplayOutputs(rec.config)
    asyncio.run(lockstep_runtime(rec, io, estop=io.estop, events=[outputs]).run())
    mismatches, compared, statuses = compare_outputs(rec, io.commands, outputs, max_report)
    notes = staleness_holds(rec, [seconds_to_ns(f.stamp) for f in io.replayed]) if mismatches else []
    if rec.statuses and not statuses[0]:
        notes.append(f"no status compared: format {rec.format} records no status positions")
    return ReplayReport(len(io.commands), len(rec.actions), mismatches, compared, statuses, notes)


def add_replay_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="an MCAP recording (edge run --record): the rosbag2 folder or its .mcap")
    p.add_argument("--max-report", type=int, default=10, help="differences to list per topic")
    p.set_defaults(func=main_replay)


def main_replay(args: argparse.Namespace) -> int:
    logging.basicConfig(level="WARNING", format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    try:
        report = replay(args.file, args.max_report)
    except RecordingError as exc:
        print(f"edge replay: {exc}", file=sys.stderr)
        return EXIT_BAD_RECORDING
    done, total = report.statuses
    summary = f"{report.decisions} decisions, {sum(report.compared.values())} messages compared"
    summary += f" ({done} of {total} statuses)" if total else ""
    if report.identical:
        print(f"{args.file}: {summary}, identical to the recording")
        return EXIT_IDENTICAL
    print(f"{args.file}: replay differs from the recording ({summary}):", file=sys.stderr)
    for line in report.mismatches + report.notes:
        print(f"  {line}", file=sys.stderr)
    return EXIT_MISMATCH
