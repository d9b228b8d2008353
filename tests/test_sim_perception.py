"""Simulated perception: the leaks are closed (range, detector steps, ground-truth relevance), the
detector's process is the one documented, wrong-instance false stops happen under sam3_like, and
seeds are the same in every process."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path
from statistics import NormalDist

import numpy as np
import pytest

from edge.decision.actions import Action
from edge.decision.goals import Goal
from edge.geometry.transforms import CameraMount, Pose2D
from edge.mapping.frame import intrinsics_from_config
from sim_harness.backend import BuiltinBackend
from sim_harness.episodes import Subtask
from sim_harness.oracle import OraclePerception
from sim_harness.perception_models import PRESETS, DetectorModel, OracleConfig, SensorNoise, make_preset
from sim_harness.renderer import Renderer
from sim_harness.runner import RunOptions, run_episode
from sim_harness.scene import scene_from_dict
from sim_harness.seeding import stable_seed
from sim_harness.sensor_noise import NoiseProcess
from sim_harness.sim_perception import RawDetection, SimFrame, SimulatedPerception
from tests.sim_helpers import (
    box,
    episode,
    instance,
    perfect_preset,
    room_scene,
    small_cfg,
    small_profile,
    with_memory,
    write_scene,
)

ROOT = Path(__file__).resolve().parents[1]
# A long kitchen: a stove 3 m ahead (in range) and a refrigerator 8 m ahead (beyond the 5 m range).
LONG_ROOM = room_scene(
    [("kitchen", (-1.0, -2.0, 10.0, 2.0))],
    [box(1, "stove", 3.0, 0.6, 0.6, 0.6, 0.9), box(2, "refrigerator", 8.0, -0.6, 0.7, 0.8, 1.8)],
)


ORIGIN = Pose2D(0.0, 0.0, 0.0)


def _frame(cfg, scene, pose=ORIGIN):
    fr = Renderer(scene, max_range=cfg.camera.max_depth_m + 5.0).render(
        intrinsics_from_config(cfg), CameraMount.from_config(cfg.camera), pose
    )
    return fr, SimFrame(fr.rgb, fr.depth, 0.0, fr.instance, pose=pose)


def _subtask(category, modality="object", oid=None, instances=()):
    return Subtask(0, category, modality, oid, 0, tuple(instances))


def _perception(preset, cfg, scene, sub, seed=0):
    p = SimulatedPerception(preset, cfg, seed=seed)
    p.begin_subtask(sub, scene)
    return p


def test_no_detection_or_label_from_pixels_beyond_range():
    cfg, scene = small_cfg(), scene_from_dict(LONG_ROOM)
    fr, frame = _frame(cfg, scene)
    assert (fr.instance == 2).sum() > 20 and fr.depth[fr.instance == 2].min() > cfg.camera.max_depth_m
    sub = _subtask("refrigerator", instances=[instance(2, "refrigerator", 8.0, -0.6)])
    p = _perception(perfect_preset(), cfg, scene, sub)
    for _ in range(20):
        out = p.perceive(frame, Goal("object", "refrigerator"), detect=True)
        assert out.goal_detections == ()
        labels = {d.label for d in out.object_detections}
        assert labels == {"stove"}  # the near object only, labelled from in-range pixels
        (stove,) = out.object_detections
        assert not stove.mask[fr.depth > cfg.camera.max_depth_m].any()
        assert stove.mask.sum() == ((fr.instance == 1) & (fr.depth <= cfg.camera.max_depth_m)).sum()
    # The ideal oracle, by contrast, reads the far object from the instance image: the leak it keeps.
    oracle = OraclePerception(OracleConfig(min_area_px=5), seed=0)
    oracle.begin_subtask(sub, scene)
    assert len(oracle.perceive(frame, Goal("object", "refrigerator"), True).goal_detections) == 1


def test_detections_only_on_detector_steps():
    cfg, scene = small_cfg(), scene_from_dict(LONG_ROOM)
    _, frame = _frame(cfg, scene)
    sub = _subtask("stove", instances=[instance(1, "stove", 3.0, 0.6)])
    p = _perception(perfect_preset(), cfg, scene, sub)
    off = p.perceive(frame, Goal("object", "stove"), detect=False)
    assert off.goal_detections is None and off.object_detections == ()
    on = p.perceive(frame, Goal("object", "stove"), detect=True)
    assert len(on.goal_detections) == 1 and on.goal_detections[0].confidence > 0.9


def _relevance(preset, cfg, scene, pose, goal, instances, seed=0):
    _, frame = _frame(cfg, scene, pose)
    p = _perception(preset, cfg, scene, _subtask(goal.category, instances=instances), seed)
    p.perceive(frame, goal, detect=True)
    return p.perceive(frame, goal, detect=False).relevance


def test_room_oracle_relevance_ignores_the_goal_object_itself():
    """Same view with and without the goal object in it: identical relevance under the
    ``room_oracle`` ablation (noise and room errors off), different under ``oracle``."""
    cfg = small_cfg()
    quiet = ["relevance.mode=room_oracle", "relevance.noise_sigma=0", "relevance.room_accuracy=1"]
    with_stove = scene_from_dict(LONG_ROOM)
    doc = json.loads(json.dumps(LONG_ROOM))
    doc["objects"] = [o for o in doc["objects"] if o["id"] != 1]
    without = scene_from_dict(doc)
    goal, inst = Goal("object", "stove"), [instance(1, "stove", 3.0, 0.6)]
    pose = Pose2D(0.0, 0.0, 0.0)
    sem = perfect_preset(*quiet)
    a = _relevance(sem, cfg, with_stove, pose, goal, inst)
    b = _relevance(sem, cfg, without, pose, goal, inst)
    assert a == pytest.approx(b) and a == pytest.approx(0.2 + 0.7 * 0.95)  # the kitchen prior for a stove
    orc = perfect_preset(*quiet, "relevance.mode=oracle")
    assert _relevance(orc, cfg, with_stove, pose, goal, inst) == 0.9
    assert _relevance(orc, cfg, without, pose, goal, inst) == 0.2


def test_room_oracle_relevance_follows_the_room_and_is_none_out_of_range():
    cfg = small_cfg()
    quiet = perfect_preset(
        "relevance.mode=room_oracle", "relevance.noise_sigma=0", "relevance.room_accuracy=1"
    )
    doc = room_scene([("kitchen", (-1.0, -2.0, 3.0, 2.0)), ("bedroom", (3.0, -2.0, 7.0, 2.0))], [])
    scene = scene_from_dict(doc)
    goal = Goal("object", "stove")
    kitchen = _relevance(quiet, cfg, scene, Pose2D(0.5, 0.0, math.pi), goal, [])
    bedroom = _relevance(quiet, cfg, scene, Pose2D(5.0, 0.0, 0.0), goal, [])
    assert kitchen == pytest.approx(0.2 + 0.7 * 0.95) and bedroom == pytest.approx(0.2 + 0.7 * 0.15)
    _, frame = _frame(cfg, scene, Pose2D(5.0, 0.0, 0.0))
    p = _perception(quiet, cfg, scene, _subtask("stove"))
    blind = SimFrame(frame.rgb, np.zeros_like(frame.depth), 0.0, frame.instance, pose=frame.pose)
    assert p.perceive(blind, goal, detect=True).relevance is None  # nothing within range: no signal


def test_recall_falls_with_size_and_occlusion():
    d = DetectorModel()
    cfg, scene = small_cfg(), scene_from_dict(LONG_ROOM)
    p = _perception(
        make_preset("sam3_like", ["detector.instance_recall_beta=1000,0.001"]), cfg, scene, _subtask("stove")
    )
    fr, _ = _frame(cfg, scene)
    pose = Pose2D(0.0, 0.0, 0.0)
    near = p._proposal_probability(1, 2000, fr.instance, pose)
    small = p._proposal_probability(1, 20, fr.instance, pose)
    assert near > 0.8 and small < 0.1 and near <= d.recall_max
    hidden = fr.instance.copy()
    rows, cols = np.nonzero(hidden == 1)
    hidden[rows[: int(0.9 * rows.size)], cols[: int(0.9 * rows.size)]] = 0  # 90 % occluded
    assert p._proposal_probability(1, 2000, hidden, pose) < 0.2 * near


def test_confusions_follow_the_table_and_persist():
    cfg, scene = small_cfg(), scene_from_dict(LONG_ROOM)
    confusing = perfect_preset("detector.confusion_scale=1", "detector.fp_confidence_beta=200,1")
    # sink and washbasin are 0.9 similar; a stove and a washbasin are unrelated.
    hits = []
    for seed in range(40):
        p = _perception(confusing, cfg, scene, _subtask("washbasin"), seed)
        labels = [label for label, _, _ in p._labels_for(1, "sink", "washbasin")]
        again = [label for label, _, _ in p._labels_for(1, "sink", "washbasin")]
        assert labels == again  # persistent within the episode
        hits.append("washbasin" in labels)
        assert "washbasin" not in [label for label, _, _ in p._labels_for(2, "stove", "washbasin")]
    assert 0.75 <= np.mean(hits) <= 1.0


def _two_bed_episode(tmp_path):
    """Two rooms joined by a door; the agent starts facing the wrong bed; the goal bed is next door."""
    doc = room_scene(
        [("bedroom", (-1.0, -2.5, 4.0, 2.5)), ("bedroom", (4.0, -2.5, 9.0, 2.5))],
        [box(1, "bed", 7.0, 1.3, 2.0, 1.6, 0.55), box(2, "bed", 3.0, -1.4, 1.8, 1.4, 0.55)],
        walls=[((4.0, -2.5), (4.0, 1.0)), ((4.0, 2.0), (4.0, 2.5))],
    )
    scenes = write_scene(tmp_path, doc)
    target = instance(1, "bed", 7.0, 1.3, "the bed in the second bedroom")
    ep = episode([("bed", "description", 1, [target])], start=(0.0, 0.0, -0.4))
    return ep, scenes


def test_wrong_instance_false_stops_occur_under_sam3_like(tmp_path):
    ep, scenes = _two_bed_episode(tmp_path)
    cfg = with_memory(small_cfg(), False)
    backend = BuiltinBackend(cfg, str(scenes))
    kinds = {}
    for preset, seeds in (("sam3_like", range(4)), ("ideal", range(1))):
        kinds[preset] = []
        for seed in seeds:
            opts = RunOptions(seed=seed, max_steps=80, perception=PRESETS[preset])
            (o,) = run_episode(ep, backend, cfg, opts).outcomes
            kinds[preset].append("success" if o.success else o.false_stop_kind or "budget")
    assert "wrong_instance" in kinds["sam3_like"], kinds
    assert "wrong_instance" not in kinds["ideal"], kinds


def test_stable_seed_is_the_same_in_another_process():
    code = "from sim_harness.seeding import stable_seed; print(stable_seed(3, 'apt_0001', '7', 'recall', 12))"
    outs = {
        subprocess.run(
            [sys.executable, "-c", code],
            capture_output=True,
            text=True,
            check=True,
            cwd=ROOT,
            env={**os.environ, "PYTHONHASHSEED": str(h)},
        ).stdout.strip()
        for h in (1, 2)
    }
    assert outs == {str(stable_seed(3, "apt_0001", "7", "recall", 12))}


def test_a_noisy_run_is_identical_in_two_processes(tmp_path):
    """robot_like (detector misses, confusions, depth, odometry and actuation noise) twice, in two
    interpreters with different hash seeds: the same subtasks.csv, byte for byte."""
    profile = small_profile(tmp_path)
    rows = []
    for h in (11, 12):
        out = tmp_path / f"run{h}"
        subprocess.run(
            [
                sys.executable,
                "-m",
                "sim_harness",
                "run",
                "--limit",
                "1",
                "--max-steps",
                "3",
                "--profile",
                str(profile),
                "--perception-model",
                "robot_like",
                "--seed",
                "5",
                "--out",
                str(out),
            ],
            capture_output=True,
            text=True,
            check=True,
            cwd=ROOT,
            env={**os.environ, "PYTHONHASHSEED": str(h)},
        )
        rows.append((out / "subtasks.csv").read_text())
    assert rows[0] == rows[1] and rows[0].count("\n") >= 6


def test_presets_name_themselves_and_validate():
    assert PRESETS["ideal"].describe()["name"] == "ORACLE"
    assert PRESETS["ideal"].describe()["summary"].startswith("ORACLE")
    sam = PRESETS["sam3_like"].describe()
    assert sam["name"] == "sam3_like" and "relevance clip_like" in sam["summary"]
    assert sam["params"]["matcher"]["margin"] == PRESETS["sam3_like"].perception.matcher.margin
    assert PRESETS["robot_like"].noise.enabled and not PRESETS["sam3_like"].noise.enabled
    p = make_preset(
        "yolo_world_like", ["detector.recall_max=0.3", "noise.depth_sigma_k=0.01"], relevance="none"
    )
    assert p.perception.detector.recall_max == 0.3 and p.noise.depth_sigma_k == 0.01
    assert p.perception.relevance.mode == "none"
    with pytest.raises(ValueError, match=r"unknown perception parameter 'detector\.recal_max'"):
        make_preset("sam3_like", ["detector.recal_max=1"])
    with pytest.raises(ValueError, match=r"detector\.recall_max must be in \[0.0, 1.0\], got 1.5"):
        make_preset("sam3_like", ["detector.recall_max=1.5"])
    with pytest.raises(ValueError, match="unknown perception model 'sam4'"):
        make_preset("sam4")
    with pytest.raises(ValueError, match=r"noise\.depth_dropout must be in"):
        SensorNoise(depth_dropout=2.0)


def test_confidences_follow_their_distributions_and_masks_are_noisy():
    cfg, scene = small_cfg(), scene_from_dict(LONG_ROOM)
    fr, _ = _frame(cfg, scene)
    hit = (fr.depth > 0) & (fr.depth <= cfg.camera.max_depth_m)
    preset = perfect_preset(
        "detector.tp_confidence_beta=4,4",
        "detector.fp_confidence_beta=30,10",
        "detector.score_threshold=0",
        "detector.background_rate=3",
        "detector.background_goal_share=1",
        "detector.mask_noise_px=3",
    )
    p = _perception(preset, cfg, scene, _subtask("stove"))
    true_conf, spurious_conf, sizes = [], [], set()
    for _ in range(150):
        for r in p.detect(fr.instance, hit, ORIGIN, Goal("object", "stove")):
            if r.object_id == 1:
                true_conf.append(r.confidence)
                sizes.add(int(r.mask.sum()))
            elif r.object_id == 0:
                spurious_conf.append(r.confidence)
    assert np.mean(true_conf) == pytest.approx(0.5, abs=0.04)  # Beta(4, 4)
    assert (
        np.mean(spurious_conf) == pytest.approx(0.75, abs=0.04) and len(spurious_conf) > 200
    )  # Beta(30, 10)
    exact = int(((fr.instance == 1) & hit).sum())
    assert min(sizes) < exact < max(sizes) and len(sizes) >= 5  # eroded and dilated masks


def _raw(oid, label="bed"):
    return RawDetection(oid, label, np.ones((4, 4), bool), 0.9)


@pytest.mark.parametrize(("margin", "lo", "hi"), [(0.0, 0.35, 0.65), (0.5, 0.0, 0.0)])
def test_matcher_separates_the_true_instance_by_its_margin(margin, lo, hi):
    """With the true instance and a look-alike in one frame, the look-alike wins about half the
    frames at margin 0 and never at margin 0.5; alone in view, it passes the threshold as often as
    its score distribution says."""
    cfg, scene = small_cfg(), scene_from_dict(LONG_ROOM)
    preset = make_preset("sam3_like", [f"matcher.margin={margin}", "matcher.threshold=0"])  # always one
    sub = _subtask("bed", "description", 7, [instance(7, "bed", 1.0, 1.0)])
    goal = Goal("description", "bed", text="the bed")
    picks = []
    for seed in range(200):
        p = _perception(preset, cfg, scene, sub, seed)
        fake = _raw(8)
        (d,) = p.goal_detections([_raw(7), fake], goal)
        picks.append(d.mask is fake.mask)
    assert lo <= np.mean(picks) <= hi
    strict = make_preset("sam3_like", [f"matcher.margin={margin}"])
    alone = [
        bool(_perception(strict, cfg, scene, sub, s).goal_detections([_raw(8)], goal)) for s in range(300)
    ]
    m = strict.perception.matcher
    sigma = math.hypot(m.instance_sigma, m.frame_sigma)
    expected = 1 - NormalDist(m.true_mean - margin, sigma).cdf(m.threshold)
    assert np.mean(alone) == pytest.approx(expected, abs=0.07)


def test_sensor_noise_grows_with_range_and_drifts():
    noise = NoiseProcess(PRESETS["robot_like"].noise, seed=3, starts=[ORIGIN])
    depth = np.concatenate([np.full((200, 200), 1.0, np.float32), np.full((200, 200), 4.0, np.float32)])
    noisy = noise.depth(depth)
    kept = noisy > 0
    near, far = noisy[:200][kept[:200]] - 1.0, noisy[200:][kept[200:]] - 4.0
    assert far.std() / near.std() == pytest.approx(16.0, rel=0.1)  # sigma = k z^2
    assert far.std() == pytest.approx(0.005 * 16, rel=0.1) and 0.01 < 1 - kept.mean() < 0.03
    f, t = zip(*[noise.command(Action.FORWARD, 0.25, 0.5) for _ in range(400)], strict=True)
    assert np.std(f) == pytest.approx(0.02, rel=0.2) and set(t) == {0.5}
    est = ORIGIN
    for k in range(40):  # drive 10 m straight: the estimate drifts, the truth does not
        est = noise.moved(0, Pose2D(0.25 * k, 0.0, 0.0), Pose2D(0.25 * (k + 1), 0.0, 0.0))
    assert est != Pose2D(10.0, 0.0, 0.0) and math.hypot(est.x - 10.0, est.y) < 1.0
    still = NoiseProcess(PRESETS["sam3_like"].noise, seed=3, starts=[ORIGIN])
    assert still.depth(depth) is depth
