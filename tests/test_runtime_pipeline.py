"""The runtime pipeline on a fake clock: rates, newest-wins drops, time association, safety holds
(stale frames or poses, e-stop), per-goal caps, the goal stream, clean shutdown, start-up errors."""

from __future__ import annotations

import asyncio
import itertools
import statistics
import threading

import pytest

from edge.decision.actions import Action
from edge.runtime.clock import ManualClock
from edge.runtime.errors import PoseError, SourceError
from edge.runtime.interfaces import GoalError
from edge.runtime.perception import NullPerception
from edge.runtime.pipeline import Runtime
from tests.helpers import make_cfg
from tests.runtime_fakes import BoxRobot, Recorder, ScriptedEStop, advance, async_test, settle


def make(cfg=None, *, goals=(), estop=None, perception=None, with_pose_source=True, **kw):
    cfg = cfg or make_cfg("go1")
    clock = ManualClock(100.0)
    robot = BoxRobot(cfg, clock)
    rec = Recorder()
    rt = Runtime(
        cfg,
        robot,
        robot,
        perception or NullPerception(),
        pose_source=robot if with_pose_source else None,
        goal_sources=list(goals),
        estop=estop,
        events=[rec],
        clock=clock,
        **kw,
    )
    return rt, robot, clock, rec


async def start(rt):
    task = asyncio.create_task(rt.run())
    await settle(rt)
    return task


async def running(seconds: float, goal="chair", cfg=None, **kw):
    """A runtime that has pursued ``goal`` for ``seconds`` of fake time."""
    rt, robot, clock, rec = make(cfg, **kw)
    task = await start(rt)
    rt.submit(goal)
    await advance(clock, rt, seconds)
    return rt, robot, clock, rec, task


async def finish(rt, task):
    rt.request_stop("test over")
    return await asyncio.wait_for(task, 30)


def moving(cmds):
    return [c for c in cmds if c.action in (Action.FORWARD, Action.TURN_LEFT, Action.TURN_RIGHT)]


@async_test
async def test_decisions_at_the_mapping_rate_on_the_newest_frame_with_stage_stats():
    rt, robot, _clock, rec, task = await running(5.0)
    summary = await finish(rt, task)
    cmds = robot.commands
    # 2 Hz for 5 s (the first decision at the first frame)
    assert 9 <= len(cmds) <= 11, [c.stamp for c in cmds]
    sent = robot.sent_at
    gaps = [b - a for a, b in itertools.pairwise(sent)]
    # 2 Hz from a 15 fps camera: every 7th or 8th frame, the one nearest each tick
    assert all(abs(g - 0.5) <= 1 / 30 + 1e-6 for g in gaps), gaps
    assert abs(statistics.mean(gaps) - 0.5) < 0.02
    # each decision acted on a frame the moment it arrived (no frame waits for a timer)
    assert all(t - c.stamp <= 1 / 60 + 1e-9 for t, c in zip(sent, cmds, strict=True))
    assert all(c.latency_s <= 1 / 60 + 1e-9 for c in cmds)
    assert [c.seq for c in cmds] == list(range(1, len(cmds) + 1))
    st = summary.status
    assert st["stages"]["mapping"]["count"] == st["stages"]["decision"]["count"] == len(cmds)
    assert "ms_p50" in st["stages"]["mapping"] and "ms_p99" in st["stages"]["perception"]
    # 15 fps camera, 2 Hz perception: most frames are skipped by the rate gate, none is queued
    skipped = st["stages"]["perception"]["drops"]["rate"] + st["superseded"]["frames"]
    assert st["frames"] >= 70 and skipped >= st["frames"] - 2 * len(cmds) - 2
    assert rec.statuses and rec.statuses[-1]["decisions"] <= len(cmds)
    assert all(c.period_s == 0.5 and c.trace is not None for c in cmds)
    assert robot.closed == 1


