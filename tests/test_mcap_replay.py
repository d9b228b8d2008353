"""``edge replay``: the runtime on a recording must decide exactly as recorded."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("rosbags", reason="the 'ros' extra (rosbags)")

from mcap_helpers import SeededJudge, record_sim, rewrite

from edge.cli import main as edge_main
from edge.decision.actions import Action
from edge.runtime.recording_mcap import read_recording
from edge.runtime.replay import EXIT_BAD_RECORDING, EXIT_IDENTICAL, EXIT_MISMATCH, replay

DATA = Path(__file__).parent / "data"
BUNDLED = DATA / "sim_replay"


def test_bundled_simulator_recording_replays_to_identical_actions():
    """The sim-parity regression on the robot side (CI): made by tests/data/make_sim_replay.sh."""
    size = sum(p.stat().st_size for p in BUNDLED.iterdir())
    assert size < 2_000_000
    rec = read_recording(BUNDLED)
    report = replay(BUNDLED)
    assert report.identical, report.mismatches
    assert report.decisions == report.recorded == len(rec.actions) > 300
    kinds = {a.action for a in rec.actions}
    assert {Action.STOP, Action.FORWARD, Action.TURN_LEFT, Action.TURN_RIGHT, None} <= kinds
    assert sum(1 for p in rec.perception if p.output.goal_detections) > 0  # goals were seen
    assert {r.kind for _, r in rec.goal_requests()} == {"object", "description", "image"}


def test_replay_uses_the_recorded_vlm_answers(tmp_path):
    record_sim(tmp_path / "vlm", judge=SeededJudge(7))
    rec = read_recording(tmp_path / "vlm")
    assert len(rec.vlm) > 0 and all(v.answer is not None for v in rec.vlm)
    report = replay(tmp_path / "vlm")
    assert report.identical, report.mismatches
    # Different answers (uniform over the frontiers, gate shut) give different decisions.
    cfg = rec.config

    def flatten(r):
        n = len(r["answer"]["p_vlm"])
        r["answer"]["p_vlm"] = [1.0 / n] * n
        r["answer"]["gate"] = 0.0
        return r

    rewrite(tmp_path / "vlm", tmp_path / "flat", cfg.ros.vlm_topic, flatten)
    assert not replay(tmp_path / "flat").identical


def test_replay_uses_the_recorded_stop_confirmations(tmp_path):
    record_sim(tmp_path / "confirm", judge=SeededJudge(3), max_steps=200, confirm=True)
    rec = read_recording(tmp_path / "confirm")
    confirms = [v for v in rec.vlm if v.answer is not None and v.answer.p_vlm == ()]
    assert confirms and rec.config.vlm.confirm_stops  # stops were asked about, and recorded
    report = replay(tmp_path / "confirm")
    assert report.identical, report.mismatches

    def refuse(r):  # every confirmation a firm No: the recorded STOPs no longer happen
        if r["answer"] is not None and r["answer"]["p_vlm"] == []:
            r["answer"]["gate"] = 0.0
        return r

    rewrite(tmp_path / "confirm", tmp_path / "refused", rec.config.ros.vlm_topic, refuse)
    assert not replay(tmp_path / "refused").identical


def test_a_changed_recorded_action_is_reported(tmp_path, capsys):
    record_sim(tmp_path / "run", max_steps=6)
    assert edge_main(["replay", str(tmp_path / "run")]) == EXIT_IDENTICAL
    cfg = read_recording(tmp_path / "run").config

    def flip(r):
        if r["seq"] == 3:
            r["action"] = "TURN_LEFT" if r["action"] != "TURN_LEFT" else "TURN_RIGHT"
        return r

    rewrite(tmp_path / "run", tmp_path / "bad", cfg.ros.trace_topic, flip)
    capsys.readouterr()
    assert edge_main(["replay", str(tmp_path / "bad")]) == EXIT_MISMATCH
    err = capsys.readouterr().err
    assert f"{cfg.ros.trace_topic} message 2 (decision 3, frame at " in err and ": action: replay '" in err
    assert "recorded 'TURN_" in err


def test_unreadable_recordings_exit_with_one_line(tmp_path, capsys):
    assert edge_main(["replay", str(tmp_path / "nope.mcap")]) == EXIT_BAD_RECORDING
    assert capsys.readouterr().err.strip() == f"edge replay: {tmp_path / 'nope.mcap'}: no such recording"


def test_compare_names_the_first_differing_field():
    from edge.runtime.interfaces import ActionCommand
    from edge.runtime.replay_compare import Report, compare_traces, first_difference

    def cmd(seq, action, trace, latency=0.0):
        return ActionCommand(action, "running", seq, seq * 0.5, seq, "g", 0.5, trace, latency)

    a = [cmd(1, Action.FORWARD, {"x": 1}, 0.25), cmd(2, Action.TURN_LEFT, {"e": {"f": [1.0, 2.0]}})]
    b = [
        cmd(1, Action.FORWARD, {"x": 1}),
        cmd(2, Action.TURN_LEFT, {"e": {"f": [1.0, 3.0]}}),
        cmd(3, Action.STOP, None),
    ]
    report = Report(10)
    compare_traces(report, "/t", a, b)
    assert report.finish() == [  # latency_s is wall-clock timing: not compared
        "/t message 1 (decision 2, frame at 1.0): trace.e.f[1]: replay 2.0, recorded 3.0",
        "/t: 2 messages replayed, 3 recorded",
    ]
    assert report.compared == {"/t": 2}
    nan = float("nan")
    assert first_difference({"a": [nan, 1]}, {"a": [nan, 1]}) is None
    assert first_difference({"a": 1}, {"a": 1.0}) == ("a", 1, 1.0)
    assert first_difference({"a": [1]}, {"a": [1, 2]}) == ("a (length)", 1, 2)
    assert first_difference({"a": 1}, {}) is not None
