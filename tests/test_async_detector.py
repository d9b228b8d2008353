"""``perception.async_detector`` (edge/perception/async_detector.py): the detector in its own worker
on the newest frame; each result is handed out once, later, carrying its own frame's stamp and
depth, and is mapped at that frame's pose, never a newer one."""

from __future__ import annotations

import asyncio
import threading
import time

import numpy as np
import pytest

from edge.decision.agent import Agent
from edge.decision.goals import Goal
from edge.demo.boxworld import Box, render
from edge.geometry.transforms import CameraMount, Pose2D
from edge.mapping.frame import intrinsics_from_config
from edge.mapping.goal_projector import GoalDetection, SourceFrame
from edge.mapping.mapper import Mapper
from edge.perception.async_detector import AsyncDetector
from edge.perception.interface import PerceptionInput, PerceptionOutput
from edge.runtime.clock import ManualClock
from edge.runtime.pipeline import Runtime
from tests.helpers import level_cfg, make_cfg
from tests.runtime_fakes import BoxRobot, Recorder, advance, async_test, settle

H, W = 240, 424


def wait_for(cond, timeout: float = 10.0) -> None:
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout:
            raise AssertionError("timed out")
        time.sleep(0.001)


class GatedDetector:
    """A perception whose relevance is the frame's stamp / 1000 and whose detector, per frame,
    waits until the test opens that frame's gate; each detection's embedding is its frame's stamp."""

    name = "gated"

    def __init__(self):
        self.gates: dict[float, threading.Event] = {}
        self.started: list[float] = []
        self.prepared: list[str] = []
        self.fail: set[float] = set()

    def describe(self):
        return {"name": "GATED", "summary": "test", "params": {}}

    def prepare_goal(self, goal: Goal) -> Goal:
        self.prepared.append(goal.label)
        return goal

    def gate(self, stamp: float) -> threading.Event:
        return self.gates.setdefault(stamp, threading.Event())

    def perceive(self, frame, goal, detect):
        assert not detect  # the wrapper runs the detector through detect_only
        return PerceptionOutput(None, (), frame.stamp / 1000, timings_ms={"clip_view_ms": 1.0})

    def detect_only(self, frame, goal):
        self.started.append(frame.stamp)
        assert self.gate(frame.stamp).wait(10)
        if frame.stamp in self.fail:
            raise RuntimeError("boom")
        det = GoalDetection(np.ones((H, W), bool), 0.9, goal.label, embedding=np.array([frame.stamp]))
        return PerceptionOutput((det,), (), None, timings_ms={"detector_ms": 5.0})


def frame(stamp: float) -> PerceptionInput:
    return PerceptionInput(None, np.full((H, W), stamp, np.float32), stamp)


def test_results_come_later_once_with_their_own_frame_and_the_worker_takes_the_newest():
    inner = GatedDetector()
    p = AsyncDetector(inner)
    goal = p.prepare_goal(Goal("object", "chair"))
    out = p.perceive(frame(1.0), goal, True)
    assert out.goal_detections is None and out.detected_on is None and out.relevance == 0.001
    wait_for(lambda: inner.started == [1.0])
    for t in (2.0, 3.0, 4.0):  # frames come faster than the detector: each one replaces the last
        out = p.perceive(frame(t), goal, True)
        assert out.goal_detections is None and out.relevance == t / 1000
    inner.gate(1.0).set()
    wait_for(lambda: inner.started == [1.0, 4.0])  # the newest waiting frame, not 2 or 3
    out = p.perceive(frame(5.0), goal, False)
    assert out.relevance == 0.005  # this frame's relevance ...
    assert out.detected_on.stamp == 1.0 and out.detected_on.pose is None  # ... frame 1's detections
    assert np.array_equal(out.detected_on.depth, frame(1.0).depth)
    assert [d.embedding[0] for d in out.goal_detections] == [1.0]
    assert (
        out.timings_ms["detection_age_ms"] == pytest.approx(4000.0) and "async_detector_ms" in out.timings_ms
    )
    assert p.perceive(frame(6.0), goal, True).goal_detections is None  # handed out once
    inner.gate(4.0).set()
    wait_for(lambda: inner.started == [1.0, 4.0, 6.0])
    inner.gate(6.0).set()
    assert p.wait_idle(10)
    out = p.perceive(frame(7.0), goal, False)  # two finished since: the latest one
    assert out.detected_on.stamp == 6.0 and [d.embedding[0] for d in out.goal_detections] == [6.0]
    assert p.stats() == {
        "queued": 5,
        "superseded": 2,
        "finished": 3,
        "applied": 2,
        "unapplied": 1,
        "discarded": 0,
        "errors": 0,
    }
    p.close()