@async_test
async def test_frames_are_paired_with_the_pose_at_their_stamp():
    rt, robot, clock, _rec = make(make_cfg("go1", **{"runtime.progress_timeout_s": 1.0}))
    robot.pose_offset_s = -1.0  # mocap stamps lag the camera's by 1 s: nothing pairs
    task = await start(rt)
    rt.submit("chair")
    await advance(clock, rt, 2.0)
    assert robot.commands == [] and rt.stats["mapping"].drops.get("no_pose", 0) >= 3
    assert rt.healthy().startswith("no mapping step")  # and the watchdog would not be fed
    robot.pose_offset_s = -0.01  # within runtime.pose_tolerance_s: paired
    await advance(clock, rt, 2.0)
    await finish(rt, task)
    assert len(robot.commands) >= 3


@async_test
async def test_stale_frames_hold_with_zero_velocity_and_resume():
    rt, robot, clock, rec, task = await running(3.0)
    n = len(robot.commands)
    holds = len(robot.holds)
    robot.camera_on = False
    await advance(clock, rt, 0.4)
    assert len(robot.holds) == holds  # 0.4 s without frames: not yet
    await advance(clock, rt, 0.3)
    assert len(robot.holds) == holds + 1 and "no fresh frame" in robot.holds[-1][1]
    t_hold = robot.holds[-1][0]
    assert 0.5 < t_hold - (clock.now() - 0.7) <= 0.5 + 1 / 15 + 1 / 20 + 1e-6
    stopped_at = len(robot.commands)
    await advance(clock, rt, 2.0)
    assert len(robot.commands) == stopped_at  # held: no motion at all
    assert rt.status()["state"] == "holding"
    robot.camera_on = True
    await advance(clock, rt, 2.0)
    await finish(rt, task)
    assert len(robot.commands) >= stopped_at + 3 and stopped_at >= n
    # the first step after the hold told the agent its last motion may have been cut short
    after = [m for m in rec.maps if m.stamp > t_hold]
    assert after[0].interrupted and after[0].decided and not any(m.interrupted for m in after[1:])
    assert [m.frame_seq for m in rec.maps if m.decided] == [c.frame_seq for c in robot.commands]
    assert rt.status()["holds"] == 2  # waiting for the first frame and pose, then the dropout


@async_test
async def test_stale_pose_holds_too():
    rt, robot, clock, _, task = await running(2.0)
    robot.mocap_on = False
    await advance(clock, rt, 1.0)
    assert "no fresh pose" in robot.holds[-1][1]
    n = len(robot.commands)
    await advance(clock, rt, 1.0)
    assert len(robot.commands) == n
    robot.mocap_on = True
    await advance(clock, rt, 1.5)
    await finish(rt, task)
    assert len(robot.commands) > n


@async_test
async def test_estop_holds_at_once_and_releases():
    estop = ScriptedEStop()
    rt, robot, clock, _, task = await running(2.0, estop=estop)
    estop.set(True, "operator button")
    await settle(rt)  # no clock tick needed: the e-stop acts on arrival
    assert "e-stop (operator button)" in robot.holds[-1][1]
    n = len(robot.commands)
    await advance(clock, rt, 2.0)
    assert len(robot.commands) == n
    estop.set(False)
    await advance(clock, rt, 1.5)
    await finish(rt, task)
    assert len(robot.commands) >= n + 2


@async_test
async def test_per_goal_action_cap_ends_the_goal_and_the_next_starts():
    rt, robot, clock, rec = make()
    task = await start(rt)
    rt.submit({"object": "chair", "max_steps": 4, "id": "g1"})
    rt.submit({"object": "sofa", "id": "g2"})
    await advance(clock, rt, 4.0)
    await finish(rt, task)
    g1 = [c for c in robot.commands if c.goal_id == "g1"]
    assert [c.action is not None for c in g1] == [True] * 4 + [False]
    assert g1[-1].status == "budget_exhausted:step_budget"
    kinds = [(e.kind, e.request.goal_id if e.request else None, e.reason) for e in rec.goals]
    assert ("finished", "g1", "budget_exhausted:step_budget") in kinds
    assert ("started", "g2", "") in kinds
    assert any(c.goal_id == "g2" for c in robot.commands)


