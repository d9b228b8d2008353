"""calibration.gate on hand-built logs: labels, the sweep by hand, the criterion recovering a
simulated VLM's bias, the detector threshold, the trade-off, the robot path (operator goals), the
bad-input lines, and the harness sweep."""

from __future__ import annotations

import csv
import json
import math

import cv2
import numpy as np
import pytest

from calibration import analysis
from calibration.gate import main as calibrate
from calibration.labels import best_index, landed_on_goal, leads_towards
from edge.cli import main as edge_main
from edge.config.loader import load_file
from sim_harness.sim_vlm import SimVLMParams, gate_probability


def test_label_rules_by_hand():
    assert leads_towards(2.0, 3.0) and not leads_towards(3.0, 3.0) and not leads_towards(4.0, 3.0)
    assert not leads_towards(math.inf, 3.0) and leads_towards(5.0, math.inf)
    assert best_index([3.0, math.inf, 1.0, 1.0]) == 2 and best_index([math.inf]) is None
    assert landed_on_goal(0.4) and not landed_on_goal(0.6) and not landed_on_goal(None)


def test_sweep_and_recommendation_by_hand():
    L = analysis.Labelled
    items = [L(0.9, True, "a"), L(0.8, True, "b"), L(0.7, False, "c"), L(0.4, True, "d"), L(0.2, False, "e")]
    rows = analysis.sweep(items)
    r = analysis.at(rows, 0.5)  # open: 0.9, 0.8, 0.7 -> TP 2, FP 1
    assert (r["tp"], r["fp"], r["precision"], r["recall"], r["fpr"]) == (2, 1, 2 / 3, 2 / 3, 0.5)
    assert r["f1"] == pytest.approx(2 / 3) and r["youden"] == pytest.approx(1 / 6)
    r = analysis.at(rows, 0.75)  # open: 0.9, 0.8
    assert (r["precision"], r["recall"], r["fpr"]) == (1.0, 2 / 3, 0.0)
    # J is 2/3 for every threshold in (0.7, 0.8]: the middle of that plateau.
    t, why = analysis.recommend(rows, "youden")
    assert 0.74 <= t <= 0.76 and "Youden" in why
    # Precision 3/4 from 0.21 (0.9, 0.8, 0.7, 0.4 open); 1.0 only from 0.71.
    assert analysis.recommend(rows, "precision:0.7")[0] == pytest.approx(0.21)
    assert analysis.recommend(rows, "precision:0.8")[0] == pytest.approx(0.71)
    assert analysis.at(rows, 1.0)["precision"] is None  # nothing open: undefined, not 0
    with pytest.raises(analysis.CalibrationError, match="--criterion must be"):
        analysis.recommend(rows, "accuracy")


def _decisions(n, params, rng, goal="object: stove", truth=True):
    """Decisions with the judged frontier 1 m from the robot, towards or away from the goal at
    (5, 0); the gate drawn from the simulated VLM's model."""
    out = []
    for k in range(n):
        towards = bool(rng.random() < 0.5)
        fx = 1.0 if towards else -1.0
        rec = {
            "scene": "s",
            "episode": "0",
            "subtask": k % 3,
            "goal": goal,
            "category": goal.split(": ")[-1],
            "agent": 0,
            "step": k,
            "pose": [0.0, 0.0, 0.0 if towards else math.pi],
            "gate": gate_probability(towards, params, rng),
            "gate_threshold": 0.5,
            "marked": [0],
            "judged": 0,
            "frontiers": [{"xy": [fx, 0.0]}],
            "truth": {"d_goal": [abs(5.0 - fx)], "d_goal_robot": 5.0} if truth else None,
        }
        out.append(rec)
    return out


def _write_run(path, decisions, detections=(), metrics=None, subtasks=()):
    path.mkdir(parents=True, exist_ok=True)
    (path / "decisions.jsonl").write_text("".join(json.dumps(d) + "\n" for d in decisions))
    (path / "detections.jsonl").write_text("".join(json.dumps(d) + "\n" for d in detections))
    if metrics is not None:
        (path / "metrics.json").write_text(json.dumps(metrics))
        with (path / "subtasks.csv").open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=["scene_id", "episode_id", "index"])
            w.writeheader()
            w.writerows({"scene_id": "s", "episode_id": "0", "index": i} for i in subtasks)


