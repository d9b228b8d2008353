"""The harness's `--perception onnx`: the robot's perception code on rendered RGB, end to end
(here on the test graphs; with random-init full-size models it measures latency, not accuracy)."""

from __future__ import annotations

import json

from perception_fixtures import build_model_set

from sim_harness.cli import main


def test_harness_runs_the_onnx_perception(tmp_path):
    manifest = build_model_set(tmp_path / "graphs", slots=32)
    profile = tmp_path / "sim_onnx.yaml"
    profile.write_text(
        "extends: sim_goat\n"
        f"perception:\n  manifest: {manifest}\n  input_size: 320\n"
        "onnx:\n  providers: cpu\n  warmup_runs: 0\n"
    )
    out = tmp_path / "run"
    rc = main(
        [
            "run",
            "--perception",
            "onnx",
            "--profile",
            str(profile),
            "--limit",
            "1",
            "--max-steps",
            "4",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["run"]["perception"]["summary"].startswith("ONNX YOLO-World@320 + MobileSAM + CLIP")
    assert metrics["n_subtasks"] >= 1


def test_harness_reports_a_model_problem_in_one_line(tmp_path, capsys):
    profile = tmp_path / "p.yaml"
    profile.write_text(f"extends: sim_goat\nperception:\n  manifest: {tmp_path / 'missing.yaml'}\n")
    assert (
        main(
            ["run", "--perception", "onnx", "--profile", str(profile), "--limit", "1", "--out", str(tmp_path)]
        )
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert err == f"sim_harness: {tmp_path / 'missing.yaml'}: manifest not found " + (
        "(set perception.manifest, or run models/export.py)"
    )


def test_habitat_image_goal_camera_follows_the_episode():
    from sim_harness.episodes import ImageGoalParams
    from sim_harness.habitat_backend import image_goal_view

    params = ImageGoalParams(
        position=(1.0, 1.31, -2.0), rotation=(0.0, 0.7071, 0.0, 0.7071), hfov=79.0, dimensions=(512, 640)
    )
    spec, position, wxyz = image_goal_view(params)
    assert spec.kind == "color" and spec.resolution_hw == (512, 640) and spec.hfov_deg == 79.0
    assert spec.position == (0.0, 0.0, 0.0)  # the sensor's own pose carries the camera position
    assert position == (1.0, 1.31, -2.0)
    assert wxyz == (0.7071, 0.0, 0.7071, 0.0)  # habitat's [x, y, z, w] -> numpy-quaternion's (w, x, y, z)