@async_test
async def test_per_goal_time_cap_on_the_go1_profile_values():
    cfg = make_cfg("go1")
    assert (cfg.nav.max_steps, cfg.nav.max_wall_s) == (300, 600.0)  # the paper's Go1 caps
    rt, robot, _clock, _rec, task = await running(3.0, cfg=make_cfg("go1", **{"nav.max_wall_s": 2.0}))
    await finish(rt, task)
    last = [c for c in robot.commands if c.action is None]
    assert len(last) == 1 and last[0].status == "budget_exhausted:wall_clock"
    assert 2.0 <= last[0].stamp - robot.commands[0].stamp < 2.6


@async_test
async def test_malformed_goals_are_rejected_with_a_reason_and_the_runtime_goes_on():
    class Goals:
        name = "test-goals"

        async def goals(self):
            for g in ["{not json", {"object": ""}, {"object": "chair", "image": "x.png"}, {"object": "sofa"}]:
                yield g

    rt, robot, clock, rec = make(goals=[Goals()])
    task = await start(rt)
    errors = []

    def from_ros_thread():
        try:
            rt.submit({"image": "/nonexistent/mug.png"}, "ros:/goal")
        except GoalError as exc:
            errors.append(exc.reason)
        errors.append(rt.submit({"description": "the red chair by the window"}, "ros:/goal").kind)

    th = threading.Thread(target=from_ros_thread)
    th.start()
    while th.is_alive():
        await asyncio.sleep(0.01)
    await advance(clock, rt, 1.5)
    await finish(rt, task)
    rejected = [e.reason for e in rec.goals if e.kind == "rejected"]
    assert rejected[:3] == [
        "goal is not valid JSON (Expecting property name enclosed in double quotes at column 2)",
        "'object' must be a non-empty object name, got ''",
        "a goal needs exactly one of 'object', 'description', 'image' (got object, image)",
    ]
    assert errors == ["image goal file '/nonexistent/mug.png' does not exist", "description"]
    assert any(e.kind == "started" and e.request.name == "sofa" for e in rec.goals)
    assert robot.commands  # it went on


@async_test
async def test_preempting_goal_replaces_the_current_one():
    rt, robot, clock, rec = make()
    task = await start(rt)
    rt.submit({"object": "chair", "id": "a"})
    rt.submit({"object": "bed", "id": "b"})
    await advance(clock, rt, 1.0)
    rt.submit({"object": "sink", "id": "c", "preempt": True})
    await advance(clock, rt, 1.0)
    await finish(rt, task)
    assert ("finished", "a", "preempted") in [
        (e.kind, e.request.goal_id, e.reason) for e in rec.goals if e.request
    ]
    assert not any(e.kind == "started" and e.request.goal_id == "b" for e in rec.goals)
    assert robot.commands[-1].goal_id == "c"


@async_test
async def test_shutdown_sends_stop_once_and_nothing_after():
    rt, robot, _clock, _, task = await running(1.0)
    n = len(robot.commands)
    summary = await finish(rt, task)
    assert robot.closed == 1 and robot.stopped and summary.reason == "test over"
    assert len(robot.commands) == n


@async_test
async def test_no_goal_maps_but_never_moves():
    rt, robot, clock, rec = make()
    rt._want_maps = True
    task = await start(rt)
    await advance(clock, rt, 2.0)
    await finish(rt, task)
    assert robot.commands == []
    assert rt.stats["mapping"].count >= 3 and rec.maps
    occ = rec.maps[-1].occupancy
    assert occ.dtype.name == "int8" and ((occ >= 0) & (occ < 50)).any() and (occ == 100).any()


