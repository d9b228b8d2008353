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
from helpers import level_cfg, reseal, shoot

from edge.decision.agent import Observation
from edge.decision.goals import Goal
from edge.demo.boxworld import Box, move, room_walls
from edge.geometry.transforms import Pose2D
from edge.mapping.goal_projector import GoalDetection
from sim_harness.cli import main
from sim_harness.recording import VERSION, Recorder, end_of, replay, verify
from sim_harness.team import Team

CHAIR = Box(2.0, 0.8, 0.0, 2.5, 1.3, 0.9, id=7, label="chair")
SOFA = Box(-2.2, -2.0, 0.0, -1.2, -1.4, 0.8, id=8, label="sofa")
BOXES = [*room_walls(-3.0, -3.0, 3.0, 3.0), CHAIR, SOFA]
GOALS = [
    Goal("object", "chair"),
    Goal("description", "sofa", text="the grey sofa by the wall"),
    Goal("image", "chair", image=np.arange(48, dtype=np.uint8).reshape(4, 4, 3)),
]
STEPS = 4  # per goal: the agents' budget, so each goal has 5 steps (the last one says "done")


def _cfg():
    return level_cfg(
        **{"camera.width": 64, "camera.height": 48, "camera.depth_downsample": 1, "camera.hfov_deg": 87.0}
    )


def record(root, fail_at: int | None = None, agents: int = 2):
    """A two-agent team in a small room, three goals (one of each modality). Detections on every
    other step, object detections and relevance on some, so every packed field is exercised."""
    cfg = _cfg()
    team = Team(cfg, agents)
    poses = [Pose2D(0.0, 0.0, 0.0), Pose2D(-0.5, 0.5, math.pi / 2)][:agents]
    stamp, t = 0.0, 0
    with Recorder(root, cfg, agents) as rec:
        for goal in GOALS:
            team.start_goal(goal, stamp, STEPS)
            rec.goal(goal, stamp, STEPS)
            while True:
                if t == fail_at:
                    raise RuntimeError("camera unplugged")
                obs = []
                for i, pose in enumerate(poses):
                    depth, ids = shoot(cfg, BOXES, pose)
                    dets = None if t % 2 else (GoalDetection(ids == CHAIR.id, 0.8, "chair"),)
                    objs = (GoalDetection(ids == SOFA.id, 0.7, "sofa"),) if i == 0 else ()
                    rel = None if i else 0.25 + 0.1 * (t % 3)
                    obs.append(
                        Observation(
                            depth, pose, stamp, goal_detections=dets, object_detections=objs, relevance=rel
                        )
                    )
                results = team.step(obs)
                rec.step(obs, results)
                stamp += 0.5
                t += 1
                if all(r.action is None for r in results) or any(
                    r.action and r.action.name == "STOP" for r in results
                ):
                    break
                poses = [
                    p if r.action is None else move(BOXES, p, int(r.action), 0.25, math.radians(30), 0.17)
                    for p, r in zip(poses, results, strict=True)
                ]
    return root


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    return record(tmp_path_factory.mktemp("rec") / "recording")


@pytest.fixture
def copy(recording, tmp_path):
    dst = tmp_path / "rec"
    shutil.copytree(recording, dst)
    return dst


def _lines(root):
    return (root / "events.jsonl").read_text().splitlines(keepends=True)


def _write_lines(root, lines):
    (root / "events.jsonl").write_text("".join(lines))


def test_manifest_states_what_the_recording_holds(recording):
    man = json.loads((recording / "manifest.json").read_text())
    assert man["complete"] and man["version"] == VERSION == 2
    assert [(g["index"], g["category"], g["modality"], g["steps"], g["end"]) for g in man["goals"]] == [
        (0, "chair", "object", 5, "agents_done"),
        (1, "sofa", "description", 5, "agents_done"),
        (2, "chair", "image", 5, "agents_done"),
    ]
    assert man["steps"] == 15 and man["counts"] == {"goal": 3, "step": 15}
    assert man["events"]["lines"] == 18 == len(_lines(recording))
    meta = json.loads((recording / "meta.json").read_text())
    assert (meta["format"], meta["agents"], meta["event_types"]) == ("anygoal-recording", 2, ["goal", "step"])


def test_whole_recording_replays_identically(recording):
    report = replay(recording)
    assert report.identical and report.problem is None and report.mismatches == []
    assert report.steps == 15


