"""Bad start-up conditions end ``edge run`` with one line and a distinct exit code each
(``edge/runtime/errors.py``), through the real command line."""

from __future__ import annotations

import sys

import pytest
from robot_run import FakeCamera, install

from edge.cli import main
from edge.runtime import errors


@pytest.fixture
def robot(monkeypatch, tmp_path):
    fakes: dict = {}
    install(fakes)  # the fake camera, and no ROS node in these runs
    for name, mod in fakes.items():
        monkeypatch.setitem(sys.modules, name, mod)
    cfg = tmp_path / "field.yaml"
    cfg.write_text("extends: go1\nperception:\n  backend: none\nruntime:\n  startup_timeout_s: 0.5\n")

    def run(*extra, mode="ok", profile=str(cfg)):
        FakeCamera.mode = mode
        return main(["run", "--profile", profile, "--checkpoint-dir", str(tmp_path / "ck"), *extra])

    return run


def one_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    last = err[-1]
    assert last.startswith("edge run: ") or last.startswith("config error")
    return last


def test_bad_config_is_2(robot, tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("runtime:\n  staleness_s: -1\n")
    assert robot("--no-ros", profile=str(bad)) == errors.EXIT_CONFIG == 2
    assert "runtime.staleness_s = -1" in one_line(capsys)


def test_no_camera_is_3(robot, capsys):
    assert robot("--no-ros", mode="absent") == errors.EXIT_NO_CAMERA == 3
    assert one_line(capsys) == "edge run: no camera: no RealSense device connected"
    assert robot("--no-ros", mode="silent") == 3
    assert one_line(capsys) == "edge run: no camera: no frame from fake-realsense within 0.5 s"


def test_failing_models_are_4(robot, tmp_path, capsys):
    # The real factory, on a manifest that is not there: one line naming it, exit 4.
    cfg = tmp_path / "models.yaml"
    missing = tmp_path / "nowhere" / "manifest.yaml"
    cfg.write_text(f"extends: go1\nperception:\n  backend: onnx\n  manifest: {missing}\n")
    assert robot("--no-ros", profile=str(cfg)) == errors.EXIT_MODELS == 4
    line = one_line(capsys)
    assert line.startswith("edge run: perception (onnx) failed to load: ") and str(missing) in line

    # A damaged model file behind a manifest that exists is the same exit code.
    model = tmp_path / "m" / "yolo_world.onnx"
    model.parent.mkdir()
    model.write_bytes(b"not an onnx graph")
    manifest = model.parent / "manifest.yaml"
    manifest.write_text("models:\n  yolo_world:\n    file: yolo_world.onnx\n")
    cfg.write_text(f"extends: go1\nperception:\n  backend: onnx\n  manifest: {manifest}\n")
    assert robot("--no-ros", profile=str(cfg)) == 4
    assert "perception (onnx) failed to load: " in one_line(capsys)


def test_sim_perception_on_a_robot_is_4(robot, tmp_path, capsys):
    cfg = tmp_path / "sim.yaml"
    cfg.write_text("extends: go1\nperception:\n  backend: sim\n")
    assert robot("--no-ros", profile=str(cfg)) == 4
    assert "exists only with --source sim" in one_line(capsys)


def test_no_pose_is_5(robot, capsys):
    assert robot("--no-ros") == errors.EXIT_NO_POSE == 5
    assert one_line(capsys) == "edge run: no pose from the frames (none attached) within 0.5 s"


def test_unusable_checkpoint_dir_is_6(robot, tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    assert robot("--no-ros", "--checkpoint-dir", str(tmp_path / "file" / "ck"), mode="with_pose") == 6
    assert "is not usable" in one_line(capsys)


def test_bad_goals_file_is_7(robot, tmp_path, capsys):
    g = tmp_path / "goals.yaml"
    g.write_text("{chair: 1}\n")
    assert robot("--no-ros", "--goals", str(g)) == errors.EXIT_GOALS == 7
    assert "expected a list of goals" in one_line(capsys)


def test_missing_ros_is_8(robot, capsys):
    assert robot() == errors.EXIT_MIDDLEWARE == 8
    line = one_line(capsys)
    assert line.startswith("edge run: ROS 2 is unavailable") and line.endswith("or use --no-ros")


def test_codes_are_distinct_and_the_unit_does_not_restart_the_hopeless_ones():
    codes = [errors.EXIT_OK, errors.EXIT_INTERNAL, errors.EXIT_CONFIG]
    codes += [c.exit_code for c in errors.StartupError.__subclasses__()]
    assert sorted(codes) == list(range(10))  # 0 .. 9, each meaning one thing
    from edge.service.unit import template

    line = next(x for x in template().splitlines() if x.startswith("RestartPreventExitStatus="))
    assert line.split("=")[1].split() == [str(c) for c in errors.NO_RESTART]


def test_poses_in_another_time_base_are_5_naming_both(robot, capsys):
    # Frames on the Unix clock, poses on a recording's clock: no frame ever finds its pose.
    assert robot("--no-ros", mode="other_clock") == errors.EXIT_NO_POSE
    line = one_line(capsys)
    assert "frames found no pose: frames stamped 1.70e+09 s, poses 5." in line
    assert line.endswith("poses must be in the frames' time base (the recording's, in playback)")


def test_sim_with_an_unwritable_checkpoint_folder_is_6_not_a_failed_run(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    out = tmp_path / "out"
    argv = ["run", "--source", "sim", "--limit", "1", "--max-steps", "5", "--out", str(out)]
    assert main([*argv, "--checkpoint-dir", str(tmp_path / "file" / "ck")]) == errors.EXIT_CHECKPOINT
    assert "cannot be created" in one_line(capsys)
    assert not (out / "metrics.json").exists()  # nothing ran: no SR 0.00 run to mistake for a result