def test_a_goal_switch_discards_the_detection_in_flight():
    inner = GatedDetector()
    p = AsyncDetector(inner)
    chair = p.prepare_goal(Goal("object", "chair"))
    p.perceive(frame(1.0), chair, True)
    wait_for(lambda: inner.started == [1.0])
    switch = threading.Thread(target=lambda: p.prepare_goal(Goal("object", "sofa")))
    switch.start()
    time.sleep(0.05)
    assert inner.prepared == ["chair"]  # the switch waits for the detection in flight ...
    inner.gate(1.0).set()
    switch.join(10)
    assert inner.prepared == ["chair", "sofa"]
    sofa = p._goals[1]
    assert p.wait_idle(10)
    assert p.perceive(frame(2.0), sofa, False).goal_detections is None  # ... and drops its result
    assert p.stats()["discarded"] == 1
    p.close()


def test_a_failed_detection_is_counted_and_gives_nothing():
    inner = GatedDetector()
    inner.fail.add(1.0)
    inner.gate(1.0).set()
    p = AsyncDetector(inner)
    goal = p.prepare_goal(Goal("object", "chair"))
    p.perceive(frame(1.0), goal, True)
    assert p.wait_idle(10)
    assert p.perceive(frame(2.0), goal, False).goal_detections is None
    assert p.stats()["errors"] == 1
    p.close()


# --- the mapper projects a result at its own frame ----------------------------------------------


def on_chair(x, y):
    """Within 0.1 m of the chair's footprint (2.0..2.5, -0.3..0.3)."""
    return (np.abs(x - 2.25) <= 0.35) & (np.abs(y) <= 0.4)


def test_the_mapper_projects_detections_with_their_own_frames_depth_and_pose():
    cfg = level_cfg()
    intr, mount = intrinsics_from_config(cfg), CameraMount.from_config(cfg.camera)
    chair = Box(2.0, -0.3, 0.0, 2.5, 0.3, 0.8, id=7, label="chair")
    boxes = [chair, Box(4.0, -3.0, 0.0, 4.2, 3.0, 2.5, id=9)]
    then, now = Pose2D(0.0, 0.0, 0.0), Pose2D(0.0, 0.0, 1.2)  # then the chair ahead; now turned away
    depth_then, ids_then = render(boxes, intr, mount, then)
    depth_now, _ = render(boxes, intr, mount, now)
    det = GoalDetection(ids_then == 7, 0.9, "chair")
    src = SourceFrame(1.0, depth_then.astype(np.float32), then)
    m = Mapper(cfg, intr)
    m.update(depth_then.astype(np.float32), then)  # the map knows the chair's side of the room
    report = m.update(depth_now.astype(np.float32), now, None, [det], (), src)
    (proj,) = report.projections
    assert proj.accepted
    x, y = m.grid.lattice_to_world(proj.rows, proj.cols)
    assert on_chair(x, y).all()
    assert m.last_frame.pose == now  # occupancy and the view are the current frame's
    # the same mask paired with the current frame would not be the chair
    wrong = Mapper(cfg, intr)
    wrong.update(depth_then.astype(np.float32), then)
    (bad,) = wrong.update(depth_now.astype(np.float32), now, None, [det]).projections
    if bad.accepted:
        xb, yb = wrong.grid.lattice_to_world(bad.rows, bad.cols)
        assert not on_chair(xb, yb).all()
    with pytest.raises(ValueError, match="pose"):
        m.update(depth_now.astype(np.float32), now, None, [det], (), SourceFrame(1.0, src.depth))


# --- the runtime: frames faster than the detector -------------------------------------------------