def test_image_goal_and_detections_round_trip(recording):
    _, _, events = verify(recording)
    img = [e for e in events if e["type"] == "goal"][2]["image"]
    np.testing.assert_array_equal(np.load(recording / "obs" / img), GOALS[2].image)
    from sim_harness.recording import load_observations

    with np.load(recording / "obs" / "000000.npz") as z:
        a, b = load_observations(z, 2)
    depth, ids = shoot(_cfg(), BOXES, Pose2D(0.0, 0.0, 0.0))
    np.testing.assert_array_equal(a.depth, depth)
    np.testing.assert_array_equal(a.goal_detections[0].mask, ids == CHAIR.id)
    assert (a.goal_detections[0].confidence, a.goal_detections[0].label) == (0.8, "chair")
    assert [d.label for d in a.object_detections] == ["sofa"] and b.object_detections == ()
    assert a.relevance == 0.25 and b.relevance is None
    with np.load(recording / "obs" / "000001.npz") as z:
        assert load_observations(z, 2)[0].goal_detections is None  # the detector did not run


def test_cut_in_half_is_refused(copy):
    lines = _lines(copy)
    _write_lines(copy, lines[:9])  # goal 0 (6 lines), goal 1 and 2 of its 5 steps
    report = replay(copy)
    assert not report.identical and report.steps == 0
    assert report.problem == f"{copy / 'events.jsonl'}:9: goal 1 has 2 of its 5 steps (cut or lines missing)"


