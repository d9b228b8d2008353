"""The mapping layer end to end: determinism, input checks, the demo command, the layering rules."""

from __future__ import annotations

import ast
import json
import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import level_cfg, make_cfg, scripted_poses, shoot, wall_ahead

from edge.cli import main
from edge.demo.boxworld import render
from edge.demo.flat_demo import GOAL_ID, flat_scene
from edge.geometry.grid import GridSpec
from edge.geometry.transforms import CameraMount, Pose2D
from edge.mapping.frame import intrinsics_from_config
from edge.mapping.goal_projector import GoalDetection
from edge.mapping.mapper import Mapper

ROOT = Path(__file__).resolve().parents[1]


def _run_sequence(cfg, n=20):
    mapper = Mapper(cfg)
    intr, mount = intrinsics_from_config(cfg), CameraMount.from_config(cfg.camera)
    walk = scripted_poses(Pose2D(-3.0, -0.5, 0.0), [(-1.0, 0.0), (1.0, 0.0)], 0.25, math.radians(30))
    poses = list(walk)[:n]
    reports = []
    for i, pose in enumerate(poses):
        depth, ids = render(flat_scene(), intr, mount, pose)
        dets = [GoalDetection(ids == GOAL_ID, 0.8)] if i % 3 == 0 else None
        reports.append(mapper.update(depth, pose, 0.6, dets))
    return mapper, reports


def test_same_inputs_same_maps():
    cfg = make_cfg("go1")
    a, ra = _run_sequence(cfg)
    b, rb = _run_sequence(cfg)
    (ma, xa), (mb, xb) = a.export_state(), b.export_state()
    assert ma == mb and set(xa) == set(xb)
    for name in xa:
        assert np.array_equal(xa[name], xb[name]), name
    assert [r.projection_distance_m for r in ra] == [r.projection_distance_m for r in rb]


def test_mappers_share_no_state():
    """Two agents' mappers are independent (no class-level mutable state)."""
    cfg = level_cfg()
    a, b = Mapper(cfg), Mapper(cfg)
    depth, _ = shoot(cfg, [wall_ahead(2.02)])
    a.update(depth, Pose2D(0.0, 0.0, 0.0), 0.9)
    assert a.bounds is not None and a.n_tiles > 0
    assert b.bounds is None and b.n_tiles == 0


def test_sim_profile_portrait_camera_maps_a_wall():
    cfg = make_cfg("sim_goat")
    mapper = Mapper(cfg)
    depth, _ = shoot(cfg, [wall_ahead(3.02)])
    assert depth.shape == (640, 360)
    mapper.update(depth, Pose2D(0.0, 0.0, 0.0))
    grid = GridSpec.from_config(cfg.map)
    occ = mapper.occupancy.dense(grid)
    r, c = (int(v) for v in grid.world_to_cell(3.03, 0.0))
    assert occ.obstacle_mask()[r, c]
    r, c = (int(v) for v in grid.world_to_cell(2.5, 0.0))
    assert occ.free_mask()[r, c]


def test_pitched_camera_still_maps_the_wall_in_place():
    cfg = level_cfg(**{"camera.pitch_deg": 15.0})
    mapper = Mapper(cfg)
    depth, _ = shoot(cfg, [wall_ahead(2.02)])
    mapper.update(depth, Pose2D(0.0, 0.0, 0.0))
    grid = GridSpec.from_config(cfg.map)
    rows, cols = np.nonzero(mapper.occupancy.dense(grid).obstacle_mask())
    xs, _ = grid.cell_to_world(rows, cols)
    assert rows.size > 50 and np.all((xs > 2.0) & (xs < 2.1))


@pytest.mark.parametrize("relevance", [-0.1, 1.5, float("nan")])
def test_relevance_out_of_range_is_rejected(relevance):
    cfg = level_cfg()
    depth, _ = shoot(cfg, [wall_ahead(2.02)])
    with pytest.raises(ValueError, match="relevance must be in"):
        Mapper(cfg).update(depth, Pose2D(0.0, 0.0, 0.0), relevance)


def test_depth_of_the_wrong_size_is_named():
    with pytest.raises(ValueError, match=r"image shape \(120, 212\) does not match the camera's 240x424"):
        Mapper(level_cfg()).update(np.zeros((120, 212)), Pose2D(0.0, 0.0, 0.0))


def test_demo_writes_metrics_and_picture(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path)]) == 0
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert [g["goal"] for g in metrics["goals"]] == ["chair", "sofa"]
    assert metrics["success_rate"] == 1.0
    assert all(g["distance_to_goal_m"] <= 1.0 for g in metrics["goals"])
    # Lifelong: the sofa was seen while looking for the chair (maps and memory kept), so the second
    # goal needs no exploration at all.
    assert "explore" not in metrics["goals"][1]["steps_by_mode"]
    img = cv2.imread(str(tmp_path / "demo.png"))
    assert img is not None and img.shape[0] > 500 and img.shape[1] > 500
    assert "demo.png" in capsys.readouterr().out


def test_mapping_bench_prints_its_json_line():
    proc = subprocess.run(
        [sys.executable, str(ROOT / "bench" / "mapping.py"), "--reps", "50"],
        capture_output=True,
        text=True,
        check=True,
        cwd=ROOT,
    )
    line = json.loads(proc.stdout.strip().splitlines()[-1])
    assert line["reps"] == 50 and line["depth_frame"] == "212x120"
    base = line["baseline_skfmm_240_ms_median"]
    assert base > 0 and line["update_ms_median_240"] > 0 and line["update_ms_median_480"] > 0
    # Each ratio is of the medians measured over the same stretch of the run (rounded to 3 places).
    for name in ("240", "480", "60m"):
        assert line[f"ratio_{name}_to_skfmm"] == pytest.approx(
            line[f"update_ms_median_{name}"] / line[f"baseline_skfmm_ms_median_{name}"], rel=0.01, abs=2e-3
        )


FORBIDDEN_IN_CORE = {"rclpy", "pyrealsense2", "habitat_sim", "habitat", "requests", "torch", "ultralytics"}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("package", ["config", "geometry", "mapping"])
def test_core_imports_no_io_frameworks(package):
    for path in (ROOT / "edge" / package).rglob("*.py"):
        bad = _imports(path) & FORBIDDEN_IN_CORE
        assert not bad, f"{path.relative_to(ROOT)} imports {bad}"


def test_runtime_never_imports_ultralytics_or_torch():
    for path in (ROOT / "edge").rglob("*.py"):
        assert not _imports(path) & {"ultralytics", "torch"}, path


def test_layers_flow_one_way():
    """geometry knows nothing of mapping; config knows nothing of either."""
    for path in (ROOT / "edge" / "geometry").rglob("*.py"):
        assert not any(n.startswith("edge.mapping") for n in _module_imports(path)), path
    for path in (ROOT / "edge" / "config").rglob("*.py"):
        assert not any(n.startswith(("edge.mapping", "edge.geometry")) for n in _module_imports(path)), path


def _module_imports(path: Path) -> list[str]:
    tree = ast.parse(path.read_text())
    return [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module]
