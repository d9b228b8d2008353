"""``python -m sim_harness explain``: real small runs with a planted failure of each kind, and the
funnel stage and numbers the explainer reads back from their logs.

The scene: room A (x -1..4) where the robot starts at (0, 0) facing +x, a sofa ahead whose near face
is 3.0 m away; room B (x 4..8) behind a wall with a door at its far end (y 1.3..2), a chair in
B's far corner, out of sight from A.
"""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from sim_harness.cli import main
from sim_harness.episodes import write_split
from sim_harness.explain import explain_run
from sim_harness.explain_report import funnel_lines, text_report
from sim_harness.frames import yaw_to_quat
from sim_harness.funnel_log import InView, StepRanges, mask_goal_pixels, visible_goal_pixels
from sim_harness.generator import generate_episodes
from tests.sim_helpers import box, room_scene, small_cfg

SOFA, CHAIR = 1, 2


def _scene() -> dict:
    objects = [
        box(SOFA, "sofa", 3.5, 0.0, 1.0, 1.6, 0.8),
        box(CHAIR, "chair", 7.3, -1.6, 0.5, 0.5, 0.9),
    ]
    for o in objects:
        o["description"] = f"the {o['category']}"
    doc = room_scene(
        [("living room", (-1.0, -2.0, 4.0, 2.0)), ("bedroom", (4.0, -2.0, 8.0, 2.0))],
        objects,
        walls=[((4.0, -2.0), (4.0, 1.3))],
    )
    doc["name"] = "explain_scene"
    return doc


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """The scene and one episode file per goal (sofa, chair)."""
    root = tmp_path_factory.mktemp("explain")
    doc = _scene()
    (root / "scenes").mkdir()
    (root / "scenes" / "explain_scene.scene.json.gz").write_bytes(gzip.compress(json.dumps(doc).encode()))
    splits = {}
    for name, oid in (("sofa", SOFA), ("chair", CHAIR)):
        content = generate_episodes(doc, seed=0, n_episodes=1, image_size=32)
        content["episodes"][0].update(
            start_position=[0.0, 0.0, 0.0],  # map (0, 0)
            start_rotation=yaw_to_quat(0.0),
            tasks=[[name, "object", oid]],
        )
        splits[name] = write_split(root / f"episodes_{name}", "val", {"explain_scene": content})
    small = "extends: sim_goat\ncamera:\n  width: 90\n  height: 160\n  depth_downsample: 1\n"
    profile = root / "small.yaml"
    profile.write_text(small)
    refuse = root / "refuse.yaml"  # every stop confirmation refused: P(goal) never reaches 1.0
    refuse.write_text(
        small + "vlm:\n  confirm_stops: true\n  confirm_threshold: 1.0\n  confirm_min_budget_left: 0.0\n"
    )
    return root, splits, profile, refuse


def _run(world, goal: str, out: str, steps: int, *extra: str, profile=None) -> Path:
    root, splits, small, _ = world
    path = root / out
    args = ["run", "--episodes", str(splits[goal]), "--scenes", str(root / "scenes")]
    args += ["--profile", str(profile or small), "--max-steps", str(steps), "--out", str(path)]
    args += ["--perception-model", "ideal", *extra]
    assert main(args) == 0
    return path


def _only_failure(run: Path):
    rx = explain_run(run)
    assert len(rx.outcomes) == len(rx.failures) == 1
    return rx, rx.failures[0]


def test_a_goal_never_in_view(world):
    run = _run(world, "chair", "never", 6)
    rx, f = _only_failure(run)
    assert f.stage == "never_in_view" and f.ending == "budget exhausted"
    assert f.funnel["agents"][0]["in_view"] == [] and f.outcome.steps == 6
    assert f.funnel["agents"][0]["path"][0] == [0, 0.0, 0.0]  # the true start, at step 0
    assert rx.counts()["never_in_view"] == {"object": 1, "all": 1}
    assert "goal never in view; budget exhausted after 6 steps" in text_report(rx)


def test_in_view_but_never_detected(world):
    run = _run(world, "sofa", "miss", 8, "--miss-rate", "1")
    rx, f = _only_failure(run)
    assert f.stage == "in_view_not_detected" and f.detections == []
    (agent, first), *_ = f.in_view()
    assert agent == 0 and first[0] == 0  # in view from the first frame
    assert first[2] == pytest.approx(3.0, abs=1e-3)  # the sofa's near face, 3.0 m ahead
    assert first[4] > 100 and first[5] == SOFA  # goal pixels with valid depth in the 90x160 frame
    assert "in view:   step 0 (agent 0) at 3.00 m (sofa#1); 9 steps in 1 range," in "\n".join(funnel_lines(f))
    assert rx.counts()["in_view_not_detected"]["all"] == 1


