"""The full-size export end to end (marker ``export``; needs the ``export`` extra; minutes):
random-init YOLO-World-s, MobileSAM and CLIP ViT-B/32 -> ONNX -> manifest -> the runtime loads
them unchanged and runs one perception step. Run with `make test-export`."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from helpers import make_cfg
from perception_fixtures import ROOT

from edge.decision.goals import Goal
from edge.perception import PerceptionInput, build_perception, check_models
from edge.perception.manifest import load_manifest

pytestmark = pytest.mark.export


def test_random_init_export_loads_in_the_runtime(tmp_path):
    pytest.importorskip("torch")
    pytest.importorskip("ultralytics")
    out = tmp_path / "models"
    proc = subprocess.run(
        [sys.executable, "-m", "models.export", "--random-init", "--out", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=1800,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stderr.count("onnxruntime matches torch") == 6  # YOLO twice (640, 320), SAM x2, CLIP x2
    manifest = out / "manifest.yaml"
    assert check_models(manifest) == []
    committed = load_manifest(ROOT / "models" / "manifest.yaml")
    for role, spec in load_manifest(manifest).models.items():
        want = committed[role]
        assert [(t.name, t.dtype) for t in spec.inputs] == [(t.name, t.dtype) for t in want.inputs], role
        assert [t.name for t in spec.outputs] == [t.name for t in want.outputs], role
    cfg = make_cfg("go1", **{"perception.manifest": str(manifest), "onnx.providers": "cpu"})
    p = build_perception(cfg)
    goal = p.prepare_goal(Goal("image", "chair", image=np.full((64, 64, 3), 200, np.uint8)))
    assert len(goal.embedding) == 512
    rgb = np.random.default_rng(0).integers(0, 255, (240, 424, 3), dtype=np.uint8)
    out = p.perceive(PerceptionInput(rgb, np.full((240, 424), 2.0, np.float32), 0.0), goal, True)
    assert out.goal_detections is not None and 0.0 <= out.relevance <= 1.0
    assert "yolo_ms" in out.timings_ms
