"""calibration.gate on hand-built logs: labels, the sweep by hand, the criterion recovering a
simulated VLM's bias, the detector threshold, the stop confirmation's threshold, the trade-off, the
robot path (operator goals, MCAP recordings), the bad-input lines, and the harness sweeps."""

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
from sim_harness.sim_vlm import SimVLMParams, confirm_probability, gate_probability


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
        ("none", "no such file or directory"),
        ("empty", "neither a harness output"),
        ("no_gate", "none of its 4 decisions carries a gate answer (the run had no VLM judge"),
        ("no_truth", "decisions.jsonl:1: missing ground truth for goal 'object: stove'"),
        ("bad_goals", "goals.yaml: goal 'stove': expected [x, y] in metres"),
        ("bad_criterion", "--confirm-criterion cost:x needs a positive number R, got 'cost:x'"),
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
    elif make == "bad_criterion":
        _write_run(run, _decisions(4, SimVLMParams(), rng))
        extra = ["--confirm-criterion", "cost:x"]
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
    assert "gate    subtask SR" in text and "SIMULATED VLM" in text
    rows = json.loads((out / "sweep.json").read_text())
    assert [r["gate_threshold"] for r in rows] == [0.3, 0.9]
    for r in rows:
        m = json.loads((out / f"tau_{r['gate_threshold']:.2f}" / "metrics.json").read_text())
        assert m["run"]["gate_threshold"] == r["gate_threshold"] and r["subtask_sr"] == m["subtask_sr"]
    assert (out / "analysis" / "gate.yaml").is_file() and (out / "analysis" / "tradeoff.png").is_file()


def _confirms(n, params, rng, truth=True, goal="object: stove"):
    """Stop confirmations at candidates on the goal at (5, 0) (70 %) or 2 m off it, P(Yes) drawn
    from the simulated VLM's confirm model; every fifth one unanswered."""
    out = []
    for k in range(n):
        on = bool(rng.random() < 0.7)
        x = 5.0 if on else 3.0
        rec = {
            "scene": "s",
            "episode": "0",
            "subtask": k % 3,
            "goal": goal,
            "agent": 0,
            "step": k,
            "xy": [x, 0.0],
            "threshold": 0.5,
            "truth": {"d_goal_m": 0.0 if on else 2.0} if truth else None,
        }
        if k % 5 == 4:
            rec.update(outcome="unanswered", status="late")
        else:
            p = confirm_probability(on, params, float(rng.standard_normal()), rng)
            rec.update(p_yes=p, outcome="confirmed" if p >= 0.5 else "refused")
        out.append(rec)
    return out


def _write_confirms(path, confirms):
    (path / "confirms.jsonl").write_text("".join(json.dumps(c) + "\n" for c in confirms))


def test_sweep_of_confirmations_by_hand():
    L = analysis.Labelled
    # P(Yes) at the goal 0.9, 0.8, 0.6, 0.4; at look-alikes 0.7, 0.55, 0.2.
    items = [L(p, True, "") for p in (0.9, 0.8, 0.6, 0.4)] + [L(p, False, "") for p in (0.7, 0.55, 0.2)]
    rows = analysis.sweep(items)
    r = analysis.at(rows, 0.5)  # Yes: 0.9, 0.8, 0.6 right, 0.7, 0.55 wrong
    assert (r["tp"], r["fp"], r["precision"], r["recall"]) == (3, 2, 0.6, 0.75)
    # Precision 3/4 first at 0.56 (0.55 refused), 1.0 first at 0.71 (0.7 refused).
    assert analysis.recommend(rows, "precision:0.75")[0] == pytest.approx(0.56)
    assert analysis.recommend(rows, "precision:0.9")[0] == pytest.approx(0.71)
    # cost:R, false Yes + R x false No: R 0.5 and 0.1 are cheapest over (0.7, 0.8] (no false Yes, two
    # false Nos: 1.0 and 0.2), the middle of which is 0.76; R 2 over (0.2, 0.4] (two false Yes).
    assert analysis.recommend(rows, "cost:0.5")[0] == pytest.approx(0.76)
    assert analysis.recommend(rows, "cost:0.1")[0] == pytest.approx(0.76)
    assert analysis.recommend(rows, "cost:2")[0] == pytest.approx(0.31)
    with pytest.raises(analysis.CalibrationError, match="cost:R needs a positive number R"):
        analysis.recommend(rows, "cost:-1")