@async_test
async def test_no_pose_at_start_is_a_pose_error():
    rt, robot, clock, _ = make(make_cfg("go1", **{"runtime.startup_timeout_s": 1.0}), with_pose_source=False)
    task = asyncio.create_task(rt.run())
    await settle(rt)
    await advance(clock, rt, 1.2)
    with pytest.raises(PoseError, match=r"no pose from the frames \(none attached\) within 1 s"):
        await asyncio.wait_for(task, 10)
    assert robot.closed == 1


@async_test
async def test_no_frame_at_start_is_a_camera_error():
    rt, robot, clock, _ = make(make_cfg("go1", **{"runtime.startup_timeout_s": 1.0}))
    robot.camera_on = False
    task = asyncio.create_task(rt.run())
    await settle(rt)
    await advance(clock, rt, 1.2)
    with pytest.raises(SourceError, match="no camera: no frame from box-robot within 1 s"):
        await asyncio.wait_for(task, 10)


@async_test
async def test_frames_may_carry_their_pose():
    rt, robot, clock, _ = make(with_pose_source=False)
    robot.attach_pose = True
    task = await start(rt)
    rt.submit("chair")
    await advance(clock, rt, 1.5)
    await finish(rt, task)
    assert len(robot.commands) >= 3


class CountingJudge:
    """Answers every other frontier decision (the rest: "late"), like a VLM that is sometimes slow."""

    last_status = "idle"
    last_detail = None

    def __init__(self):
        self.requests = []

    def judge(self, request):
        from edge.decision.judge import JudgeAnswer

        self.requests.append(request.decision_id)
        if request.decision_id % 2:
            self.last_status, self.last_detail = "late", None
            return None
        self.last_status, self.last_detail = "ok", {"caption": f"view {request.decision_id}"}
        n = len(request.frontiers)
        return JudgeAnswer(request.decision_id, tuple([1.0 / n] * n), 0.9)


@async_test
async def test_vlm_answers_are_recorded_and_a_replay_judge_hands_them_back():
    from edge.runtime.judges import ReplayJudge

    class Answers(Recorder):
        def __init__(self):
            super().__init__()
            self.vlm = []

        def on_vlm_answer(self, record):
            self.vlm.append(record)

    judge = CountingJudge()
    rt, robot, clock, _ = make(judge=judge)
    answers = Answers()
    rt.events.append(answers)
    task = await start(rt)
    rt.submit("chair")
    await advance(clock, rt, 3.0)
    await finish(rt, task)
    assert judge.requests and [r.decision_id for r in answers.vlm] == judge.requests
    frame_stamps = {c.stamp for c in robot.commands}
    assert all(r.stamp in frame_stamps for r in answers.vlm)
    assert [r.status for r in answers.vlm] == ["late" if d % 2 else "ok" for d in judge.requests]
    replay = ReplayJudge(answers.vlm)
    for rec in answers.vlm:
        req = type("R", (), {"decision_id": rec.decision_id})()
        assert replay.judge(req) == rec.answer and replay.last_status == rec.status
    assert (
        replay.judge(type("R", (), {"decision_id": 999})()) is None and replay.last_status == "replay_missing"
    )


@async_test
async def test_a_failing_step_holds_the_robot_and_the_runtime_goes_on():
    rt, robot, clock, _, task = await running(1.0, cfg=make_cfg("go1", **{"runtime.progress_timeout_s": 1.0}))
    real_decide = rt.agent.decide
    rt.agent.decide = lambda *a: (_ for _ in ()).throw(ValueError("agent 0 is outside the map"))
    n = len(robot.commands)
    await advance(clock, rt, 1.5)
    assert len(robot.commands) == n and robot.holds[-1][1] == "step failed: ValueError"
    assert rt.stats["mapping"].drops["error"] >= 2 and rt.stats["mapping"].busy_since is None
    assert rt.healthy().startswith("no mapping step completed")  # persistent: the watchdog stops
    rt.agent.decide = real_decide
    await advance(clock, rt, 1.0)
    await finish(rt, task)
    assert len(robot.commands) > n and rt.healthy() == ""