def test_cut_mid_line_is_refused(copy):
    raw = (copy / "events.jsonl").read_bytes()
    (copy / "events.jsonl").write_bytes(raw[: len(raw) // 2])
    problem = replay(copy).problem
    assert problem.startswith(f"{copy / 'events.jsonl'}:") and "not a JSON line" in problem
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
def test_missing_or_reordered_lines_are_refused(copy, edit, where, expected):
    _write_lines(copy, edit(_lines(copy)))
    assert replay(copy).problem == f"{copy / 'events.jsonl'}{where}: {expected}"


def _halve_depth(obs):
    """Agent 0's depth at half range: what another camera could have reported."""
    with np.load(obs) as z:
        arrays = dict(z)
    arrays["a0_depth"] = np.where(arrays["a0_depth"] > 0, arrays["a0_depth"] * 0.5, 0).astype(np.float32)
    np.savez_compressed(obs, **arrays)


def test_changed_observation_is_caught_by_its_digest(copy):
    obs = copy / "obs" / "000003.npz"
    _halve_depth(obs)
    assert replay(copy).problem == f"{obs}: differs from the digest recorded at {copy / 'events.jsonl'}:5"


def test_changed_observation_changes_the_decisions(copy):
    """Re-sealed, the edit is what another camera would have given: the runtime must decide otherwise."""
    obs = copy / "obs" / "000001.npz"
    _halve_depth(obs)
    reseal(copy)
    report = replay(copy)
    assert report.problem is None and not report.identical
    assert report.mismatches[0].startswith("events.jsonl:3: step 1: ")


def test_missing_observation_file_is_refused(copy):
    (copy / "obs" / "000014.npz").unlink()
    assert replay(copy).problem == f"{copy / 'obs' / '000014.npz'}: missing (the observations of step 14)"


def test_trace_only_change_is_caught(copy):
    lines = _lines(copy)
    rec = json.loads(lines[2])
    assert rec["type"] == "step"
    rec["traces"][1]["mode"] = "goal" if rec["traces"][1].get("mode") != "goal" else "explore"
    lines[2] = json.dumps(rec) + "\n"
    _write_lines(copy, lines)
    assert replay(copy).problem == (
        f"{copy / 'events.jsonl'}: content differs from the manifest's digest (18 lines, manifest 18): "
        "edited or reordered"
    )
    reseal(copy)  # as if recorded by code whose traces differ while its actions do not
    report = replay(copy)
    assert report.problem is None
    assert report.mismatches == ["events.jsonl:3: step 1: decision trace differs"]


def test_changed_action_is_caught(copy):
    lines = _lines(copy)
    rec = json.loads(lines[1])
    rec["actions"][0] = "TURN_RIGHT" if rec["actions"][0] != "TURN_RIGHT" else "TURN_LEFT"
    lines[1] = json.dumps(rec) + "\n"
    _write_lines(copy, lines)
    reseal(copy)
    (first,) = replay(copy, max_report=1).mismatches
    assert first.startswith("events.jsonl:2: step 0: actions [") and "!= recorded [" in first


def test_manifest_end_of_subtask_is_checked(copy):
    man = json.loads((copy / "manifest.json").read_text())
    man["goals"][0]["end"] = "stop"
    (copy / "manifest.json").write_text(json.dumps(man))
    assert replay(copy).problem == (
        f"{copy / 'events.jsonl'}:7: goal 0 ends by agents_done, the manifest says stop"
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


def test_recording_never_closed_is_refused(copy):
    (copy / "manifest.json").unlink()
    assert replay(copy).problem == (
        f"{copy / 'manifest.json'}: missing (the recording was never closed: the run did not finish)"
    )


def test_other_format_versions_are_refused(copy):
    meta = json.loads((copy / "meta.json").read_text())
    del meta["format"], meta["version"]  # what version 1 wrote
    (copy / "meta.json").write_text(json.dumps(meta))
    assert replay(copy).problem == (
        f"{copy / 'meta.json'}: anygoal-recording version 1; this replay reads anygoal-recording "
        "version 2 (record again)"
    )


def test_unknown_event_type_is_refused(copy):
    lines = _lines(copy)
    _write_lines(copy, [*lines[:2], json.dumps({"type": "vlm", "answer": "A"}) + "\n", *lines[2:]])
    reseal(copy)
    assert replay(copy).problem == (
        f"{copy / 'events.jsonl'}:3: unknown event type 'vlm' (format 2 has goal, step)"
    )


def test_malformed_manifest_is_refused(copy):
    (copy / "manifest.json").write_text(
        json.dumps({"format": "anygoal-recording", "version": 2, "complete": True})
    )
    assert "malformed manifest" in replay(copy).problem


@pytest.mark.parametrize(
    ("actions", "end"),
    [(["FORWARD", "STOP"], "stop"), ([None, None], "agents_done"), ([None, "FORWARD"], "step_cap")],
)
def test_end_of_a_subtask(actions, end):
    assert end_of(actions) == end


def test_replay_cli_exit_status(recording, copy, capsys):
    assert main(["replay", str(recording)]) == 0
    assert capsys.readouterr().out == "replay identical: 15 steps, every action and decision trace matched\n"
    lines = _lines(copy)
    rec = json.loads(lines[2])
    rec["traces"][0]["decision_marker"] = 1
    lines[2] = json.dumps(rec) + "\n"
    _write_lines(copy, lines)
    reseal(copy)
    differs = subprocess.run(  # the real command line, as CI runs it
        [sys.executable, "-m", "sim_harness", "replay", str(copy)], capture_output=True, text=True
    )
    assert differs.returncode == 1 and differs.stdout == ""
    assert differs.stderr.splitlines() == [
        "events.jsonl:3: step 1: decision trace differs",
        "replay differs after 15 steps",
    ]
    _write_lines(copy, lines[:5])
    assert main(["replay", str(copy)]) == 1
    assert capsys.readouterr().err == (
        f"replay refused: {copy / 'events.jsonl'}:5: goal 0 has 4 of its 5 steps (cut or lines missing)\n"
    )
    assert main(["replay", str(copy / "nowhere")]) == 1
    assert capsys.readouterr().err == f"replay refused: {copy / 'nowhere'}: not a recording directory\n"


def _manifest(root):
    return json.loads((root / "manifest.json").read_text())


def _edit_line(root, k, change):
    lines = _lines(root)
    rec = json.loads(lines[k])
    change(rec)
    lines[k] = json.dumps(rec) + "\n"
    _write_lines(root, lines)
    reseal(root)


def test_poses_and_stamps_round_trip(recording):
    from sim_harness.recording import load_observations

    with np.load(recording / "obs" / "000000.npz") as z:
        a, b = load_observations(z, 2)
    assert (a.pose, b.pose) == (Pose2D(0.0, 0.0, 0.0), Pose2D(-0.5, 0.5, math.pi / 2))
    assert a.stamp == b.stamp == 0.0
    with np.load(recording / "obs" / "000002.npz") as z:
        assert load_observations(z, 2)[1].stamp == 1.0


def test_a_goal_without_steps_and_the_events_on_disk_as_they_go(tmp_path):
    cfg = _cfg()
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
    man = _manifest(tmp_path / "r")
    assert man["complete"] and man["error"] is None
    assert [(g["steps"], g["end"]) for g in man["goals"]] == [(0, "no_steps"), (1, "step_cap")]
    report = replay(tmp_path / "r")
    assert report.identical and report.steps == 1


def test_runner_style_finally_marks_the_recording_partial(tmp_path):
    rec = Recorder(tmp_path / "r", _cfg(), 1)
    rec.goal(GOALS[0], 0.0, 3)
    with pytest.raises(KeyError):
        try:
            raise KeyError("backend lost the scene")
        finally:
            rec.close()  # what runner.run does
    man = _manifest(tmp_path / "r")
    assert not man["complete"] and man["error"] == "KeyError: 'backend lost the scene'"
    assert replay(tmp_path / "r").problem == (
        f"{tmp_path / 'r'}: partial recording: the run stopped during goal 0 after 0 steps "
        "(KeyError: 'backend lost the scene')"
    )


def test_a_killed_run_leaves_no_manifest_even_over_an_old_one(recording, tmp_path):
    root = tmp_path / "r"
    shutil.copytree(recording, root)
    rec = Recorder(root, _cfg(), 1)  # recording again into the same directory, then SIGKILL
    rec.goal(GOALS[0], 0.0, 3)
    assert replay(root).problem == (
        f"{root / 'manifest.json'}: missing (the recording was never closed: the run did not finish)"
    )


def test_partial_recording_before_any_goal(tmp_path):
    rec = Recorder(tmp_path / "r", _cfg(), 1)
    rec.close("OSError: disk full")
    assert (
        replay(tmp_path / "r").problem
        == f"{tmp_path / 'r'}: partial recording: the run stopped (OSError: disk full)"
    )


def test_cut_mid_line_names_the_line(copy):
    raw = (copy / "events.jsonl").read_bytes()
    (copy / "events.jsonl").write_bytes(raw[: raw.index(b"\n", len(raw) // 2) - 10])
    n = raw[: len(raw) // 2].count(b"\n") + 1
    assert replay(copy).problem == (
        f"{copy / 'events.jsonl'}:{n}: not a JSON line (cut or edited; the manifest lists 18 lines)"
    )


@pytest.mark.parametrize(
    "change",
    [
        lambda m: m.pop("goals"),
        lambda m: m.__setitem__("goals", {"0": {}}),
        lambda m: m["goals"][1].pop("end"),
        lambda m: m["goals"].__setitem__(0, "goal 0"),
        lambda m: m.__setitem__("steps", "15"),
        lambda m: m.__setitem__("events", [18]),
        lambda m: m["events"].__setitem__("lines", 18.0),
        lambda m: m["events"].pop("sha256"),
    ],
)
def test_malformed_manifests_are_refused(copy, change):
    man = _manifest(copy)
    change(man)
    (copy / "manifest.json").write_text(json.dumps(man))
    assert replay(copy).problem == (
        f"{copy / 'manifest.json'}: malformed manifest (needs goals, steps and events.lines/sha256)"
    )


def test_manifest_line_count_is_checked(copy):
    man = _manifest(copy)
    man["events"]["lines"] = 19
    (copy / "manifest.json").write_text(json.dumps(man))
    assert replay(copy).problem == (
        f"{copy / 'events.jsonl'}: content differs from the manifest's digest (18 lines, manifest 19): "
        "edited or reordered"
    )


@pytest.mark.parametrize(
    ("name", "content", "what"),
    [
        ("meta.json", None, "missing (the recording's config)"),
        (
            "meta.json",
            "{not json",
            "unreadable (Expecting property name enclosed in double quotes: line 1 column 2 (char 1))",
        ),
        ("meta.json", "[1, 2]", "expected a JSON object"),
        (
            "manifest.json",
            '{"format": "anygoal-recording", "version": 3}',
            "anygoal-recording version 3; this replay reads anygoal-recording version 2 (record again)",
        ),
        ("events.jsonl", None, "missing (the goals and steps)"),
    ],
)
def test_unreadable_recording_files(copy, name, content, what):
    path = copy / name
    if content is None:
        path.unlink()
    else:
        path.write_text(content)
    assert replay(copy).problem == f"{path}: {what}"


def test_goal_lines_must_match_the_manifest(copy):
    _edit_line(copy, 6, lambda r: r.__setitem__("category", "bed"))
    assert replay(copy).problem == (
        f"{copy / 'events.jsonl'}:7: goal 1 ('bed') where goal 1 ('sofa') was expected "
        "(reordered or missing lines)"
    )


def test_a_goal_beyond_the_manifest_is_refused(copy):
    lines = _lines(copy)
    extra = json.loads(lines[0])
    extra["index"] = 3
    _write_lines(copy, [*lines, json.dumps(extra) + "\n"])
    reseal(copy)
    assert replay(copy).problem == f"{copy / 'events.jsonl'}:19: goal 3 beyond the manifest's 3 goals"


def test_a_step_of_another_goal_is_refused(copy):
    _edit_line(copy, 3, lambda r: r.__setitem__("goal", 1))
    assert replay(copy).problem == (
        f"{copy / 'events.jsonl'}:4: step 2 of goal 1 where step 2 of goal 0 was expected "
        "(reordered or missing lines)"
    )


def test_goal_image_is_checked(copy):
    img = copy / "obs" / "goal_000010.npy"
    assert img.is_file()
    np.save(img, np.zeros((4, 4, 3), np.uint8))
    where = f"{copy / 'events.jsonl'}:13"
    assert replay(copy).problem == f"{img}: missing or differs from its digest at {where}"
    img.unlink()
    assert replay(copy).problem == f"{img}: missing or differs from its digest at {where}"


def test_mismatches_are_reported_up_to_the_limit(copy):
    for k in (1, 8):
        _edit_line(copy, k, lambda r: r["actions"].__setitem__(1, "STOP"))
    assert len(replay(copy).mismatches) == 2
    (only,) = replay(copy, max_report=1).mismatches
    assert only.startswith("events.jsonl:2: step 0: actions [")


def test_every_recorded_field_round_trips(tmp_path):
    """A recording of its own (not the shared fixture), so that every field the recorder writes is
    checked against what the agents were given: detections absent / empty / present, relevance
    absent / present, poses, stamps, the image goal."""
    cfg = _cfg()
    team = Team(cfg, 2)
    root = tmp_path / "r"
    given = []
    image_goal = GOALS[2]
    with Recorder(root, cfg, 2) as rec:
        for k, goal in enumerate([GOALS[0], image_goal]):
            team.start_goal(goal, 1.0 * k, 2)
            rec.goal(goal, 1.0 * k, 2)
            for t in range(3):
                obs = []
                for i, pose in enumerate([Pose2D(0.1 * t, 0.0, 0.2 * k), Pose2D(-0.5, 0.5 + 0.1 * t, 1.0)]):
                    depth, ids = shoot(cfg, BOXES, pose)
                    dets = [None, (), (GoalDetection(ids == CHAIR.id, 0.625, "chair"),)][(t + i) % 3]
                    objs = (
                        GoalDetection(ids == SOFA.id, 0.75, "sofa"),
                        GoalDetection(ids == 0, 0.5, "floor"),
                    )
                    obs.append(
                        Observation(
                            depth,
                            pose,
                            10.0 * k + t,
                            goal_detections=dets,
                            object_detections=objs[: (t + i) % 3],
                            relevance=None if i else 0.5 + t / 8,
                        )
                    )
                rec.step(obs, team.step(obs))
                given.append(obs)
    from sim_harness.recording import load_observations

    for step, originals in enumerate(given):
        with np.load(root / "obs" / f"{step:06d}.npz") as z:
            back = load_observations(z, 2)
        for o, b in zip(originals, back, strict=True):
            np.testing.assert_array_equal(b.depth, o.depth)
            assert (b.pose, b.stamp, b.relevance) == (o.pose, o.stamp, o.relevance)
            for got, want in (
                (b.goal_detections, o.goal_detections),
                (b.object_detections, o.object_detections),
            ):
                if want is None:
                    assert got is None
                    continue
                assert len(got) == len(want) and isinstance(got, tuple)
                for g, w in zip(got, want, strict=True):
                    assert g.mask.shape == w.mask.shape and (g.mask == w.mask).all()
                    assert (g.confidence, g.label) == (w.confidence, w.label)
    _, _, events = verify(root)
    img = next(e for e in events if e["type"] == "goal" and e["image"])
    np.testing.assert_array_equal(np.load(root / "obs" / img["image"]), image_goal.image)
    assert replay(root).identical


class _Payload:
    """Unpickling it touches ``marker``: proof that a pickle inside a recording was executed."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        from pathlib import Path

        return (Path.touch, (self.marker,))


def test_a_recording_never_unpickles(copy, tmp_path):
    """Observation files are plain arrays: one that carries a pickle is refused, never executed."""
    marker = tmp_path / "unpickled"
    obs = copy / "obs" / "000000.npz"
    with np.load(obs) as z:
        arrays = dict(z)
    arrays["a0_depth"] = np.array([_Payload(marker)], dtype=object)
    np.savez(obs, **arrays)  # savez pickles object arrays
    reseal(copy)
    report = replay(copy)
    assert report.problem == (
        f"{obs}: the observations of step 0: unreadable "
        "(Object arrays cannot be loaded when allow_pickle=False)"
    )
    assert not marker.exists()


def test_an_object_array_goal_image_is_not_recorded(tmp_path):
    rec = Recorder(tmp_path / "r", _cfg(), 1)
    with pytest.raises(ValueError, match="allow_pickle"):
        rec.goal(Goal("image", "chair", image=np.array([object()], dtype=object)), 0.0, 3)


def test_a_foreign_format_is_named(copy):
    meta = json.loads((copy / "meta.json").read_text())
    meta["format"] = "rosbag2"
    (copy / "meta.json").write_text(json.dumps(meta))
    report = replay(copy)
    assert report.problem == (
        f"{copy / 'meta.json'}: rosbag2 version 2; this replay reads anygoal-recording version 2 "
        "(record again)"
    )
    assert report.mismatches == [] and report.steps == 0


def test_an_invalid_recorded_config_is_a_problem_naming_the_file(copy):
    meta = json.loads((copy / "meta.json").read_text())
    meta["config"]["bvm"]["beta"] = -1
    (copy / "meta.json").write_text(json.dumps(meta))
    assert replay(copy).problem == (
        f"config error: bvm.beta = -1 (in {copy / 'meta.json'}): expected a number in [0, 100]"
    )


def test_a_json_line_that_is_not_an_event_is_refused(copy):
    lines = _lines(copy)
    _write_lines(copy, [*lines[:2], "[1, 2]\n", *lines[2:]])
    reseal(copy)
    assert (
        replay(copy).problem
        == f"{copy / 'events.jsonl'}:3: unknown event type None (format 2 has goal, step)"
    )


def test_at_most_ten_mismatches_by_default(copy):
    for k in range(1, 18):
        if k not in (0, 6, 12, 5, 11, 17):  # not the goal lines, nor the last step of a goal (its end)
            _edit_line(copy, k, lambda r: r["actions"].__setitem__(1, "STOP"))
    report = replay(copy)
    assert len(report.mismatches) == 10 and report.steps == 12  # stopped at the 10th, step 11


def test_masks_of_any_width_and_dtype_round_trip(tmp_path):
    """Packed bits: a width that is not a multiple of 8, and a float mask, come back as bool masks."""
    cfg = level_cfg(
        **{"camera.width": 60, "camera.height": 20, "camera.depth_downsample": 1, "camera.hfov_deg": 87.0}
    )
    team = Team(cfg, 1)
    pose = Pose2D(0.0, 0.0, 0.0)
    depth, ids = shoot(cfg, BOXES, pose)
    soft = np.where(ids == CHAIR.id, 0.9, 0.0).astype(np.float32)
    obs = [Observation(depth, pose, 0.0, goal_detections=(GoalDetection(soft, 0.8, "chair"),))]
    with Recorder(tmp_path / "r", cfg, 1) as rec:
        rec.goal(GOALS[0], 0.0, 1)
        team.start_goal(GOALS[0], 0.0, 1)
        rec.step(obs, team.step(obs))
    from sim_harness.recording import load_observations

    with np.load(tmp_path / "r" / "obs" / "000000.npz") as z:
        (det,) = load_observations(z, 1)[0].goal_detections
    assert det.mask.dtype == bool and det.mask.shape == (20, 60)
    np.testing.assert_array_equal(det.mask, ids == CHAIR.id)


def test_a_goal_image_that_carries_a_pickle_is_refused(copy, tmp_path):
    marker = tmp_path / "unpickled"
    img = copy / "obs" / "goal_000010.npy"
    np.save(img, np.array([_Payload(marker)], dtype=object), allow_pickle=True)
    lines = _lines(copy)
    rec = json.loads(lines[12])
    import hashlib

    rec["image_sha256"] = hashlib.sha256(img.read_bytes()).hexdigest()
    lines[12] = json.dumps(rec) + "\n"
    _write_lines(copy, lines)
    reseal(copy)
    assert replay(copy).problem == (
        f"{img}: goal image: unreadable (Object arrays cannot be loaded when allow_pickle=False)"
    )
    assert not marker.exists()


# --- tampering at the first, a middle and the last step; malformed lines and files ------------


def _tamper(root, step: int, change) -> None:
    """``change`` the line of ``step``, as a recorder running other code would have written it:
    the manifest's account of how the step's goal ended follows the edited actions."""
    lines = _lines(root)
    k = next(i for i, line in enumerate(lines) if json.loads(line).get("index") == step and '"step"' in line)
    rec = json.loads(lines[k])
    change(rec)
    lines[k] = json.dumps(rec) + "\n"
    _write_lines(root, lines)
    man = _manifest(root)
    goal = man["goals"][rec["goal"]]
    last = sum(g["steps"] for g in man["goals"][: rec["goal"] + 1]) - 1
    if step == last:
        goal["end"] = end_of(rec["actions"])
    (root / "manifest.json").write_text(json.dumps(man))
    reseal(root)


def _flip(rec) -> None:
    a = rec["actions"][0]
    rec["actions"][0] = "TURN_LEFT" if a != "TURN_LEFT" else "FORWARD"


def _retrace(rec) -> None:
    rec["traces"][1] = {**(rec["traces"][1] or {}), "tampered": True}


@pytest.mark.parametrize("change", [_flip, _retrace], ids=["action", "trace"])
@pytest.mark.parametrize("step", [0, 7, 14], ids=["first", "middle", "last"])
def test_tampering_at_any_step_is_a_mismatch(copy, capsys, step, change):
    _tamper(copy, step, change)
    assert main(["replay", str(copy)]) == 1
    err = capsys.readouterr().err.splitlines()
    assert err[-1] == "replay differs after 15 steps"
    assert err[0].startswith(f"events.jsonl:{step + 2 + step // 5}: step {step}: ")
    assert ("actions [" in err[0]) if change is _flip else err[0].endswith("decision trace differs")


@pytest.mark.parametrize(
    ("change", "why"),
    [
        (lambda r: r.pop("traces"), "missing key 'traces'"),
        (lambda r: r.__setitem__("actions", ["FORWARD"]), "1 actions and 2 traces for 2 agents"),
        (lambda r: r["actions"].__setitem__(0, "JUMP"), "key 'actions': unknown action 'JUMP'"),
        (lambda r: r.__setitem__("goal", "0"), "key 'goal': expected an integer, got '0'"),
        (lambda r: r.__setitem__("judge", [[{"decision": 1}], []]), "judge[0][0]: missing key 'n_frontiers'"),
    ],
)
def test_a_malformed_step_line_is_one_line(copy, capsys, change, why):
    _edit_line(copy, 8, change)
    assert main(["replay", str(copy)]) == 1
    assert capsys.readouterr().err == f"replay refused: {copy / 'events.jsonl'}:9: {why}\n"


def test_a_malformed_goal_line_is_one_line(copy, capsys):
    _edit_line(copy, 6, lambda r: r.pop("modality"))
    assert main(["replay", str(copy)]) == 1
    assert capsys.readouterr().err == f"replay refused: {copy / 'events.jsonl'}:7: missing key 'modality'\n"


@pytest.mark.parametrize(
    ("damage", "why"),
    [
        (lambda z: z.pop("a1_pose"), "missing an array (a1_pose is not a file in the archive)"),
        (None, "unreadable (File is not a zip file)"),
    ],
)
def test_an_observation_file_that_does_not_load_is_one_line(copy, capsys, damage, why):
    obs = copy / "obs" / "000009.npz"
    if damage is None:
        obs.write_bytes(obs.read_bytes()[:100])
    else:
        with np.load(obs) as z:
            arrays = dict(z)
        damage(arrays)
        np.savez_compressed(obs, **arrays)
    reseal(copy)
    assert main(["replay", str(copy)]) == 1
    assert capsys.readouterr().err == f"replay refused: {obs}: the observations of step 9: {why}\n"
