"""Parity recordings: a whole recording replays identically; a cut, reordered, edited or partial one
is refused with one line naming what is missing; decision and observation changes are caught."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys

import numpy as np
import pytest
from helpers import reseal, shoot
from recording_helpers import (
    BOXES,
    CHAIR,
    GOALS,
    event_lines,
    read_manifest,
    record,
    recording_cfg,
    write_event_lines,
)

from edge.decision.agent import Observation
from edge.geometry.transforms import Pose2D
from sim_harness.cli import main
from sim_harness.recording import VERSION, Recorder, end_of, replay, verify
from sim_harness.team import Team


def test_manifest_states_what_the_recording_holds(parity_recording):
    man = json.loads((parity_recording / "manifest.json").read_text())
    assert man["complete"] and man["version"] == VERSION == 2
    assert [(g["index"], g["category"], g["modality"], g["steps"], g["end"]) for g in man["goals"]] == [
        (0, "chair", "object", 5, "agents_done"),
        (1, "sofa", "description", 5, "agents_done"),
        (2, "chair", "image", 5, "agents_done"),
    ]
    assert man["steps"] == 15 and man["counts"] == {"goal": 3, "step": 15}
    assert man["events"]["lines"] == 18 == len(event_lines(parity_recording))
    meta = json.loads((parity_recording / "meta.json").read_text())
    assert (meta["format"], meta["agents"], meta["event_types"]) == ("anygoal-recording", 2, ["goal", "step"])


def test_whole_recording_replays_identically(parity_recording):
    report = replay(parity_recording)
    assert report.identical and report.problem is None and report.mismatches == []
    assert report.steps == 15


def test_image_goal_and_detections_round_trip(parity_recording):
    _, _, events = verify(parity_recording)
    img = [e for e in events if e["type"] == "goal"][2]["image"]
    np.testing.assert_array_equal(np.load(parity_recording / "obs" / img), GOALS[2].image)
    from sim_harness.recording import load_observations

    with np.load(parity_recording / "obs" / "000000.npz") as z:
        a, b = load_observations(z, 2)
    depth, ids = shoot(recording_cfg(), BOXES, Pose2D(0.0, 0.0, 0.0))
    np.testing.assert_array_equal(a.depth, depth)
    np.testing.assert_array_equal(a.goal_detections[0].mask, ids == CHAIR.id)
    assert (a.goal_detections[0].confidence, a.goal_detections[0].label) == (0.8, "chair")
    assert [d.label for d in a.object_detections] == ["sofa"] and b.object_detections == ()
    assert a.relevance == 0.25 and b.relevance is None
    with np.load(parity_recording / "obs" / "000001.npz") as z:
        assert load_observations(z, 2)[0].goal_detections is None  # the detector did not run


def test_cut_in_half_is_refused(recording_copy):
    lines = event_lines(recording_copy)
    write_event_lines(recording_copy, lines[:9])  # goal 0 (6 lines), goal 1 and 2 of its 5 steps
    report = replay(recording_copy)
    assert not report.identical and report.steps == 0
    assert (
        report.problem
        == f"{recording_copy / 'events.jsonl'}:9: goal 1 has 2 of its 5 steps (cut or lines missing)"
    )


def test_cut_mid_line_is_refused(recording_copy):
    raw = (recording_copy / "events.jsonl").read_bytes()
    (recording_copy / "events.jsonl").write_bytes(raw[: len(raw) // 2])
    problem = replay(recording_copy).problem
    assert problem.startswith(f"{recording_copy / 'events.jsonl'}:") and "not a JSON line" in problem
    assert "the manifest lists 18 lines" in problem


def _swap(lines, i, j):
    lines = list(lines)
    lines[i], lines[j] = lines[j], lines[i]
    return lines


@pytest.mark.parametrize(
    ("edit", "where", "expected"),
    [
        (  # goals 0 and 1 whole; goal 2 gone
            lambda lines: lines[:12],
            "",
            "cut after line 12 of 18: goals 2-2 of 3 missing (from image 'chair', 5 steps)",
        ),
        (
            lambda lines: lines[:6] + lines[12:],
            ":7",
            "goal 2 ('chair') where goal 1 ('sofa') was expected (reordered or missing lines)",
        ),
        (
            lambda lines: _swap(lines, 2, 3),
            ":3",
            "step 2 of goal 0 where step 1 of goal 0 was expected (reordered or missing lines)",
        ),
        (
            lambda lines: lines[:3] + lines[4:],
            ":4",
            "step 3 of goal 0 where step 2 of goal 0 was expected (reordered or missing lines)",
        ),
        (
            lambda lines: lines[1:],
            ":1",
            "step 0 before any goal (lines missing)",
        ),
    ],
    ids=["last goal removed", "middle goal removed", "steps reordered", "step dropped", "goal line dropped"],
)
def test_missing_or_reordered_lines_are_refused(recording_copy, edit, where, expected):
    write_event_lines(recording_copy, edit(event_lines(recording_copy)))
    assert replay(recording_copy).problem == f"{recording_copy / 'events.jsonl'}{where}: {expected}"


def _halve_depth(obs):
    """Agent 0's depth at half range: what another camera could have reported."""
    with np.load(obs) as z:
        arrays = dict(z)
    arrays["a0_depth"] = np.where(arrays["a0_depth"] > 0, arrays["a0_depth"] * 0.5, 0).astype(np.float32)
    np.savez_compressed(obs, **arrays)