def test_a_false_stop_at_another_object(world):
    run = _run(world, "chair", "false_stop", 60, "--false-positive-rate", "1")
    rx, f = _only_failure(run)
    assert f.stage == "false_stop" and f.outcome.false_stop_kind == "other_object"
    assert rx.counts()["false_stop"] == {"object": 1, "all": 1} and rx.counts()["never_in_view"]["all"] == 0
    assert f.goal_stage == "never_in_view"
    assert [SOFA, "sofa"] in f.funnel["end"]["near"]
    (_, stop), *_ = f.stops()
    assert stop["allowed"] and stop["truth"]["d_goal_xy"] > 3.0  # the sofa, far from the chair
    assert stop["verify"] == "verified"  # two views of it: multi-view verification cannot tell
    assert [SOFA, "sofa"] in stop["truth"]["near"]
    assert f.goal_detections() == [] and len(f.detections) > 0  # every detection was of the sofa
    assert all(d["truth"]["goal_px"] == 0 for d in f.detections)
    assert "false stop (the goal: goal never in view); false stop (other_object)" in funnel_lines(f)[0]


def test_a_look_alike_refuted_by_what_else_the_detector_calls_it(world):
    """The sofa detected as the chair in every frame, and as a sofa too: with ``verify.rival_ratio``
    0.5 its place is a look-alike (rivals 4 > 0.5 x 4 hits), refuted and held off, and the false
    stop above becomes a budget exhausted with the refutation in the funnel."""
    root = world[0]
    profile = root / "rival.yaml"
    profile.write_text(world[2].read_text() + "verify:\n  rival_ratio: 0.5\n")
    run = _run(world, "chair", "look_alike", 60, "--false-positive-rate", "1", profile=profile)
    _, f = _only_failure(run)
    assert (f.stage, f.ending) == ("never_in_view", "budget exhausted")
    first = f.funnel["agents"][0]["refuted"][0]
    assert (first["step"], first["reason"], first["hits"], first["rivals"]) == (10, "look_alike", 4, 4)
    (_, stop), *_ = f.stops()
    assert stop["verify"] == "look_alike" and stop["action"] != "STOP"
    assert [SOFA, "sofa"] in stop["truth"]["near"]  # where the refuted candidate is: the sofa
    text = "\n".join(funnel_lines(f))
    assert (
        f"refuted the candidate at {first['xy']} at step 10 by a look-alike (4 hits, 0 misses, 4 rivals)"
        in text
    )


def test_budget_exhausted_after_a_refused_stop_at_the_goal(world, tmp_path):
    run = _run(world, "sofa", "refused", 40, "--vlm", "sim:seed=1", profile=world[3])
    rx, f = _only_failure(run)
    assert f.stage == "proposed_refused" and f.ending == "budget exhausted"
    assert rx.counts()["proposed_refused"] == {"object": 1, "all": 1}
    (agent, proposed), *_ = f.goal_stops()
    assert proposed["allowed"] and proposed["truth"]["d_goal_xy"] <= 0.5
    refused = f.confirm_of(agent, proposed["step"])
    assert refused["outcome"] == "refused" and refused["threshold"] == 1.0
    assert refused["posterior"] < 1.0 and refused["truth"]["d_goal_m"] <= 0.5
    acc = f.accepted()[0]
    assert acc["reason"] == "accepted" and acc["truth"]["goal_px"] > 0 and acc["step"] <= proposed["step"]
    text = "\n".join(funnel_lines(f))
    hold = f.funnel["thresholds"]["confirm_hold_steps"]
    assert (
        f"refused spot held off from step {proposed['step']} until step {proposed['step'] + 1 + hold}" in text
    )
    assert "-> refused; candidate" in text
    # --out: explain.md with the table, and the failure's picture (the goal drawn in green).
    out = tmp_path / "ex"
    assert main(["explain", str(run), "--out", str(out)]) == 0
    md = (out / "explain.md").read_text()
    assert "| STOP proposed at it, refused | 1 | 1 |" in md
    pic = out / "pictures" / "explain_scene_ep0_st0.png"
    assert f"]({pic.relative_to(out)})" in md
    img = cv2.imread(str(pic))
    assert img is not None and ((img == (0, 160, 0)).all(axis=2)).sum() > 50