class ClockedDetector:
    """A detector that takes ``seconds`` of the fake clock per frame (it waits for the test's clock)."""

    name = "slow"

    def __init__(self, clock: ManualClock, seconds: float):
        self.clock, self.seconds = clock, seconds
        self.started: list[float] = []
        self.stop = threading.Event()

    def describe(self):
        return {"name": "SLOW", "summary": "test", "params": {}}

    def prepare_goal(self, goal):
        return goal

    def perceive(self, frame, goal, detect):
        return PerceptionOutput(None, (), None)

    def detect_only(self, frame, goal):
        self.started.append(frame.stamp)
        end = self.clock.now() + self.seconds
        while self.clock.now() < end and not self.stop.is_set():
            time.sleep(0.0005)
        mask = np.zeros((H, W), bool)
        mask[120:200, 150:270] = True
        # under projector.confidence_threshold: never evidence, so the goal goes on (no STOP)
        det = GoalDetection(mask, 0.2, goal.label, embedding=np.array([frame.stamp]))
        return PerceptionOutput((det,), (), None)


class LoggingRobot(BoxRobot):
    """Every frame's stamp -> (pose, depth) as the camera took it."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.truth: dict[float, tuple[Pose2D, np.ndarray]] = {}

    async def frames(self):
        async for f in super().frames():
            self.truth[f.stamp] = (f.pose.pose, f.depth)
            yield f


@async_test
async def test_the_runtime_never_pairs_a_result_with_a_newer_frames_pose(monkeypatch):
    cfg = make_cfg("go1", **{"nav.detector_interval_steps": 1, "perception.async_detector": True})
    clock = ManualClock(100.0)
    robot = LoggingRobot(cfg, clock)
    robot.attach_pose = True  # each frame carries the pose it was taken at
    inner = ClockedDetector(clock, 1.3)  # 1.3 s per detection; frames at 15 fps, ticks at 2 Hz
    seen = []
    observe = Agent.observe

    def spy(agent, obs):
        seen.append(obs)
        return observe(agent, obs)

    monkeypatch.setattr(Agent, "observe", spy)
    rt = Runtime(cfg, robot, robot, AsyncDetector(inner), events=[Recorder()], clock=clock)
    task = asyncio.create_task(rt.run())
    await settle(rt)
    rt.submit("chair")
    try:
        await advance(clock, rt, 9.0)
    finally:
        inner.stop.set()
        rt.request_stop("test over")
        await asyncio.wait_for(task, 30)
        rt.perception.close()
    applied = [o for o in seen if o.goal_detections is not None]
    assert len(seen) >= 15 and len(applied) >= 4
    moved = 0
    for obs in applied:
        src = obs.detected_on
        assert src is not None and src.stamp < obs.stamp  # an older frame's result, a later tick
        pose, depth = robot.truth[src.stamp]
        assert src.pose == pose  # that frame's own pose ...
        assert np.array_equal(src.depth, depth)  # ... and depth
        assert [d.embedding[0] for d in obs.goal_detections] == [src.stamp]  # computed on that frame
        assert obs.pose == robot.truth[obs.stamp][0]  # the tick's own frame keeps its own pose
        moved += src.pose != obs.pose
    assert moved >= 1  # the robot had moved: the wrong pairing would have shown
    stamps = [o.detected_on.stamp for o in applied]
    assert len(set(stamps)) == len(stamps)  # each result is applied once
    assert set(stamps) <= set(inner.started)
    assert all(o.detected_on is None for o in seen if o.goal_detections is None)


# --- recordings -----------------------------------------------------------------------------------


def test_recorded_async_results_name_their_frame_and_replay_refuses_them(monkeypatch):
    from pathlib import Path

    from edge.runtime import replay as replay_mod
    from edge.runtime.interfaces import CameraFrame, PerceptionRecord
    from edge.runtime.mcap_codec import perception_to_json
    from edge.runtime.recording_mcap import Recording, RecordingError

    det = GoalDetection(np.zeros((H, W), bool), 0.5, "chair")
    mine = PerceptionOutput((det,), (), 0.5)
    older = PerceptionOutput((det,), (), 0.5, detected_on=SourceFrame(1.5, np.zeros((H, W), np.float32)))
    assert "detected_on_ns" not in perception_to_json(PerceptionRecord(3, 2.0, True, mine))  # as before
    assert perception_to_json(PerceptionRecord(3, 2.0, False, older))["detected_on_ns"] == 1_500_000_000
    cfg = make_cfg("go1", **{"perception.async_detector": True})
    frames = [CameraFrame(None, np.zeros((H, W), np.float32), 1.0, intrinsics_from_config(cfg), 1)]
    monkeypatch.setattr(replay_mod, "read_recording", lambda path: Recording(Path(path), cfg, frames=frames))
    with pytest.raises(RecordingError, match="async_detector"):
        replay_mod.replay("run.mcap")