def test_confirm_threshold_is_tuned_from_logged_confirmations(tmp_path, capsys):
    rng = np.random.default_rng(11)
    params = SimVLMParams(confirm_persistence=0.0)
    run = tmp_path / "run"
    _write_run(run, _decisions(60, SimVLMParams(), rng))
    confirms = _confirms(1000, params, rng)
    _write_confirms(run, confirms)
    args = ["--runs", str(run), "--out", str(tmp_path / "o"), "--confirm-criterion", "precision:0.9"]
    assert calibrate(args) == 0
    rep = json.loads((tmp_path / "o" / "gate_report.json").read_text())
    c = rep["confirm"]
    answered = [x for x in confirms if "p_yes" in x]
    assert c["n"] == len(answered) == 800 and rep["runs"][0]["unanswered"] == 200
    assert c["positives"] == sum(x["truth"]["d_goal_m"] == 0.0 for x in answered)
    assert "prior" not in c  # these logs carry no detector evidence: P(Yes) alone
    # precision:0.9: the lowest threshold where 90 % of the Yes answers are at the goal.
    t = c["recommended"]
    yes = [x for x in answered if x["p_yes"] >= t - 1e-12]
    assert sum(x["truth"]["d_goal_m"] == 0.0 for x in yes) / len(yes) >= 0.9
    lower = [x for x in answered if x["p_yes"] >= t - 0.01 - 1e-12]
    assert sum(x["truth"]["d_goal_m"] == 0.0 for x in lower) / len(lower) < 0.9
    # With a 0.70 VLM and 70 % of the questions at the goal, that is well above 0.5.
    assert 0.55 < t < 0.85
    cfg = load_file(tmp_path / "o" / "gate.yaml")
    assert cfg.vlm.confirm_threshold == t and cfg.vlm.confirm_stops  # go1 confirms its stops
    assert edge_main(["config", "check", str(tmp_path / "o" / "gate.yaml")]) == 0
    assert (tmp_path / "o" / "confirm_curve.png").is_file()
    assert "stop confirmation: 800 answered questions" in capsys.readouterr().out
    # A VLM that says Yes too easily (bias +1.2) needs a higher threshold for the same precision.
    biased = tmp_path / "biased"
    _write_run(biased, _decisions(60, SimVLMParams(), rng))
    _write_confirms(biased, _confirms(1000, SimVLMParams(confirm_persistence=0.0, gate_bias=1.2), rng))
    assert calibrate(["--runs", str(biased), "--out", str(tmp_path / "o2"), *args[4:]]) == 0
    t2 = json.loads((tmp_path / "o2" / "gate_report.json").read_text())["confirm"]["recommended"]
    assert t2 > t + 0.1
    # youden instead: near 0.5 for the fair VLM.
    assert (
        calibrate(["--runs", str(run), "--out", str(tmp_path / "o3"), "--confirm-criterion", "youden"]) == 0
    )
    t3 = json.loads((tmp_path / "o3" / "gate_report.json").read_text())["confirm"]["recommended"]
    assert t3 == pytest.approx(0.5, abs=0.1)
    # The default, cost:0.125: the threshold with the fewest false Yes + 0.125 x false No, by brute force.
    assert calibrate(["--runs", str(run), "--out", str(tmp_path / "o4")]) == 0
    t4 = json.loads((tmp_path / "o4" / "gate_report.json").read_text())["confirm"]["recommended"]

    def cost(th):
        on = [x["truth"]["d_goal_m"] == 0.0 for x in answered]
        yes = [x["p_yes"] >= th - 1e-12 for x in answered]
        pairs = list(zip(yes, on, strict=True))
        return sum(y and not o for y, o in pairs) + 0.125 * sum(o and not y for y, o in pairs)

    best = min(cost(th / 100) for th in range(101))
    assert cost(t4) == pytest.approx(best) and t4 > t  # a wrong Yes costs 8 wrong Nos: higher still
    # A threshold for P(Yes) alone never meets the fitted prior of the profile it extends.
    assert calibrate(["--runs", str(run), "--out", str(tmp_path / "o5"), "--extends", "sim_goat"]) == 0
    cfg5 = load_file(tmp_path / "o5" / "gate.yaml")
    assert cfg5.vlm.confirm_prior == (0.0,) * 5 and cfg5.vlm.confirm_threshold == t4
    note = json.loads((tmp_path / "o5" / "gate_report.json").read_text())["confirm"]["prior_note"]
    assert note.startswith("800 of 800 confirmations carry no detector evidence")


