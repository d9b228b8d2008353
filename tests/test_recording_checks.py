"""Parity recordings, the checks in depth: every malformed, unreadable, tampered or foreign file is
refused with one line naming it; every recorded field round-trips; nothing is ever unpickled."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import level_cfg, reseal, shoot
from recording_helpers import (
    BOXES,
    CHAIR,
    GOALS,
    SOFA,
    edit_event_line,
    event_lines,
    read_manifest,
    recording_cfg,
    write_event_lines,
)

from edge.decision.agent import Observation
from edge.decision.goals import Goal
from edge.geometry.transforms import Pose2D
from edge.mapping.goal_projector import GoalDetection
from sim_harness.cli import main
from sim_harness.recording import Recorder, end_of, replay, verify
from sim_harness.team import Team


def test_cut_mid_line_names_the_line(recording_copy):
    raw = (recording_copy / "events.jsonl").read_bytes()
    (recording_copy / "events.jsonl").write_bytes(raw[: raw.index(b"\n", len(raw) // 2) - 10])
    n = raw[: len(raw) // 2].count(b"\n") + 1
    assert replay(recording_copy).problem == (
        f"{recording_copy / 'events.jsonl'}:{n}: not a JSON line (cut or edited; the manifest lists 18 lines)"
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
def test_malformed_manifests_are_refused(recording_copy, change):
    man = read_manifest(recording_copy)
    change(man)
    (recording_copy / "manifest.json").write_text(json.dumps(man))
    assert replay(recording_copy).problem == (
        f"{recording_copy / 'manifest.json'}: malformed manifest (needs goals, steps and events.lines/sha256)"
    )


def test_manifest_line_count_is_checked(recording_copy):
    man = read_manifest(recording_copy)
    man["events"]["lines"] = 19
    (recording_copy / "manifest.json").write_text(json.dumps(man))
    assert replay(recording_copy).problem == (
        f"{recording_copy / 'events.jsonl'}: content differs from the manifest's digest"
        " (18 lines, manifest 19): edited or reordered"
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
def test_unreadable_recording_files(recording_copy, name, content, what):
    path = recording_copy / name
    if content is None:
        path.unlink()
    else:
        path.write_text(content)
    assert replay(recording_copy).problem == f"{path}: {what}"


def test_goal_lines_must_match_the_manifest(recording_copy):
    edit_event_line(recording_copy, 6, lambda r: r.__setitem__("category", "bed"))
    assert replay(recording_copy).problem == (
        f"{recording_copy / 'events.jsonl'}:7: goal 1 ('bed') where goal 1 ('sofa') was expected "
        "(reordered or missing lines)"
    )


def test_a_goal_beyond_the_manifest_is_refused(recording_copy):
    lines = event_lines(recording_copy)
    extra = json.loads(lines[0])
    extra["index"] = 3
    write_event_lines(recording_copy, [*lines, json.dumps(extra) + "\n"])
    reseal(recording_copy)
    assert (
        replay(recording_copy).problem
        == f"{recording_copy / 'events.jsonl'}:19: goal 3 beyond the manifest's 3 goals"
    )


def test_a_step_of_another_goal_is_refused(recording_copy):
    edit_event_line(recording_copy, 3, lambda r: r.__setitem__("goal", 1))
    assert replay(recording_copy).problem == (
        f"{recording_copy / 'events.jsonl'}:4: step 2 of goal 1 where step 2 of goal 0 was expected "
        "(reordered or missing lines)"
    )


def test_goal_image_is_checked(recording_copy):
    img = recording_copy / "obs" / "goal_000010.npy"
    assert img.is_file()
    np.save(img, np.zeros((4, 4, 3), np.uint8))
    where = f"{recording_copy / 'events.jsonl'}:13"
    assert replay(recording_copy).problem == f"{img}: missing or differs from its digest at {where}"
    img.unlink()
    assert replay(recording_copy).problem == f"{img}: missing or differs from its digest at {where}"


def test_mismatches_are_reported_up_to_the_limit(recording_copy):
    for k in (1, 8):
        edit_event_line(recording_copy, k, lambda r: r["actions"].__setitem__(1, "STOP"))
    assert len(replay(recording_copy).mismatches) == 2
    (only,) = replay(recording_copy, max_report=1).mismatches
    assert only.startswith("events.jsonl:2: step 0: actions [")


def test_every_recorded_field_round_trips(tmp_path):
    """A recording of its own (not the shared fixture), so that every field the recorder writes is
    checked against what the agents were given: detections absent / empty / present, relevance
    absent / present, poses, stamps, the image goal."""
    cfg = recording_cfg()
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


def test_a_recording_never_unpickles(recording_copy, tmp_path):
    """Observation files are plain arrays: one that carries a pickle is refused, never executed."""
    marker = tmp_path / "unpickled"
    obs = recording_copy / "obs" / "000000.npz"
    with np.load(obs) as z:
        arrays = dict(z)
    arrays["a0_depth"] = np.array([_Payload(marker)], dtype=object)
    np.savez(obs, **arrays)  # savez pickles object arrays
    reseal(recording_copy)
    report = replay(recording_copy)
    assert report.problem == (
        f"{obs}: the observations of step 0: unreadable "
        "(Object arrays cannot be loaded when allow_pickle=False)"
    )
    assert not marker.exists()


def test_an_object_array_goal_image_is_not_recorded(tmp_path):
    rec = Recorder(tmp_path / "r", recording_cfg(), 1)
    with pytest.raises(ValueError, match="allow_pickle"):
        rec.goal(Goal("image", "chair", image=np.array([object()], dtype=object)), 0.0, 3)


def test_a_foreign_format_is_named(recording_copy):
    meta = json.loads((recording_copy / "meta.json").read_text())
    meta["format"] = "rosbag2"
    (recording_copy / "meta.json").write_text(json.dumps(meta))
    report = replay(recording_copy)
    assert report.problem == (
        f"{recording_copy / 'meta.json'}: rosbag2 version 2; this replay reads anygoal-recording version 2 "
        "(record again)"
    )
    assert report.mismatches == [] and report.steps == 0


def test_an_invalid_recorded_config_is_a_problem_naming_the_file(recording_copy):
    meta = json.loads((recording_copy / "meta.json").read_text())
    meta["config"]["bvm"]["beta"] = -1
    (recording_copy / "meta.json").write_text(json.dumps(meta))
    assert replay(recording_copy).problem == (
        f"config error: bvm.beta = -1 (in {recording_copy / 'meta.json'}): expected a number in [0, 100]"
    )


def test_a_json_line_that_is_not_an_event_is_refused(recording_copy):
    lines = event_lines(recording_copy)
    write_event_lines(recording_copy, [*lines[:2], "[1, 2]\n", *lines[2:]])
    reseal(recording_copy)
    assert (
        replay(recording_copy).problem
        == f"{recording_copy / 'events.jsonl'}:3: unknown event type None (format 2 has goal, step)"
    )


def test_at_most_ten_mismatches_by_default(recording_copy):
    for k in range(1, 18):
        if k not in (0, 6, 12, 5, 11, 17):  # not the goal lines, nor the last step of a goal (its end)
            edit_event_line(recording_copy, k, lambda r: r["actions"].__setitem__(1, "STOP"))
    report = replay(recording_copy)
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


def test_a_goal_image_that_carries_a_pickle_is_refused(recording_copy, tmp_path):
    marker = tmp_path / "unpickled"
    img = recording_copy / "obs" / "goal_000010.npy"
    np.save(img, np.array([_Payload(marker)], dtype=object), allow_pickle=True)
    lines = event_lines(recording_copy)
    rec = json.loads(lines[12])
    import hashlib

    rec["image_sha256"] = hashlib.sha256(img.read_bytes()).hexdigest()
    lines[12] = json.dumps(rec) + "\n"
    write_event_lines(recording_copy, lines)
    reseal(recording_copy)
    assert replay(recording_copy).problem == (
        f"{img}: goal image: unreadable (Object arrays cannot be loaded when allow_pickle=False)"
    )
    assert not marker.exists()


# --- tampering at the first, a middle and the last step; malformed lines and files ------------


def _tamper(root, step: int, change) -> None:
    """``change`` the line of ``step``, as a recorder running other code would have written it:
    the manifest's account of how the step's goal ended follows the edited actions."""
    lines = event_lines(root)
    k = next(i for i, line in enumerate(lines) if json.loads(line).get("index") == step and '"step"' in line)
    rec = json.loads(lines[k])
    change(rec)
    lines[k] = json.dumps(rec) + "\n"
    write_event_lines(root, lines)
    man = read_manifest(root)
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
def test_tampering_at_any_step_is_a_mismatch(recording_copy, capsys, step, change):
    _tamper(recording_copy, step, change)
    assert main(["replay", str(recording_copy)]) == 1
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
def test_a_malformed_step_line_is_one_line(recording_copy, capsys, change, why):
    edit_event_line(recording_copy, 8, change)
    assert main(["replay", str(recording_copy)]) == 1
    assert capsys.readouterr().err == f"replay refused: {recording_copy / 'events.jsonl'}:9: {why}\n"


def test_a_malformed_goal_line_is_one_line(recording_copy, capsys):
    edit_event_line(recording_copy, 6, lambda r: r.pop("modality"))
    assert main(["replay", str(recording_copy)]) == 1
    assert (
        capsys.readouterr().err
        == f"replay refused: {recording_copy / 'events.jsonl'}:7: missing key 'modality'\n"
    )


@pytest.mark.parametrize(
    ("damage", "why"),
    [
        (lambda z: z.pop("a1_pose"), "missing an array (a1_pose is not a file in the archive)"),
        (None, "unreadable (File is not a zip file)"),
    ],
)
def test_an_observation_file_that_does_not_load_is_one_line(recording_copy, capsys, damage, why):
    obs = recording_copy / "obs" / "000009.npz"
    if damage is None:
        obs.write_bytes(obs.read_bytes()[:100])
    else:
        with np.load(obs) as z:
            arrays = dict(z)
        damage(arrays)
        np.savez_compressed(obs, **arrays)
    reseal(recording_copy)
    assert main(["replay", str(recording_copy)]) == 1
    assert capsys.readouterr().err == f"replay refused: {obs}: the observations of step 9: {why}\n"
