"""``perception.mask: depth_box`` (edge/perception/depth_mask.py): the box's pixels at its nearest
substantial depth mode, on a rendered frame and at the edges; the ONNX perception without SAM; the
config keys and the go1_cpu profile."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from helpers import make_cfg
from perception_fixtures import build_model_set, overrides

from edge.config.loader import ConfigError, load_file, load_profile, to_dict
from edge.decision.goals import Goal
from edge.demo.boxworld import Box, render
from edge.geometry.transforms import CameraMount, Pose2D
from edge.mapping.frame import intrinsics_from_config
from edge.perception import ModelError, PerceptionInput, build_perception
from edge.perception.async_detector import AsyncDetector
from edge.perception.depth_mask import clip_box, depth_box_mask, nearest_mode
from edge.runtime.perception import build_robot_perception

H, W = 240, 424
RANGE = {"min_depth_m": 0.3, "max_depth_m": 5.0}  # go1's camera band
NEAR, FAR = 7, 8


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max(1, (a | b).sum()))


def rendered_scene():
    """go1's camera 0.45 m up, level, looking down +x: a near box (a chair's size, front face at
    1.8 m) partly in front of a taller far one (0.8 m behind, offset to the left), a wall at 4 m and
    the floor. Returns (depth, instance ids, the detection box)."""
    cfg = load_profile("go1")
    boxes = [
        Box(1.8, -0.3, 0.0, 2.3, 0.3, 0.8, id=NEAR, label="chair"),
        Box(2.6, 0.0, 0.0, 2.9, 0.9, 1.5, id=FAR, label="cabinet"),
        Box(4.0, -3.0, 0.0, 4.2, 3.0, 2.5, id=9, label="wall"),
    ]
    depth, ids = render(
        boxes, intrinsics_from_config(cfg), CameraMount.from_config(cfg.camera), Pose2D(0, 0, 0)
    )
    rows, cols = np.nonzero(ids == NEAR)
    # A loose detector box: 60 % wider on each side, 60 % taller above, flush with the foot.
    w, h = cols.max() - cols.min() + 1, rows.max() - rows.min() + 1
    box = (cols.min() - 0.6 * w, rows.min() - 0.6 * h, cols.max() + 1 + 0.6 * w, rows.max() + 1.0)
    return depth.astype(np.float32), ids, box


def test_rendered_near_object_kept_far_one_dropped():
    depth, ids, box = rendered_scene()
    truth = ids == NEAR
    c0, r0, c1, r1 = clip_box(box, H, W)
    inside = np.zeros_like(truth)
    inside[r0:r1, c0:c1] = True
    # The scene does what the test needs: the far box fills a good part of the box, and the wall
    # alone outnumbers the near object (the largest depth mode is the wall; the nearest is the object).
    assert (inside & (ids == FAR)).sum() > 0.5 * truth.sum()
    assert (inside & (ids == 9)).sum() > truth.sum()
    mask = depth_box_mask(depth, box, **RANGE)
    assert mask.shape == (H, W) and mask.dtype == bool
    assert iou(mask, truth) >= 0.8
    assert not (mask & (ids == FAR)).any() and not (mask & (ids == 9)).any()
    assert not (mask & ~inside).any()  # nothing outside the box


def test_the_nearest_substantial_mode_not_a_sliver_in_front():
    depth = np.full((H, W), 3.0, np.float32)  # a wall
    depth[100:200, 100:200] = 2.0  # the object
    depth[100:200, 150:152] = 1.0  # a 2 px pole in front of it: 2 % of the box
    mask = depth_box_mask(depth, (90, 90, 210, 200), **RANGE)
    obj = np.zeros((H, W), bool)
    obj[100:200, 100:200] = True
    obj[100:200, 150:152] = False
    assert iou(mask, obj) >= 0.95 and not mask[:, 150:152].any()


def test_one_opening_removes_speckle_in_the_depth_window():
    depth = np.full((H, W), 3.0, np.float32)
    depth[100:200, 100:200] = 2.0
    depth[60, 60] = depth[70, 250] = 2.0  # single pixels at the object's depth, in the box
    mask = depth_box_mask(depth, (50, 50, 260, 210), **RANGE)
    assert not mask[60, 60] and not mask[70, 250]
    assert mask[100:200, 100:200].all()
    assert depth_box_mask(depth, (50, 50, 260, 210), **RANGE, kernel_px=1)[60, 60]  # no opening: kept


def test_no_valid_depth_in_the_box_gives_an_empty_mask():
    depth = np.full((H, W), 2.0, np.float32)
    depth[50:150, 50:150] = 0.0  # no return
    assert not depth_box_mask(depth, (60, 60, 140, 140), **RANGE).any()
    depth[50:150, 50:150] = np.nan
    assert not depth_box_mask(depth, (60, 60, 140, 140), **RANGE).any()
    depth[50:150, 50:150] = 9.0  # beyond camera.max_depth_m
    assert not depth_box_mask(depth, (60, 60, 140, 140), **RANGE).any()
    depth[50:150, 50:150] = 0.1  # nearer than camera.min_depth_m
    assert not depth_box_mask(depth, (60, 60, 140, 140), **RANGE).any()


def test_a_box_clipped_at_the_image_edges():
    depth = np.full((H, W), 4.0, np.float32)
    depth[150:, :80] = 1.2  # an object in the bottom-left corner, cut by two image edges
    obj = depth < 2.0
    mask = depth_box_mask(depth, (-40.0, 140.0, 90.0, H + 25.0), **RANGE)
    assert mask.shape == (H, W) and iou(mask, obj) >= 0.95
    assert depth_box_mask(depth, (W - 50.0, -30.0, W + 60.0, 40.0), **RANGE).sum() > 0  # top-right corner
    for outside in ((-80, 10, -5, 50), (W + 1, 10, W + 40, 50), (10, H, 50, H + 9), (np.nan, 0, 10, 10)):
        assert not depth_box_mask(depth, outside, **RANGE).any()
    assert clip_box((-3.2, -1, 10.5, 7.01), H, W) == (0, 0, 11, 8)
    assert clip_box((5, 5, 5, 9), H, W) is None  # no width


def test_nearest_mode_spread_evenly_falls_back_to_the_fullest_window():
    values = np.linspace(0.5, 4.5, 4000).astype(np.float32)
    values = np.concatenate([values, np.full(400, 3.0, np.float32)])
    assert nearest_mode(values, 0.1, 0.5) == pytest.approx(3.0, abs=0.1)  # nothing holds half: the peak
    assert nearest_mode(values, 0.1, 0.01) == pytest.approx(0.55, abs=0.1)  # everything is "substantial"


# --- the ONNX perception with depth_box ----------------------------------------------------------


@pytest.fixture(scope="module")
def no_sam_manifest(tmp_path_factory):
    path = build_model_set(tmp_path_factory.mktemp("graphs"))
    for role in ("sam_encoder", "sam_decoder"):
        (path.parent / f"{role}.onnx").unlink()  # the manifest still lists them
    return path


def test_onnx_perception_with_depth_box_needs_no_sam(no_sam_manifest):
    cfg = make_cfg("go1", **overrides(**{"perception.mask": "depth_box"}))
    p = build_perception(cfg, no_sam_manifest)
    assert p.sam is None and set(p.describe()["models"]) == {"yolo_world", "clip_image", "clip_text"}
    assert "depth-box masks" in p.describe()["summary"]
    goal = p.prepare_goal(Goal("object", "chair"))
    depth = np.full((H, W), 3.0, np.float32)
    depth[90:150, 180:240] = 1.5  # something near inside the first chair's box
    out = p.perceive(PerceptionInput(np.full((H, W, 3), 128, np.uint8), depth, 0.0), goal, True)
    first = out.goal_detections[0]
    assert first.mask[90:150, 180:240].all() and first.mask.sum() == 60 * 60
    assert "depth_box_ms" in out.timings_ms and "sam_encoder_ms" not in out.timings_ms
    only = p.detect_only(PerceptionInput(np.full((H, W, 3), 128, np.uint8), depth, 0.0), goal)
    assert only.relevance is None and [d.label for d in only.goal_detections] == ["chair", "chair"]


def test_sam_masks_still_need_the_sam_files(no_sam_manifest):
    with pytest.raises(ModelError, match="sam_encoder"):
        build_perception(make_cfg("go1", **overrides()), no_sam_manifest)


# --- config --------------------------------------------------------------------------------------


def test_go1_cpu_profile_is_go1_with_the_cpu_chain():
    cpu, go1 = to_dict(load_profile("go1_cpu")), to_dict(load_profile("go1"))
    changed = {(s, k): cpu[s][k] for s in cpu for k in cpu[s] if cpu[s][k] != go1[s][k]}
    assert changed == {
        ("perception", "input_size"): 320,
        ("perception", "mask"): "depth_box",
        ("perception", "async_detector"): True,
        ("onnx", "providers"): "cpu",
    }
    assert (go1["perception"]["mask"], go1["perception"]["async_detector"]) == ("sam", False)


def test_go1_cpu_runs_without_sam_files_and_the_detector_async(no_sam_manifest):
    cfg = make_cfg("go1_cpu", **overrides(**{"perception.manifest": str(no_sam_manifest)}))
    p = build_robot_perception(cfg)
    assert isinstance(p, AsyncDetector) and p.inner.sam is None and p.inner.yolo.size == 320
    goal = p.prepare_goal(Goal("object", "chair"))
    rgb, depth = np.full((H, W, 3), 128, np.uint8), np.full((H, W), 2.0, np.float32)
    assert p.perceive(PerceptionInput(rgb, depth, 1.0), goal, True).goal_detections is None
    assert p.wait_idle(30)
    out = p.perceive(PerceptionInput(rgb, depth, 1.5), goal, False)
    assert out.detected_on.stamp == 1.0 and [d.label for d in out.goal_detections] == ["chair", "chair"]
    assert "async_depth_box_ms" in out.timings_ms and "clip_view_ms" in out.timings_ms
    p.close()


def test_bad_mask_value_names_the_key(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("extends: go1\nperception:\n  mask: sam2\n")
    with pytest.raises(ConfigError, match=r"perception\.mask = 'sam2'"):
        load_file(path)
    proc = subprocess.run(
        [sys.executable, "-m", "edge", "config", "check", str(path)], capture_output=True, text=True
    )
    assert proc.returncode == 2 and proc.stdout == ""
    assert (
        proc.stderr
        == f"config error: perception.mask = 'sam2' (in {path}): expected one of 'sam', 'depth_box'\n"
    )


def test_config_show_go1_cpu():
    proc = subprocess.run(
        [sys.executable, "-m", "edge", "config", "show", "go1_cpu"], capture_output=True, text=True
    )
    assert proc.returncode == 0 and "mask: depth_box" in proc.stdout and "async_detector: true" in proc.stdout


def test_perception_bench_measures_the_cpu_chain_and_labels_test_graphs(tmp_path):
    import json
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    proc = subprocess.run(
        [
            sys.executable,
            str(root / "bench" / "perception.py"),
            "--reps",
            "2",
            "--manifest",
            str(tmp_path / "no.yaml"),
        ],
        capture_output=True,
        text=True,
        cwd=root,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert "NOT full-size" in proc.stderr and "export venv" in proc.stderr
    out = json.loads(proc.stdout)
    assert out["models"].startswith("TEST GRAPHS") and "NOT full-size" in out["models"]
    assert out["cpu_chain_step_ms"] > 0 and out["cpu_chain_over_skfmm"] > 0 and out["cpu_chain_tick_ms"] > 0
    assert "depth_box_ms" in out["cpu_chain_last_timings_ms"] and len(out["loadavg"]["start"]) == 3