def test_robot_confirmations_are_labelled_from_operator_goals_only(tmp_path, capsys):
    rng = np.random.default_rng(13)
    run = tmp_path / "robot"
    _write_run(run, _decisions(100, SimVLMParams(gate_accuracy=0.95), rng, truth=False))
    _write_confirms(
        run, _confirms(300, SimVLMParams(confirm_accuracy=0.95, confirm_persistence=0.0), rng, False)
    )
    (tmp_path / "goals.yaml").write_text("goal_xy: [5.0, 0.0]\n")
    args = ["--runs", str(run), "--out", str(tmp_path / "o"), "--goals", str(tmp_path / "goals.yaml")]
    assert calibrate(args) == 0
    c = json.loads((tmp_path / "o" / "gate_report.json").read_text())["confirm"]
    assert c["n"] == 240 and c["at"]["0.50"]["precision"] > 0.9  # labels agree with a 0.95 VLM
    # The goal at a 0.5 m offset still labels the candidates (1.0 m point tolerance on the robot).
    (tmp_path / "goals.yaml").write_text("goal_xy: [5.5, 0.0]\n")
    assert calibrate([*args[:3], str(tmp_path / "o2"), *args[4:]]) == 0
    c2 = json.loads((tmp_path / "o2" / "gate_report.json").read_text())["confirm"]
    assert c2["positives"] == c["positives"]