def test_explain_refuses_a_directory_without_results(tmp_path, capsys):
    assert main(["explain", str(tmp_path)]) == 2
    assert "no subtasks.csv" in capsys.readouterr().err


# --- the log writers ---------------------------------------------------------------------------


def test_step_ranges_are_run_length_encoded():
    r = StepRanges()
    assert [r.add(s) for s in (0, 1, 1, 2, 5, 6, 9)] == [True, False, False, False, True, False, True]
    assert r.ranges == [[0, 2], [5, 6], [9, 9]]
    v = InView()
    for step, d, px in ((3, 2.5, 10), (4, 2.0, 40), (5, 2.2, 5), (8, 1.0, 7)):
        v.see(step, d, px)
    v.see(9, 3.0, 2, 4)
    assert v.ranges == [[3, 5, 2.5, 2.0, 40, None], [8, 9, 1.0, 1.0, 7, None]]
    v.see(20, 3.0, 2, 4)
    assert v.ranges[-1] == [20, 20, 3.0, 3.0, 2, 4]


class _Frame:
    def __init__(self, instance, depth):
        self.instance, self.depth = instance, depth


def test_goal_pixels_count_only_valid_depth_at_the_depth_stride():
    cfg = small_cfg()  # depth_downsample 1, depth valid in [0.1, 5.0] m
    inst = np.zeros((4, 6), np.int32)
    inst[:, :3] = 7  # 12 goal pixels
    depth = np.full((4, 6), 2.0, np.float32)
    depth[0, :3] = 6.0  # beyond max_depth_m: no valid depth
    depth[1, 0] = np.nan
    depth[2, 0] = 0.05  # in the blind zone
    inst[3, 3] = 8  # one pixel of a second goal instance
    assert visible_goal_pixels(_Frame(inst, depth), [7, 8], cfg) == (12 - 3 - 2 + 1, 7)
    assert visible_goal_pixels(_Frame(inst, depth), [8], cfg) == (1, 8)
    assert visible_goal_pixels(_Frame(inst, depth), [9], cfg) == (0, None)
    mask = np.zeros((4, 6), bool)
    mask[0, 1:5] = True
    assert mask_goal_pixels(mask, _Frame(inst, depth), [7]) == 2
    assert mask_goal_pixels(mask[:2], _Frame(inst, depth), [7]) is None  # another size: unknown


def test_the_robot_runtime_on_the_simulator_logs_the_same_funnel(world):
    """``edge run --source sim`` (the runtime's own loop) writes the harness's funnel, byte for byte."""
    from edge.cli import main as edge_main

    root, splits, small, _ = world
    common = ["--episodes", str(splits["sofa"]), "--scenes", str(root / "scenes"), "--profile", str(small)]
    common += ["--max-steps", "12"]
    assert main(["run", *common, "--out", str(root / "harness")]) == 0
    assert edge_main(["run", "--source", "sim", *common, "--out", str(root / "runtime")]) == 0
    lines = (root / "harness" / "funnel.jsonl").read_text()
    assert lines == (root / "runtime" / "funnel.jsonl").read_text()
    rec = json.loads(lines)
    first = rec["agents"][0]["in_view"][0]
    assert (first[0], first[2]) == (0, 3.0) and rec["end"]["success"]  # seen at once; found (no failure)


def test_an_unreachable_goal_and_an_errored_episode_from_the_csv_writer(tmp_path):
    """Rows as ``serial.write_rows`` writes them, without funnel lines (a run older than the log)."""
    import math

    from sim_harness.metrics import SubtaskOutcome
    from sim_harness.serial import write_rows

    def row(k: int, modality: str, start: float, error: str = "") -> SubtaskOutcome:
        return SubtaskOutcome(
            "7", "s.scene.json.gz", k, modality, "bed", False, False, start, 0.0, 2.0, 9, 0, error=error
        )

    write_rows(tmp_path / "subtasks.csv", [row(0, "image", math.inf), row(1, "description", 4.0, "Boom: x")])
    rx = explain_run(tmp_path)
    unreachable, errored = rx.failures
    assert (unreachable.stage, unreachable.ending) == (
        "never_in_view",
        "unreachable (no finite geodesic to the goal)",
    )
    assert (errored.stage, errored.ending) == ("error", "error: Boom: x") and errored.position == 1
    text = text_report(rx)
    assert "note: no funnel.jsonl" in text and "| episode error | 0 | 1 | 1 |" in text
    assert "| **failed / subtasks** | 1/1 | 1/1 | 2/2 |" in text