def test_the_criterion_recovers_a_simulated_vlm_bias(tmp_path, capsys):
    rng = np.random.default_rng(3)
    fair = tmp_path / "fair"
    _write_run(fair, _decisions(1500, SimVLMParams(), rng))
    assert calibrate(["--runs", str(fair), "--out", str(tmp_path / "o1")]) == 0
    t_fair = json.loads((tmp_path / "o1" / "gate_report.json").read_text())["gate"]["recommended"]
    assert t_fair == pytest.approx(0.5, abs=0.08)
    yes_sayer = tmp_path / "biased"
    _write_run(yes_sayer, _decisions(1500, SimVLMParams(gate_bias=1.2), rng))
    assert calibrate(["--runs", str(yes_sayer), "--out", str(tmp_path / "o2")]) == 0
    rep = json.loads((tmp_path / "o2" / "gate_report.json").read_text())
    # sigmoid(1.2) = 0.77: a model biased towards Yes needs a higher threshold.
    assert rep["gate"]["recommended"] == pytest.approx(0.77, abs=0.08)
    assert set(rep["gate"]["at"]) == {"0.50", "0.60", f"rec {rep['gate']['recommended']:.2f}"}
    out = capsys.readouterr().out
    assert "  0.50 " in out and "  0.60 " in out and "recommended gate threshold" in out
    cfg = load_file(tmp_path / "o2" / "gate.yaml")
    assert cfg.scoring.gate_threshold == rep["gate"]["recommended"] and cfg.nav.max_steps == 300  # go1
    assert edge_main(["config", "check", str(tmp_path / "o2" / "gate.yaml")]) == 0
    img = cv2.imread(str(tmp_path / "o2" / "pr_curve.png"))
    assert img is not None and img.shape[0] > 300 and img.shape[1] > 600


def test_detector_threshold_is_tuned_from_logged_detections(tmp_path):
    rng = np.random.default_rng(5)
    dets = []
    for _ in range(400):
        on = bool(rng.random() < 0.5)
        conf = float(np.clip(rng.normal(0.7 if on else 0.4, 0.08), 0.01, 0.99))
        d = 0.1 if on else 2.0
        dets.append(
            {
                "scene": "s",
                "episode": "0",
                "subtask": 0,
                "confidence": conf,
                "xy": [0.0, 0.0],
                "truth": {"d_goal_m": d},
            }
        )
    dets.append(
        {
            "scene": "s",
            "episode": "0",
            "subtask": 0,
            "confidence": 0.9,
            "xy": None,
            "truth": {"d_goal_m": None},
        }
    )
    _write_run(tmp_path / "run", _decisions(50, SimVLMParams(), rng), dets)
    assert calibrate(["--runs", str(tmp_path / "run"), "--out", str(tmp_path / "o")]) == 0
    rep = json.loads((tmp_path / "o" / "gate_report.json").read_text())
    assert rep["runs"][0]["not_projected"] == 1
    t = rep["detector"]["recommended"]
    assert 0.5 < t < 0.65  # between the two confidence modes, leaning to precision (F0.5)
    assert load_file(tmp_path / "o" / "gate.yaml").projector.confidence_threshold == t
    assert (tmp_path / "o" / "detector_curve.png").is_file()


def _metrics(t, sr, fs, be, n=3):
    return {
        "subtask_sr": sr,
        "spl": sr / 2,
        "false_stop_share": fs,
        "budget_exhausted_share": be,
        "n_subtasks": n,
        "run": {"gate_threshold": t, "vlm": "SIMULATED VLM"},
    }


