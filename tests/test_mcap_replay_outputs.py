"""``edge replay`` compares every recorded output topic (actions, traces, goal events, statuses),
at the first, a middle and the last message; recordings with an e-stop replay identically."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import pytest

pytest.importorskip("rosbags", reason="the 'ros' extra (rosbags)")

from mcap_helpers import record_sim, rewrite, rewrite_msgs

from edge.cli import main as edge_main
from edge.decision.actions import Action
from edge.runtime.interfaces import EStopState
from edge.runtime.recording_mcap import SAFETY_TOPIC, STATUS_TOPIC, McapRecorder, read_recording
from edge.runtime.replay import (
    EXIT_IDENTICAL,
    EXIT_MISMATCH,
    ReplayEStop,
    ReplayIO,
    lockstep_runtime,
    replay,
)


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("mcap") / "run"
    record_sim(path, max_steps=6)  # two goals of 6 decisions (and the budget's end) each
    return path


def _replay_err(path: Path, capsys) -> tuple[int, list[str]]:
    capsys.readouterr()
    code = edge_main(["replay", str(path)])
    return code, capsys.readouterr().err.splitlines()


def test_the_whole_recording_is_compared(run):
    rec = read_recording(run)
    report = replay(run)
    assert report.identical, report.mismatches
    ros = rec.config.ros
    assert report.compared == {
        ros.action_topic: len(rec.discrete_actions),
        ros.trace_topic: len(rec.actions),
        ros.goal_events_topic: len(rec.goal_events),
        STATUS_TOPIC: len(rec.statuses),
    }
    assert report.statuses == (len(rec.statuses), len(rec.statuses)) and len(rec.statuses) >= 5


@pytest.mark.parametrize("where", ["first", "middle", "last"])
def test_an_edited_discrete_action_is_a_mismatch(run, tmp_path, capsys, where):
    rec = read_recording(run)
    topic, n = rec.config.ros.action_topic, len(rec.discrete_actions)
    k = {"first": 0, "middle": n // 2, "last": n - 1}[where]
    was = rec.discrete_actions[k]
    now = Action.TURN_LEFT if was == Action.FORWARD else Action.FORWARD

    def edit(i, msg):
        if i == k:
            msg.data = int(now)
        return msg

    rewrite_msgs(run, tmp_path / "bad", topic, edit)
    code, err = _replay_err(tmp_path / "bad", capsys)
    assert code == EXIT_MISMATCH
    assert err[1:] == [  # the trace topic still says what was decided: only the action topic differs
        f"  {topic} message {k}: data: replay {int(was)} ({was.name}), recorded {int(now)} ({now.name})"
    ]


@pytest.mark.parametrize("where", ["first", "middle", "last"])
def test_an_edited_decision_trace_is_a_mismatch(run, tmp_path, capsys, where):
    rec = read_recording(run)
    topic, n = rec.config.ros.trace_topic, len(rec.actions)
    k = {"first": 0, "middle": n // 2, "last": n - 1}[where]
    seq, status = rec.actions[k].seq, rec.actions[k].status

    def edit(r):
        if r["seq"] == seq:
            r["status"] = "edited"
        return r

    rewrite(run, tmp_path / "bad", topic, edit)
    code, err = _replay_err(tmp_path / "bad", capsys)
    assert code == EXIT_MISMATCH
    assert len(err) == 2 and err[1].startswith(f"  {topic} message {k} (decision {seq}, frame at ")
    assert err[1].endswith(f": status: replay {status!r}, recorded 'edited'")


@pytest.mark.parametrize("where", ["first", "middle", "last"])
def test_an_edited_status_is_a_mismatch(run, tmp_path, capsys, where):
    n = len(read_recording(run).statuses)
    k = {"first": 0, "middle": n // 2, "last": n - 1}[where]
    got = {}

    def edit(i, msg):
        if i == k:
            r = json.loads(msg.data)
            got.update(r)
            r["state"] = "holding"
            msg.data = json.dumps(r)
        return msg

    rewrite_msgs(run, tmp_path / "bad", STATUS_TOPIC, edit)
    code, err = _replay_err(tmp_path / "bad", capsys)
    assert code == EXIT_MISMATCH
    assert err[1:] == [f"  {STATUS_TOPIC} message {k}: state: replay {got['state']!r}, recorded 'holding'"]


def test_status_timings_are_not_compared(run, tmp_path):
    def edit(r):
        r["uptime_s"] += 100.0
        r["stages"] = {}
        r["frames"] += 7
        return r

    rewrite(run, tmp_path / "timing", STATUS_TOPIC, edit)
    assert replay(tmp_path / "timing").identical


@pytest.mark.parametrize(
    ("k", "field", "value"), [(1, "request.name", "sofa"), (2, "reason", "stopped"), (5, "kind", "started")]
)
def test_an_edited_goal_event_is_a_mismatch(run, tmp_path, capsys, k, field, value):
    topic = read_recording(run).config.ros.goal_events_topic
    seen = []

    def edit(r):
        if len(seen) == k:
            if field == "request.name":
                r["request"]["name"] = value
            else:
                r[field] = value
        seen.append(r)
        return r

    rewrite(run, tmp_path / "bad", topic, edit)
    code, err = _replay_err(tmp_path / "bad", capsys)
    assert code == EXIT_MISMATCH
    lines = [line for line in err if line.startswith(f"  {topic} message {k} (")]
    assert lines and f": {field}: replay " in lines[0] and f"recorded {value!r}" in lines[0]


# --- e-stop ----------------------------------------------------------------------------------


class _TestEStop:
    name = "test"

    def __init__(self):
        self.queue: asyncio.Queue = asyncio.Queue()

    async def states(self):
        while True:
            yield await self.queue.get()


class _FramesWithEStop:
    """The frames of a recording (through ReplayIO: its goals too), with e-stop states put in as
    chosen frames arrive (``at``: the state is there when the frame is yielded) or before they
    arrive, acted on first (``before``)."""

    name = "test-frames"

    def __init__(self, io: ReplayIO, at: dict, before: dict):
        self.io, self.at, self.before = io, at, before
        self.estop = ReplayEStop()

    async def start(self):
        await self.io.start()

    async def stop(self):
        pass

    async def frames(self):
        frames, k = self.io.frames(), 0
        while True:
            for state in self.before.get(k, ()):  # before the goals and the clock move to frame k
                taken = asyncio.get_running_loop().create_future()
                self.estop.put(state, taken)
                await taken
            try:
                frame = await anext(frames)
            except StopAsyncIteration:
                return
            for state in self.at.get(k, ()):
                self.estop.put(state)
            yield frame
            k += 1


def _record_with_estop(base: Path, dst: Path, at: dict, before: dict) -> None:
    from edge.runtime.clock import ManualClock

    rec = read_recording(base)
    io = ReplayIO(rec, ManualClock(rec.frames[0].stamp))
    source = _FramesWithEStop(io, at, before)
    source.estop.put(EStopState(False, "/anygoal/estop: no message yet"))  # what RosEStop says first
    recorder = McapRecorder(dst, rec.config)
    asyncio.run(lockstep_runtime(rec, io, source=source, estop=source.estop, events=[recorder]).run())
    recorder.close()


def test_a_recording_with_an_estop_replays_identically(run, tmp_path):
    engaged, released = (
        EStopState(True, "/anygoal/estop: engaged"),
        EStopState(False, "/anygoal/estop: released"),
    )
    _record_with_estop(
        run, tmp_path / "estop", at={3: [engaged], 11: [engaged]}, before={7: [released], 13: [released]}
    )
    rec = read_recording(tmp_path / "estop")
    kinds = [(s["kind"], s["engaged"]) for s in rec.safety]
    assert kinds.count(("estop", True)) == 2 and kinds.count(("estop", False)) == 3
    assert [s["causes"] for s in rec.safety if s["kind"] == "hold"] == [["estop"], ["estop"]]
    assert len(rec.actions) < len(read_recording(run).actions)  # no decisions while it was engaged
    assert any(s["state"] == "holding" for s in rec.statuses)
    report = replay(tmp_path / "estop")
    assert report.identical, report.mismatches
    assert report.statuses[0] == len(rec.statuses)
    # Without the e-stop states the replay decides on the held frames: they are what made it so.
    rewrite_msgs(tmp_path / "estop", tmp_path / "no_estop", SAFETY_TOPIC, None, drop=True)
    assert not replay(tmp_path / "no_estop").identical


def test_an_estop_engaged_before_the_first_frame_replays(run, tmp_path, capsys):
    engaged, released = EStopState(True, "test: engaged"), EStopState(False, "test: released")
    _record_with_estop(run, tmp_path / "early", at={}, before={0: [engaged], 4: [released]})
    rec = read_recording(tmp_path / "early")
    assert rec.actions[0].stamp == rec.frames[4].stamp  # the first decision once released
    code, _ = _replay_err(tmp_path / "early", capsys)
    assert code == EXIT_IDENTICAL


def test_a_format_1_recording_still_reads_and_replays(run, tmp_path):
    """Recordings made before status positions and the safety topic: their statuses cannot be
    placed, so they are not compared; everything else is."""
    from edge.runtime.recording_mcap import CONFIG_TOPIC

    def v1(i, msg):
        msg.data = json.dumps({**json.loads(msg.data), "format": "anygoal-mcap/1"})
        return msg

    rewrite_msgs(run, tmp_path / "head", CONFIG_TOPIC, v1)
    rewrite(
        tmp_path / "head", tmp_path / "v1", STATUS_TOPIC, lambda r: {k: r[k] for k in r if k != "position"}
    )
    rec = read_recording(tmp_path / "v1")
    assert rec.format == "anygoal-mcap/1"
    report = replay(tmp_path / "v1")
    assert report.identical, report.mismatches
    assert report.statuses == (0, len(rec.statuses)) and report.compared[rec.config.ros.action_topic] > 0