def test_mcap_recordings_are_read_as_robot_logs(tmp_path, capsys):
    pytest.importorskip("rosbags", reason="the 'ros' extra (rosbags)")
    from mcap_helpers import SeededJudge, record_sim, rewrite

    from calibration.mcap_run import McapRun
    from calibration.runs import open_run
    from edge.runtime.recording_mcap import read_recording

    class MarkingJudge(SeededJudge):  # says which frontiers it lettered, as VLMJudge does
        def judge(self, request):
            self.last_detail = {"marked": list(range(len(request.frontiers)))} if request.frontiers else None
            return super().judge(request)

    rec = tmp_path / "robot.mcap.d"
    record_sim(rec, judge=MarkingJudge(3), max_steps=120, confirm=True)
    run = open_run(rec)
    assert isinstance(run, McapRun)
    decisions = list(run.decisions())
    gates = [d for d in decisions if d["gate"] is not None]
    assert decisions and gates and all(d["truth"] is None for d in decisions)
    assert {d["goal"] for d in decisions} <= {
        "object: bathtub",
        "description: the white wardrobe in the bedroom, next to the brown nightstand",
    }
    assert all(len(d["pose"]) == 3 and d["frontiers"] for d in decisions)
    dets = list(run.detections())
    assert dets and any(d["xy"] is not None for d in dets)
    asks = list(run.confirmations())
    traced = [a.trace["confirm"] for a in read_recording(rec).actions if (a.trace or {}).get("confirm")]
    assert asks and [(a["xy"], a.get("p_yes"), a["outcome"]) for a in asks] == [
        (c["xy"], c.get("p_yes"), c["outcome"]) for c in traced
    ]
    keys = {"object: bathtub": "goal0", "description: the white wardrobe": "goal1"}
    for d in [*decisions, *dets, *asks]:
        assert d["goal_key"] == next(k for t, k in keys.items() if d["goal"].startswith(t)), d
    assert all(a["truth"] is None for a in asks)
    # Labels come from the operator's positions (1 m around the point), never from the run's own STOPs.
    goals = {"goals": {"bathtub": [3.2, 0.0], "wardrobe": [-2.1, 3.0]}}
    operator = {k: tuple(v) for k, v in goals["goals"].items()}
    items, counts = analysis.label_confirms(asks, operator, None)
    answered = [a for a in asks if a.get("p_yes") is not None]
    assert len(items) == len(answered) and counts["confirmations"] == len(asks)
    for item, a in zip(items, answered, strict=True):
        g = operator["bathtub" if a["goal_key"] == "goal0" else "wardrobe"]
        assert item.positive == (math.hypot(a["xy"][0] - g[0], a["xy"][1] - g[1]) <= 1.0)
    assert analysis.label_confirms(asks, {}, None)[1]["no_truth"] == len(answered)
    (tmp_path / "goals.yaml").write_text(json.dumps(goals))
    out = tmp_path / "o"
    assert calibrate(["--runs", str(rec), "--out", str(out), "--goals", str(tmp_path / "goals.yaml")]) == 0
    rep = json.loads((out / "gate_report.json").read_text())
    assert rep["runs"][0]["reader"] == "McapRun"
    assert rep["gate"]["n"] == len([g for g in gates if g["judged"] is not None])
    assert rep["runs"][0]["confirmations"] == len(asks)
    # On the robot the live frame numbers count every camera frame while the recording keeps the
    # frames perception used, and goal ids are optional: frames are found by stamp, pursuits by order.
    from edge.config.schema import RosConfig

    def shift(r):
        r["frame_seq"] += 1000
        return r

    def renumber(r):
        return {**shift(r), "goal_id": ""}

    mid, moved = tmp_path / "mid.mcap.d", tmp_path / "moved.mcap.d"
    rewrite(rec, mid, RosConfig().trace_topic, renumber)
    rewrite(mid, moved, "/anygoal/perception", shift)
    again = open_run(moved)
    assert list(again.decisions()) == [
        {**d, "where": d["where"].replace(str(rec), str(moved))} for d in decisions
    ]
    assert [(d["goal_key"], d["xy"], d["confidence"]) for d in again.detections()] == [
        (d["goal_key"], d["xy"], d["confidence"]) for d in dets
    ]
    # Not an AnyGoal recording: one line.
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap")
    capsys.readouterr()
    assert calibrate(["--runs", str(bad), "--out", str(tmp_path / "o2")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.mcap" in err[0] and "not a readable rosbag2/MCAP recording" in err[0]


def test_confirm_sweep_runs_the_harness_per_confirm_threshold(tmp_path, capsys):
    out = tmp_path / "sweep"
    args = ["sweep", "--param", "confirm", "--thresholds", "0.2,0.95", "--out", str(out), "--"]
    args += ["--vlm", "sim", "--limit", "1", "--max-steps", "40"]
    assert calibrate(args) == 0
    text = capsys.readouterr().out
    assert "sweep of the confirm threshold" in text and "confirm subtask SR" in text
    rows = json.loads((out / "sweep.json").read_text())
    assert [r["confirm_threshold"] for r in rows] == [0.2, 0.95]
    for r in rows:
        run = out / f"confirm_{r['confirm_threshold']:.2f}"
        m = json.loads((run / "metrics.json").read_text())
        assert m["run"]["confirm_threshold"] == r["confirm_threshold"] and m["run"]["gate_threshold"] == 0.5
        assert load_file(run / "profile.yaml").vlm.confirm_stops
    rep = json.loads((out / "analysis" / "gate_report.json").read_text())
    assert [row["confirm_threshold"] for row in rep.get("tradeoff", [])] == [0.2, 0.95]


def test_the_detectors_prior_is_fitted_and_sharpens_the_confirmation(tmp_path, capsys):
    """Confirmations whose truth follows logit P(on goal) = logit P(Yes) + w* . f: the fit recovers
    w*, and the fused posterior keeps more of the right Yes answers at the same precision."""
    rng = np.random.default_rng(17)
    w_true = np.array([-2.0, -2.0, 3.0, 0.8, 1.0])
    confirms = []
    for k in range(4000):
        has = float(rng.random() < 0.5)
        f = [
            1.0,
            has,
            has * float(rng.uniform(0.6, 0.95)),
            math.log1p(int(rng.poisson(3))),
            float(rng.uniform(0.3, 1)),
        ]
        p = float(rng.uniform(0.05, 0.95))
        on = bool(rng.random() < 1 / (1 + math.exp(-(math.log(p / (1 - p)) + w_true @ np.array(f)))))
        confirms.append(
            {
                "scene": "s",
                "episode": "0",
                "subtask": k % 5,
                "goal": "object: stove",
                "xy": [0.0, 0.0],
                "p_yes": p,
                "outcome": "confirmed" if p >= 0.5 else "refused",
                "evidence": f,
                "truth": {"d_goal_m": 0.0 if on else 2.0},
            }
        )
    items, _ = analysis.label_confirms([{**c, "where": f"c:{i}"} for i, c in enumerate(confirms)], {}, None)
    np.testing.assert_allclose(
        analysis.fit_prior(items, ridge=0.0).weights, w_true, atol=0.5
    )  # max. likelihood
    # The tool's light penalty shares the weight between has_match and match (nearly collinear), and
    # leaves what they add together at a typical match, and the other weights, where they were.
    w = np.array(analysis.fit_prior(items).weights)
    np.testing.assert_allclose(w[[0, 3, 4]], w_true[[0, 3, 4]], atol=0.3)
    assert w[1] + 0.78 * w[2] == pytest.approx(w_true[1] + 0.78 * w_true[2], abs=0.3)
    run = tmp_path / "run"
    _write_run(run, _decisions(60, SimVLMParams(), rng))
    _write_confirms(run, confirms)
    args = ["--runs", str(run), "--out", str(tmp_path / "o"), "--extends", "sim_goat"]
    assert calibrate([*args, "--confirm-criterion", "precision:0.8"]) == 0
    c = json.loads((tmp_path / "o" / "gate_report.json").read_text())["confirm"]
    np.testing.assert_allclose(c["prior"]["weights"], w, atol=1e-6)
    fused = c["at"][f"rec {c['recommended']:.2f}"]
    assert fused["precision"] >= 0.8 and fused["recall"] > c["plain"]["at"]["recall"] + 0.05  # 0.49 vs 0.40
    cfg = load_file(tmp_path / "o" / "gate.yaml")
    assert cfg.vlm.confirm_prior == pytest.approx(tuple(round(v, 4) for v in w))
    assert cfg.vlm.confirm_threshold == c["recommended"]
    assert "with the detector's prior (bias" in capsys.readouterr().out
    # Evidence that separates the labels has no finite estimate: said, and P(Yes) alone is used.
    split = [
        {**c, "evidence": [1.0, 0.0, 0.0, 0.0, 1.0 if c["truth"]["d_goal_m"] == 0.0 else 0.0]}
        for c in confirms
    ]
    _write_confirms(run, split)
    assert calibrate([*args[:3], str(tmp_path / "o3"), *args[4:]]) == 0
    c3 = json.loads((tmp_path / "o3" / "gate_report.json").read_text())["confirm"]
    assert (
        "prior" not in c3
        and "max_confidence" in c3["prior_note"]
        and "separate the labels" in c3["prior_note"]
    )
    _write_confirms(run, confirms)
    # The default, cost:0.125, on the fitted (calibrated) posterior: the Bayes threshold 1 / 1.125.
    assert calibrate([*args[:3], str(tmp_path / "o2"), *args[4:]]) == 0
    c2 = json.loads((tmp_path / "o2" / "gate_report.json").read_text())["confirm"]
    assert c2["recommended"] == 0.89 and "1 / (1 + R)" in c2["criterion"]


def test_a_detection_record_gives_the_projectors_own_verdict():
    # An image-goal detection of confidence 0.386 matched at 0.709: the projector compares
    # 0.386 x 0.709 = 0.274 with its 0.30 threshold and refuses it. The log said "accepted" (it
    # compared the bare confidence), so the explainer called a refused sighting accepted.
    from calibration.analysis import label_detections
    from calibration.readers import detection_record
    from edge.geometry.grid import GridSpec
    from edge.mapping.goal_projector import GoalDetection, Projection

    grid = GridSpec.lattice(0.05)
    image = GoalDetection(np.ones((2, 2), bool), 0.386, "coffee table", match_score=0.709)
    rows, cols = np.array([10, 12]), np.array([20, 20])
    rec = detection_record(image, Projection("accepted", 0.386, 1.0, rows, cols), grid, 0.30)
    assert rec["evidence"] == pytest.approx(0.386 * 0.709) and rec["confidence"] == 0.386
    assert rec["reason"] == "low_confidence" and rec["projection"] == "accepted"
    assert rec["xy"] == [pytest.approx(1.025), pytest.approx(0.575)]  # the median cell centre, metres
    obj = GoalDetection(np.ones((2, 2), bool), 0.386, "coffee table")  # no matcher: the confidence
    plain = detection_record(obj, Projection("accepted", 0.386, 1.0, rows, cols), grid, 0.30)
    assert plain["evidence"] == 0.386 and plain["reason"] == "accepted"
    # The threshold is tuned on the projector's scale (older logs without "evidence": the confidence).
    recs = [{**r, "where": "w", "truth": {"d_goal_m": 0.1}} for r in (rec, plain)]
    older = {k: v for k, v in recs[1].items() if k != "evidence"}
    labelled, _ = label_detections([*recs, older], None, None, None)
    assert [round(x.score, 4) for x in labelled] == [0.2737, 0.386, 0.386]