def test_changed_observation_is_caught_by_its_digest(recording_copy):
    obs = recording_copy / "obs" / "000003.npz"
    _halve_depth(obs)
    assert (
        replay(recording_copy).problem
        == f"{obs}: differs from the digest recorded at {recording_copy / 'events.jsonl'}:5"
    )


def test_changed_observation_changes_the_decisions(recording_copy):
    """Re-sealed, the edit is what another camera would have given: the runtime must decide otherwise."""
    obs = recording_copy / "obs" / "000001.npz"
    _halve_depth(obs)
    reseal(recording_copy)
    report = replay(recording_copy)
    assert report.problem is None and not report.identical
    assert report.mismatches[0].startswith("events.jsonl:3: step 1: ")


def test_missing_observation_file_is_refused(recording_copy):
    (recording_copy / "obs" / "000014.npz").unlink()
    assert (
        replay(recording_copy).problem
        == f"{recording_copy / 'obs' / '000014.npz'}: missing (the observations of step 14)"
    )


def test_trace_only_change_is_caught(recording_copy):
    lines = event_lines(recording_copy)
    rec = json.loads(lines[2])
    assert rec["type"] == "step"
    rec["traces"][1]["mode"] = "goal" if rec["traces"][1].get("mode") != "goal" else "explore"
    lines[2] = json.dumps(rec) + "\n"
    write_event_lines(recording_copy, lines)
    assert replay(recording_copy).problem == (
        f"{recording_copy / 'events.jsonl'}: content differs from the manifest's digest"
        " (18 lines, manifest 18): edited or reordered"
    )
    reseal(recording_copy)  # as if recorded by code whose traces differ while its actions do not
    report = replay(recording_copy)
    assert report.problem is None
    assert report.mismatches == ["events.jsonl:3: step 1: decision trace differs"]


def test_changed_action_is_caught(recording_copy):
    lines = event_lines(recording_copy)
    rec = json.loads(lines[1])
    rec["actions"][0] = "TURN_RIGHT" if rec["actions"][0] != "TURN_RIGHT" else "TURN_LEFT"
    lines[1] = json.dumps(rec) + "\n"
    write_event_lines(recording_copy, lines)
    reseal(recording_copy)
    (first,) = replay(recording_copy, max_report=1).mismatches
    assert first.startswith("events.jsonl:2: step 0: actions [") and "!= recorded [" in first


def test_manifest_end_of_subtask_is_checked(recording_copy):
    man = json.loads((recording_copy / "manifest.json").read_text())
    man["goals"][0]["end"] = "stop"
    (recording_copy / "manifest.json").write_text(json.dumps(man))
    assert replay(recording_copy).problem == (
        f"{recording_copy / 'events.jsonl'}:7: goal 0 ends by agents_done, the manifest says stop"
    )


def test_crashed_run_is_a_partial_recording(tmp_path):
    root = tmp_path / "rec"
    with pytest.raises(RuntimeError, match="camera unplugged"):
        record(root, fail_at=7, agents=1)
    man = json.loads((root / "manifest.json").read_text())
    assert not man["complete"] and man["goals"][-1]["end"] == "interrupted"
    assert replay(root).problem == (
        f"{root}: partial recording: the run stopped during goal 1 after 7 steps "
        "(RuntimeError: camera unplugged)"
    )


def test_recording_never_closed_is_refused(recording_copy):
    (recording_copy / "manifest.json").unlink()
    assert replay(recording_copy).problem == (
        f"{recording_copy / 'manifest.json'}: missing"
        " (the recording was never closed: the run did not finish)"
    )


def test_other_format_versions_are_refused(recording_copy):
    meta = json.loads((recording_copy / "meta.json").read_text())
    del meta["format"], meta["version"]  # what version 1 wrote
    (recording_copy / "meta.json").write_text(json.dumps(meta))
    assert replay(recording_copy).problem == (
        f"{recording_copy / 'meta.json'}: anygoal-recording version 1; this replay reads anygoal-recording "
        "version 2 (record again)"
    )


def test_unknown_event_type_is_refused(recording_copy):
    lines = event_lines(recording_copy)
    write_event_lines(
        recording_copy, [*lines[:2], json.dumps({"type": "vlm", "answer": "A"}) + "\n", *lines[2:]]
    )
    reseal(recording_copy)
    assert replay(recording_copy).problem == (
        f"{recording_copy / 'events.jsonl'}:3: unknown event type 'vlm' (format 2 has goal, step)"
    )


def test_malformed_manifest_is_refused(recording_copy):
    (recording_copy / "manifest.json").write_text(
        json.dumps({"format": "anygoal-recording", "version": 2, "complete": True})
    )
    assert "malformed manifest" in replay(recording_copy).problem


