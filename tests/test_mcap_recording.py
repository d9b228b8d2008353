"""MCAP recording: what the runtime's hooks see comes back exactly, in standard ROS 2 types."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip("rosbags", reason="the 'ros' extra (rosbags)")

from edge.config.loader import load
from edge.decision.actions import Action
from edge.decision.judge import JudgeAnswer
from edge.geometry.intrinsics import Intrinsics
from edge.geometry.transforms import Pose2D
from edge.mapping.goal_projector import GoalDetection
from edge.perception.interface import PerceptionOutput
from edge.runtime.interfaces import (
    ActionCommand,
    CameraFrame,
    GoalEvent,
    PerceptionRecord,
    PoseSample,
    SafetyEvent,
    VLMAnswerRecord,
    parse_goal,
)
from edge.runtime.recording_mcap import (
    McapRecorder,
    RecordingError,
    ns_to_seconds,
    read_recording,
    rle_decode,
    rle_encode,
    seconds_to_ns,
)

T0 = 1765620000.123456789  # a ROS (Unix) time: not representable in float64 to the nanosecond
INTR = Intrinsics(8, 6, 5.5, 5.25, 3.5, 2.5)


def _frame(i: int, rng) -> CameraFrame:
    depth = rng.uniform(0.3, 5.0, (6, 8)).astype(np.float32)
    depth[0, 0] = 0.0
    rgb = rng.integers(0, 256, (6, 8, 3), dtype=np.uint8)
    t = T0 + i / 15
    return CameraFrame(rgb, depth, t, INTR, seq=i, pose=PoseSample(Pose2D(0.1 * i, -0.3, 0.7 + i / 7), t))


@pytest.fixture
def recorded(tmp_path):
    cfg = load("go1")
    rng = np.random.default_rng(3)
    frames = [_frame(i, rng) for i in range(4)]
    poses = [PoseSample(Pose2D(1 / 3, 2 / 7, math.pi / 3 + 1e-12 * i), T0 + i / 100) for i in range(5)]
    mask = np.zeros((6, 8), bool)
    mask[2:4, 3:7] = True
    det = GoalDetection(mask, 0.73, "chair", np.arange(4, dtype=np.float32) / 3, 0.61, (3.0, 2.0, 7.0, 4.0))
    perc = [
        PerceptionRecord(0, frames[0].stamp, True, PerceptionOutput((det,), (det,), 0.42, {"detect": 3.5})),
        PerceptionRecord(1, frames[1].stamp, False, PerceptionOutput(None, (), None)),
    ]
    vlm = [
        VLMAnswerRecord(1, frames[2].stamp, JudgeAnswer(1, (0.25, 0.75), 0.9), "ok", {"caption": "a hall"}),
        VLMAnswerRecord(2, frames[3].stamp, None, "late"),
    ]
    image = rng.integers(0, 256, (20, 24, 3), dtype=np.uint8)
    goals = [
        GoalEvent("accepted", parse_goal({"object": "chair", "id": "g1", "max_steps": 40}), stamp=T0),
        GoalEvent("accepted", parse_goal({"image": image, "name": "mug", "id": "g2"}), stamp=T0 + 0.5),
        GoalEvent("rejected", None, "unknown goal key(s) colour", stamp=T0 + 0.6, raw='{"colour": 1}'),
    ]
    actions = [
        ActionCommand(
            Action.FORWARD, "running", 0, frames[0].stamp, 0, "g1", 0.5, {"mode": "explore", "s": 0.5}
        ),
        ActionCommand(None, "budget_exhausted:step_budget", 1, frames[1].stamp, 1, "g1", 0.5, None, 0.012),
    ]
    rec = McapRecorder(tmp_path / "run", cfg, frames="all")
    for g in goals:
        rec.on_goal(g)
    for f in frames:
        rec.on_frame(f)
    for p in poses:
        rec.on_pose(p)
    for p in perc:
        rec.on_perception(p)
    for v in vlm:
        rec.on_vlm_answer(v)
    for a in actions:
        rec.on_action(a)
    rec.on_status({"stamp": T0 + 1, "drops": {"frames": 2}})
    rec.close()
    assert rec.dropped == 0 and rec.error is None
    return tmp_path / "run", cfg, frames, poses, perc, vlm, goals, actions, image


def test_recording_reads_back_exactly(recorded):
    path, cfg, frames, poses, perc, vlm, _, actions, image = recorded
    r = read_recording(path)
    assert r.config == cfg
    assert len(r.frames) == len(frames)
    for got, want in zip(r.frames, frames, strict=True):
        assert got.stamp == want.stamp  # exact, although T0 has no exact nanosecond form
        np.testing.assert_array_equal(got.depth, want.depth)
        np.testing.assert_array_equal(got.rgb, want.rgb)
        assert got.intrinsics == want.intrinsics
        assert got.pose == want.pose  # yaw bit-exact (a quaternion could not carry it)
    assert r.poses == poses
    assert [(p.frame_seq, p.stamp, p.detect) for p in r.perception] == [
        (0, perc[0].stamp, True),
        (1, perc[1].stamp, False),
    ]
    d0, w0 = r.perception[0].output.goal_detections[0], perc[0].output.goal_detections[0]
    np.testing.assert_array_equal(d0.mask, w0.mask)
    assert (d0.confidence, d0.label, d0.match_score, d0.box) == (0.73, "chair", 0.61, (3.0, 2.0, 7.0, 4.0))
    np.testing.assert_array_equal(d0.embedding, w0.embedding)
    assert d0.embedding.dtype == np.float32
    assert r.perception[0].output.relevance == 0.42
    assert r.perception[1].output.goal_detections is None
    assert r.vlm == vlm
    assert r.actions == actions
    reqs = r.goal_requests()
    assert [q.goal_id for _, q in reqs] == ["g1", "g2"]
    assert reqs[0][1].max_steps == 40 and reqs[0][0] is None  # accepted before any frame
    np.testing.assert_array_equal(reqs[1][1].image, image)
    assert [e["kind"] for e in r.goal_events] == ["accepted", "accepted", "rejected"]
    assert r.goal_events[2]["reason"] == "unknown goal key(s) colour"


def test_recording_is_a_standard_rosbag2_mcap(recorded):
    from rosbags.highlevel import AnyReader

    path, cfg, *_ = recorded
    assert (path / "metadata.yaml").is_file()
    mcap = path / "run.mcap"
    assert mcap.read_bytes()[:8] == b"\x89MCAP0\r\n"
    with AnyReader([path]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert types[cfg.ros.color_topic] == "sensor_msgs/msg/Image"
    assert types[cfg.ros.depth_topic] == "sensor_msgs/msg/Image"
    assert types[cfg.ros.camera_info_topic] == "sensor_msgs/msg/CameraInfo"
    assert types[cfg.ros.pose_topic] == "geometry_msgs/msg/PoseStamped"
    assert types[cfg.ros.action_topic] == "std_msgs/msg/UInt8"
    assert types[cfg.ros.trace_topic] == "std_msgs/msg/String"
    assert counts[cfg.ros.action_topic] == 1  # the budget-exhausted decision has no discrete action
    assert counts[cfg.ros.depth_topic] == 4
    # The single .mcap file reads on its own as well.
    assert len(read_recording(mcap).frames) == 4


def test_by_default_only_the_frames_perception_ran_on_are_written(tmp_path):
    cfg = load("go1")
    rng = np.random.default_rng(5)
    frames = [_frame(i, rng) for i in range(12)]
    rec = McapRecorder(tmp_path / "used", cfg, hold_frames=4)
    for f in frames:
        rec.on_frame(f)
        if f.seq in (3, 9):  # perception takes the newest frame now and then
            rec.on_perception(PerceptionRecord(f.seq, f.stamp, True, PerceptionOutput(None)))
    rec.on_perception(PerceptionRecord(0, frames[0].stamp, True, PerceptionOutput(None)))  # long gone
    rec.close()
    r = read_recording(tmp_path / "used")
    assert [f.stamp for f in r.frames] == [frames[3].stamp, frames[9].stamp]
    np.testing.assert_array_equal(r.frames[1].depth, frames[9].depth)
    assert len(r.perception) == 3  # the record of a frame no longer held is kept, its pixels are not


def test_bad_recordings_are_named_errors(tmp_path):
    with pytest.raises(RecordingError, match="no such recording"):
        read_recording(tmp_path / "missing.mcap")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x89MCAP0\r\n" + b"\0" * 40)
    with pytest.raises(RecordingError, match=r"junk\.mcap: not a readable"):
        read_recording(junk)


@given(st.floats(min_value=4.6e6, max_value=4e9), st.integers(0, 10**7))
@settings(max_examples=300, deadline=None)
def test_stamps_round_trip_through_nanoseconds_exactly(unix_t, ticks):
    """Exact for ROS (Unix) times, whose float spacing exceeds a nanosecond, and for simulator
    clocks on binary fractions of a second; other stamps come back within half a nanosecond."""
    assert ns_to_seconds(seconds_to_ns(unix_t)) == unix_t
    sim_t = ticks * 0.5
    assert ns_to_seconds(seconds_to_ns(sim_t)) == sim_t
    assert abs(ns_to_seconds(seconds_to_ns(unix_t / 3e5)) - unix_t / 3e5) <= 0.5e-9 + 1e-12


@given(st.integers(1, 12), st.integers(1, 12), st.data())
@settings(max_examples=100, deadline=None)
def test_mask_run_lengths_round_trip(h, w, data):
    bits = data.draw(st.lists(st.booleans(), min_size=h * w, max_size=h * w))
    mask = np.array(bits, bool).reshape(h, w)
    enc = rle_encode(mask)
    assert sum(enc["runs"]) == h * w
    np.testing.assert_array_equal(rle_decode(enc), mask)


def _log_times(path) -> list[int]:
    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as reader:
        return [ns for _, ns, _ in reader.messages()]


def test_every_message_is_logged_in_the_frames_time_base(tmp_path):
    """The runtime's own clock (monotonic on a robot) is not the frames' (ROS time): config, goal
    events, statuses and safety events are logged at the newest frame's stamp, the first frame's
    for those before it; their runtime-clock stamps stay in their JSON."""
    cfg = load("go1")
    rng = np.random.default_rng(8)
    frames = [_frame(i, rng) for i in range(6)]
    image = rng.integers(0, 256, (20, 24, 3), dtype=np.uint8)
    goal = parse_goal({"image": image, "name": "mug", "id": "g2"})
    rec = McapRecorder(tmp_path / "run", cfg, frames="all")
    rec.on_safety(SafetyEvent("estop", "no message yet", stamp=5.0))
    rec.on_goal(GoalEvent("accepted", goal, stamp=5.25))
    rec.on_status({"state": "idle"})
    for f in frames:
        rec.on_frame(f)
        rec.on_status({"state": "running"})
    rec.on_goal(GoalEvent("finished", goal, "shutdown", stamp=9.0))
    rec.close()
    times = _log_times(tmp_path / "run")
    first, last = seconds_to_ns(frames[0].stamp), seconds_to_ns(frames[-1].stamp)
    assert (min(times), max(times)) == (first, last)  # the bag spans the run, not 56 years
    r = read_recording(tmp_path / "run")
    np.testing.assert_array_equal(r.goal_requests()[0][1].image, image)  # still paired with its event
    assert [e["stamp_ns"] for e in r.goal_events] == [5_250_000_000, 9_000_000_000]
    assert r.statuses[0]["position"] == {"after_frame_ns": None, "stepped": False, "key": [1, 1, 0, []]}
    assert r.safety[0]["kind"] == "estop" and r.safety[0]["stamp_ns"] == 5_000_000_000


def _damage_chunk(mcap) -> None:
    """Overwrite the middle of the compressed records of the file's middle chunk."""
    data = bytearray(mcap.read_bytes())
    chunks, pos = [], 8  # after the magic: records of opcode (1 byte), length (8), content
    while pos + 9 <= len(data) and data[pos] != 0x02:  # up to the footer
        length = int.from_bytes(data[pos + 1 : pos + 9], "little")
        if data[pos] == 0x06:  # chunk: 3 x u64 times/size, u32 crc, compression string, records
            p = pos + 9 + 28
            p += 4 + int.from_bytes(data[p : p + 4], "little")
            chunks.append((p + 8, int.from_bytes(data[p : p + 8], "little")))
        pos += 9 + length
    start, size = chunks[len(chunks) // 2]
    assert len(chunks) > 2 and size > 100
    data[start + size // 2 : start + size // 2 + 64] = bytes(64)
    mcap.write_bytes(bytes(data))


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory):
    from mcap_helpers import record_sim

    path = tmp_path_factory.mktemp("mcap") / "run"
    record_sim(path, max_steps=6)
    return path


def _one_line(path, capsys) -> str:
    from edge.cli import main as edge_main
    from edge.runtime.replay import EXIT_BAD_RECORDING

    capsys.readouterr()
    assert edge_main(["replay", str(path)]) == EXIT_BAD_RECORDING
    out = capsys.readouterr()
    assert out.out == "" and out.err.count("\n") == 1, out.err  # one line, no traceback
    return out.err.strip()


def test_a_damaged_chunk_is_one_line_naming_topic_and_message(tmp_path, capsys):
    import re

    from mcap_helpers import record_sim

    record_sim(tmp_path / "long", max_steps=40)  # a few 1 MiB chunks
    _damage_chunk(tmp_path / "long" / "long.mcap")
    line = _one_line(tmp_path / "long", capsys)
    where = re.escape(str(tmp_path / "long"))
    found = re.fullmatch(rf"edge replay: {where}: topic /\S+ message (\d+): unreadable \(.+\)", line)
    assert found and int(found.group(1)) > 0, line  # the messages before the damaged chunk read


def test_a_cut_file_is_one_line(sim_run, tmp_path, capsys):
    mcap = tmp_path / "cut.mcap"
    data = (sim_run / "run.mcap").read_bytes()
    mcap.write_bytes(data[: len(data) * 3 // 5])
    assert _one_line(mcap, capsys).startswith(f"edge replay: {mcap}: ")


def _rename_detect(r):
    r["detekt"] = r.pop("detect")
    return r


@pytest.mark.parametrize(
    ("topic", "k", "edit", "why"),
    [
        ("/anygoal/perception", 3, _rename_detect, "missing key 'detect'"),
        ("trace", 2, lambda r: {**r, "seq": "3"}, "key 'seq': expected an integer, got '3'"),
        ("trace", 4, lambda r: {**r, "action": "JUMP"}, "key 'action': unknown action 'JUMP'"),
        ("/anygoal/status", 1, lambda r: [r], "expected a JSON object, got [{"),
        (
            "goals",
            0,
            lambda r: {**r, "request": {**r["request"], "preempt": "yes"}},
            "request: key 'preempt': expected true or false, got 'yes'",
        ),
        (
            "/anygoal/mapped",
            5,
            lambda r: {**r, "pose": [1.0, 2.0]},
            "key 'pose': expected [x, y, yaw], got [1.0, 2.0]",
        ),
    ],
)
def test_a_malformed_record_is_one_line_naming_topic_message_and_key(
    sim_run, tmp_path, capsys, topic, k, edit, why
):
    import json

    from mcap_helpers import rewrite_msgs

    ros = read_recording(sim_run).config.ros
    topic = {"trace": ros.trace_topic, "goals": ros.goal_events_topic}.get(topic, topic)

    def on_msg(i, msg):
        if i == k:
            msg.data = json.dumps(edit(json.loads(msg.data)))
        return msg

    rewrite_msgs(sim_run, tmp_path / "bad", topic, on_msg)
    line = _one_line(tmp_path / "bad", capsys)
    assert line.startswith(f"edge replay: {tmp_path / 'bad'}: topic {topic} message {k}: {why}")


def test_a_damaged_image_is_one_line(sim_run, tmp_path, capsys):
    from mcap_helpers import rewrite_msgs

    ros = read_recording(sim_run).config.ros

    def cut(i, msg):
        if i == 2:
            msg.data = msg.data[:-4]
        return msg

    rewrite_msgs(sim_run, tmp_path / "bad", ros.depth_topic, cut)
    line = _one_line(tmp_path / "bad", capsys)
    assert line.startswith(f"edge replay: {tmp_path / 'bad'}: topic {ros.depth_topic} message 2: ")