def test_tradeoff_over_runs_at_several_thresholds_and_mixed_goals(tmp_path, capsys):
    rng = np.random.default_rng(7)
    for t, sr, fs in ((0.4, 0.6, 0.75), (0.6, 0.7, 0.25)):
        _write_run(
            tmp_path / f"t{t}",
            _decisions(100, SimVLMParams(), rng),
            (),
            _metrics(t, sr, fs, 1 - fs),
            [0, 1, 2],
        )
    runs = [str(tmp_path / "t0.4"), str(tmp_path / "t0.6")]
    assert calibrate(["--runs", *runs, "--out", str(tmp_path / "o")]) == 0
    rep = json.loads((tmp_path / "o" / "gate_report.json").read_text())
    low, high = rep["tradeoff"]
    assert (low["gate_threshold"], high["gate_threshold"]) == (0.4, 0.6)
    assert low["false_stop_rate"] == pytest.approx(0.4 * 0.75) and high[
        "budget_exhausted_rate"
    ] == pytest.approx(0.3 * 0.75)
    assert (tmp_path / "o" / "tradeoff.png").is_file()
    _write_run(
        tmp_path / "other", _decisions(100, SimVLMParams(), rng), (), _metrics(0.7, 0.5, 0.5, 0.5), [0, 1, 5]
    )
    capsys.readouterr()
    assert calibrate(["--runs", *runs, str(tmp_path / "other"), "--out", str(tmp_path / "o2")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert (
        len(err) == 1
        and err[0].startswith("calibration.gate: mixed goals:")
        and "other/metrics.json" in err[0]
    )


def test_robot_logs_are_labelled_from_operator_goal_positions(tmp_path, capsys):
    rng = np.random.default_rng(9)
    decisions = _decisions(200, SimVLMParams(gate_accuracy=0.95), rng, truth=False)
    _write_run(tmp_path / "robot", decisions)
    (tmp_path / "goals.yaml").write_text("goal_xy: [5.0, 0.0]\n")
    args = [
        "--runs",
        str(tmp_path / "robot"),
        "--out",
        str(tmp_path / "o"),
        "--goals",
        str(tmp_path / "goals.yaml"),
    ]
    assert calibrate(args) == 0
    rep = json.loads((tmp_path / "o" / "gate_report.json").read_text())
    assert rep["gate"]["at"]["0.50"]["precision"] > 0.85  # the labels agree with the (accurate) gate
    # One position for a log that pursued two goals: say so.
    mixed = decisions[:100] + [{**d, "goal": "object: bed", "category": "bed"} for d in decisions[100:]]
    _write_run(tmp_path / "robot2", mixed)
    args[1], args[3] = str(tmp_path / "robot2"), str(tmp_path / "o2")
    capsys.readouterr()
    assert calibrate(args) == 2
    err = capsys.readouterr().err
    assert "mixed goals:" in err and "2 goals (object: bed, object: stove)" in err and "goals.yaml" in err


@pytest.mark.parametrize(
    ("make", "message"),
    [
        ("none", "no such directory"),
        ("empty", "neither a harness output"),
        ("no_gate", "none of its 4 decisions carries a gate answer (the run had no VLM judge"),
        ("no_truth", "decisions.jsonl:1: missing ground truth for goal 'object: stove'"),
        ("bad_goals", "goals.yaml: goal 'stove': expected [x, y] in metres"),
    ],
)
def test_bad_input_gives_one_line_naming_the_file(tmp_path, capsys, make, message):
    rng = np.random.default_rng(0)
    run = tmp_path / "run"
    extra = []
    if make == "empty":
        run.mkdir()
    elif make == "no_gate":
        _write_run(run, [{**d, "gate": None} for d in _decisions(4, SimVLMParams(), rng)])
    elif make == "no_truth":
        _write_run(run, _decisions(4, SimVLMParams(), rng, truth=False))
    elif make == "bad_goals":
        _write_run(run, _decisions(4, SimVLMParams(), rng, truth=False))
        (tmp_path / "goals.yaml").write_text("goals:\n  stove: [1, 2, 3]\n")
        extra = ["--goals", str(tmp_path / "goals.yaml")]
    assert calibrate(["--runs", str(run), "--out", str(tmp_path / "o"), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("calibration.gate: ") and message in err[0], err


def test_sweep_runs_the_harness_per_threshold_and_tabulates(tmp_path, capsys):
    assert calibrate(["sweep", "--thresholds", "0.5", "--", "--limit", "1"]) == 2
    assert "have no --vlm" in capsys.readouterr().err
    out = tmp_path / "sweep"
    args = [
        "sweep",
        "--thresholds",
        "0.3,0.9",
        "--out",
        str(out),
        "--",
        "--vlm",
        "sim",
        "--limit",
        "1",
        "--max-steps",
        "4",
    ]
    assert calibrate(args) == 0
    text = capsys.readouterr().out
    assert "gate  subtask SR" in text and "SIMULATED VLM" in text
    rows = json.loads((out / "sweep.json").read_text())
    assert [r["gate_threshold"] for r in rows] == [0.3, 0.9]
    for r in rows:
        m = json.loads((out / f"tau_{r['gate_threshold']:.2f}" / "metrics.json").read_text())
        assert m["run"]["gate_threshold"] == r["gate_threshold"] and r["subtask_sr"] == m["subtask_sr"]
    assert (out / "analysis" / "gate.yaml").is_file() and (out / "analysis" / "tradeoff.png").is_file()