@pytest.mark.parametrize(
    ("actions", "end"),
    [(["FORWARD", "STOP"], "stop"), ([None, None], "agents_done"), ([None, "FORWARD"], "step_cap")],
)
def test_end_of_a_subtask(actions, end):
    assert end_of(actions) == end


def test_replay_cli_exit_status(parity_recording, recording_copy, capsys):
    assert main(["replay", str(parity_recording)]) == 0
    assert capsys.readouterr().out == "replay identical: 15 steps, every action and decision trace matched\n"
    lines = event_lines(recording_copy)
    rec = json.loads(lines[2])
    rec["traces"][0]["decision_marker"] = 1
    lines[2] = json.dumps(rec) + "\n"
    write_event_lines(recording_copy, lines)
    reseal(recording_copy)
    differs = subprocess.run(  # the real command line, as CI runs it
        [sys.executable, "-m", "sim_harness", "replay", str(recording_copy)], capture_output=True, text=True
    )
    assert differs.returncode == 1 and differs.stdout == ""
    assert differs.stderr.splitlines() == [
        "events.jsonl:3: step 1: decision trace differs",
        "replay differs after 15 steps",
    ]
    write_event_lines(recording_copy, lines[:5])
    assert main(["replay", str(recording_copy)]) == 1
    assert capsys.readouterr().err == (
        f"replay refused: {recording_copy / 'events.jsonl'}:5:"
        " goal 0 has 4 of its 5 steps (cut or lines missing)\n"
    )
    assert main(["replay", str(recording_copy / "nowhere")]) == 1
    assert (
        capsys.readouterr().err
        == f"replay refused: {recording_copy / 'nowhere'}: not a recording directory\n"
    )


def test_poses_and_stamps_round_trip(parity_recording):
    from sim_harness.recording import load_observations

    with np.load(parity_recording / "obs" / "000000.npz") as z:
        a, b = load_observations(z, 2)
    assert (a.pose, b.pose) == (Pose2D(0.0, 0.0, 0.0), Pose2D(-0.5, 0.5, math.pi / 2))
    assert a.stamp == b.stamp == 0.0
    with np.load(parity_recording / "obs" / "000002.npz") as z:
        assert load_observations(z, 2)[1].stamp == 1.0


def test_a_goal_without_steps_and_the_events_on_disk_as_they_go(tmp_path):
    cfg = recording_cfg()
    team = Team(cfg, 1)
    rec = Recorder(tmp_path / "r", cfg, 1)
    with pytest.raises(RuntimeError, match=r"^Recorder\.step before any goal$"):
        rec.step([], [])
    rec.goal(GOALS[0], 0.0, 3)  # a goal the run skipped: no steps
    rec.goal(GOALS[1], 0.0, 3)
    team.start_goal(GOALS[1], 0.0, 3)
    pose = Pose2D(0.0, 0.0, 0.0)
    obs = [Observation(shoot(cfg, BOXES, pose)[0], pose, 0.0)]
    rec.step(obs, team.step(obs))
    assert len((tmp_path / "r" / "events.jsonl").read_text().splitlines()) == 3  # flushed line by line
    rec.close()
    rec.close("a later error")  # closing twice changes nothing
    man = read_manifest(tmp_path / "r")
    assert man["complete"] and man["error"] is None
    assert [(g["steps"], g["end"]) for g in man["goals"]] == [(0, "no_steps"), (1, "step_cap")]
    report = replay(tmp_path / "r")
    assert report.identical and report.steps == 1


def test_runner_style_finally_marks_the_recording_partial(tmp_path):
    rec = Recorder(tmp_path / "r", recording_cfg(), 1)
    rec.goal(GOALS[0], 0.0, 3)
    with pytest.raises(KeyError):
        try:
            raise KeyError("backend lost the scene")
        finally:
            rec.close()  # what runner.run does
    man = read_manifest(tmp_path / "r")
    assert not man["complete"] and man["error"] == "KeyError: 'backend lost the scene'"
    assert replay(tmp_path / "r").problem == (
        f"{tmp_path / 'r'}: partial recording: the run stopped during goal 0 after 0 steps "
        "(KeyError: 'backend lost the scene')"
    )


def test_a_killed_run_leaves_no_manifest_even_over_an_old_one(parity_recording, tmp_path):
    root = tmp_path / "r"
    shutil.copytree(parity_recording, root)
    rec = Recorder(root, recording_cfg(), 1)  # recording again into the same directory, then SIGKILL
    rec.goal(GOALS[0], 0.0, 3)
    assert replay(root).problem == (
        f"{root / 'manifest.json'}: missing (the recording was never closed: the run did not finish)"
    )


def test_partial_recording_before_any_goal(tmp_path):
    rec = Recorder(tmp_path / "r", recording_cfg(), 1)
    rec.close("OSError: disk full")
    assert (
        replay(tmp_path / "r").problem
        == f"{tmp_path / 'r'}: partial recording: the run stopped (OSError: disk full)"
    )
