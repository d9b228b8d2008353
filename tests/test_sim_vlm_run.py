"""`sim_harness run --vlm sim` end to end: the report names the SIMULATED VLM, the logs carry what
calibration needs, the recording carries the judge's answers and replays identically with them,
and the calibration tool reads both the run and its recording."""

from __future__ import annotations

import csv
import dataclasses
import json
import shutil

import numpy as np
import pytest

from calibration.gate import main as calibrate
from edge.cli import main as edge_main
from edge.config import load_profile
from edge.decision.scoring import minmax
from edge.decision.stop_evidence import posterior
from edge.mapping.value_map import ucb
from sim_harness.cli import main
from sim_harness.episodes import load_episodes
from sim_harness.frames import hab_to_map_xy
from sim_harness.paths import BUNDLED_EPISODES
from sim_harness.recording import replay
from tests.helpers import reseal

BETA = load_profile("sim_goat").bvm.beta  # the run's profile


@pytest.fixture(scope="module")
def vlm_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("vlm_run")
    # The ideal oracle keeps the detection log exact (confidence 0.9, on the goal); the logging path
    # is the same under the honest presets, whose detections test_sim_perception checks.
    args = ["run", "--limit", "1", "--max-steps", "40", "--vlm", "sim:seed=2", "--out", str(out)]
    args += ["--perception-model", "ideal"]
    args.append("--record")
    assert main(args) == 0
    return out


def _lines(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_the_report_names_the_simulated_vlm_and_every_decision_got_an_answer(vlm_run, capsys):
    m = json.loads((vlm_run / "metrics.json").read_text())
    assert m["run"]["vlm"].startswith("SIMULATED VLM (gate accuracy 0.70")
    assert m["run"]["vlm_params"]["seed"] == 2 and m["run"]["gate_threshold"] == 0.5
    d = m["vlm_decisions"]
    assert d["asked_judge"] == d["decisions"] > 0 and d["answered_share"] == 1.0
    assert d["status"] == {"ok": d["decisions"]}
    assert d["sim_vlm"]["counts"]["select:grounded"] == d["decisions"]


def test_decision_and_detection_logs_carry_gate_judged_frontier_and_truth(vlm_run):
    decisions = _lines(vlm_run / "decisions.jsonl")
    assert decisions
    for rec in decisions:
        assert 0.0 <= rec["gate"] <= 1.0 and rec["gate_threshold"] == 0.5
        assert rec["judged"] in rec["marked"] and len(rec["truth"]["d_goal"]) == len(rec["frontiers"])
        assert rec["gate_open"] == (rec["gate"] >= 0.5)
        assert rec["scoring"] == ("vlm" if rec["gate_open"] else "vlm_judged_vetoed")  # sim_goat's veto
        assert sum(f["p_vlm"] for f in rec["frontiers"]) == pytest.approx(1.0)
        # the value map's statistics and path lengths, enough to recompute the UCB term offline
        fr = rec["frontiers"]
        assert all(0.0 <= f["mu"] <= 1.0 and f["var"] > 0.0 and f["path_m"] >= 0.0 for f in fr)
        u = ucb([f["mu"] for f in fr], [f["var"] for f in fr], BETA)
        np.testing.assert_allclose([f["ucb_norm"] for f in fr], minmax(u), atol=1e-9)
        judged = rec["frontiers"][rec["judged"]]
        if not rec["gate_open"]:  # the frontier in view keeps only its UCB share; the others their blend
            assert judged["s"] == pytest.approx(0.5 * judged["ucb_norm"])
    assert {rec["gate_open"] for rec in decisions} == {True, False}  # both branches were exercised
    dets = _lines(vlm_run / "detections.jsonl")
    assert dets and all(d["confidence"] == 0.9 for d in dets)
    assert any(d["xy"] is not None and d["truth"]["d_goal_m"] == 0.0 for d in dets)


def test_replay_with_the_recorded_answers_is_identical(vlm_run):
    events = _lines(vlm_run / "recording" / "events.jsonl")
    answers = [a for e in events for rec in e.get("judge", []) for a in rec]
    frontier_answers = [a for a in answers if a["n_frontiers"] > 0]  # the rest: stop confirmations
    assert len(frontier_answers) == len(_lines(vlm_run / "decisions.jsonl"))
    asked = [c for c in _lines(vlm_run / "confirms.jsonl") if c["outcome"] != "skipped"]
    assert len(answers) - len(frontier_answers) == len(asked)
    report = replay(vlm_run / "recording")
    assert report.identical, report.mismatches


def test_replay_catches_a_changed_or_missing_judge_answer(vlm_run, tmp_path):
    for how in ("changed", "missing"):
        rec = tmp_path / how
        shutil.copytree(vlm_run / "recording", rec)
        lines = (rec / "events.jsonl").read_text().splitlines()
        k = next(i for i, line in enumerate(lines) if '"judge"' in line)
        ev = json.loads(lines[k])
        if how == "changed":
            ans = ev["judge"][0][0]["answer"]
            ans["p_vlm"] = list(reversed(ans["p_vlm"]))
            ans["gate"] = 1.0 - ans["gate"]
        else:
            del ev["judge"]
        lines[k] = json.dumps(ev)
        (rec / "events.jsonl").write_text("\n".join(lines) + "\n")
        assert "content differs from the manifest's digest" in replay(rec).problem
        reseal(rec)  # as a recorder running other code would have written it: the judge must catch it
        report = replay(rec, max_report=1)
        assert not report.identical and report.problem is None
        if how == "missing":
            assert f"events.jsonl:{k + 1}: agent 0 decision 1 asked the judge" in report.mismatches[0]
        else:
            assert any(f"events.jsonl:{k + 1}" in m for m in report.mismatches)


def test_bad_vlm_flag_is_one_line(tmp_path, capsys):
    assert main(["run", "--limit", "1", "--vlm", "sim:gate_accuracy=2", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["sim_harness: --vlm sim: gate_accuracy must be in [0.5, 0.999], got 2.0"]


def test_calibration_reads_the_run_and_its_recording(vlm_run, tmp_path, capsys):
    assert calibrate(["--runs", str(vlm_run), "--out", str(tmp_path / "cal")]) == 0
    out = capsys.readouterr().out
    assert "recommended gate threshold" in out and "nothing to tune" in out
    assert edge_main(["config", "check", str(tmp_path / "cal" / "gate.yaml")]) == 0
    # The recording has no simulator truth: unconfirmed goals need the operator's positions.
    assert calibrate(["--runs", str(vlm_run / "recording"), "--out", str(tmp_path / "rec")]) == 2
    assert "missing ground truth for goal" in capsys.readouterr().err
    ep = load_episodes(BUNDLED_EPISODES)[0]
    goals = {s.category: list(hab_to_map_xy(*s.instances[0].position[::2])) for s in ep.subtasks}
    (tmp_path / "goals.yaml").write_text(json.dumps({"goals": goals}))
    rec = vlm_run / "recording"
    args = ["--runs", str(rec), "--out", str(tmp_path / "rec"), "--goals", str(tmp_path / "goals.yaml")]
    assert calibrate(args) == 0
    report = json.loads((tmp_path / "rec" / "gate_report.json").read_text())
    n_logged = len(_lines(vlm_run / "decisions.jsonl"))
    assert report["gate"]["n"] == n_logged and report["runs"][0]["reader"] == "Recording"
    assert report["runs"][0]["detections"] == len(_lines(vlm_run / "detections.jsonl"))


def test_team_takes_one_judge_per_agent():
    from edge.config.loader import load_profile
    from sim_harness.team import Team

    with pytest.raises(ValueError, match="1 judges for 2 agents"):
        Team(load_profile("sim_goat"), 2, judges=[None])


def test_stop_confirmations_are_logged_with_truth_and_replay_identically(tmp_path):
    overlay = tmp_path / "confirm.yaml"
    overlay.write_text("extends: sim_goat\nvlm:\n  confirm_stops: true\n")
    out = tmp_path / "run"
    args = ["run", "--limit", "1", "--max-steps", "80", "--vlm", "sim:seed=2,gate_accuracy=0.999"]
    args += ["--perception-model", "ideal", "--profile", str(overlay), "--record", "--out", str(out)]
    assert main(args) == 0
    confirms = _lines(out / "confirms.jsonl")
    assert confirms  # the ideal detector reaches goals: every STOP was asked about first
    m = json.loads((out / "metrics.json").read_text())
    c = m["vlm_decisions"]["confirm"]
    asked = [r for r in confirms if r["outcome"] != "skipped"]
    assert c["asked"] == len(asked) == c["confirmed"] + c["refused"] + c["unanswered"] > 0
    assert c["skipped_few_steps_left"] == len(confirms) - len(asked)
    v = load_profile("sim_goat").vlm  # its threshold weighs P(Yes) with the detector's prior
    for rec in asked:
        assert rec["threshold"] == v.confirm_threshold
        assert rec["posterior"] == pytest.approx(
            posterior(rec["p_yes"], tuple(rec["evidence"]), v.confirm_prior)
        )
        assert rec["outcome"] == ("confirmed" if rec["posterior"] >= v.confirm_threshold else "refused")
        assert rec["truth"]["d_goal_m"] is not None
        # on a goal, the judge's own truth is logged: whether it was in plain sight (builtin backend)
        assert ("in_sight" in rec["truth"]) == (rec["truth"]["d_goal_m"] <= 0.5)
    assert any("in_sight" in r["truth"] for r in asked)
    for rec in confirms:
        if rec["outcome"] == "skipped":  # under 0.3 of the 80-step budget left: no question asked
            assert rec["steps_left"] < 0.3 * 80 and "p_yes" not in rec
    # A 0.999-accurate judge confirms the stops on the goal and refuses the others.
    assert c["right_share"] == 1.0
    assert m["vlm_decisions"]["sim_vlm"]["confirm_right_share"] == 1.0
    # Every STOP was confirmed first or came too late in the budget to ask (none went unanswered
    # at latency 0).
    rows = list(csv.DictReader((out / "subtasks.csv").open()))
    stopped = sum(r["stopped"] == "True" for r in rows)
    assert c["unanswered"] == 0 and c["confirmed"] + c["skipped_few_steps_left"] == stopped > 0
    events = _lines(out / "recording" / "events.jsonl")
    answers = [a for e in events for rec in e.get("judge", []) for a in rec]
    assert sum(a["n_frontiers"] == 0 for a in answers) == len(asked)  # confirmations are recorded
    report = replay(out / "recording")
    assert report.identical, report.mismatches


def test_the_confirmation_summary_counts_a_first_no_asked_again_as_a_no(tmp_path):
    from edge.config.loader import load_profile
    from sim_harness.decision_log import RunLog

    log = RunLog(tmp_path, load_profile("sim_goat"))
    on, off = {"d_goal_m": 0.2, "in_sight": True}, {"d_goal_m": 3.0}
    behind = {"d_goal_m": 0.2, "in_sight": False}  # on the goal, behind a wall: No is right
    for outcome, truth in [
        ("asked_again", on),
        ("confirmed", on),
        ("asked_again", off),
        ("refused", off),
        ("refused", behind),
        ("confirmed", off),
    ]:
        log._count_confirm({"outcome": outcome, "truth": truth})
    c = log.summary()["confirm"]
    assert (c["asked"], c["confirmed"], c["refused"], c["asked_again"]) == (6, 2, 2, 2)
    assert c["refused_on_goal"] == 0 and c["confirmed_off_goal"] == 1
    assert c["right_share"] == pytest.approx(4 / 6)  # wrong: the first No on the goal, the Yes off it
    log.close()
    (tmp_path / "q").mkdir()
    quiet = RunLog(tmp_path / "q", load_profile("sim_goat"))
    quiet._count_confirm({"outcome": "confirmed", "truth": on})
    assert "asked_again" not in quiet.summary()["confirm"]  # the experiment off: metrics.json as before
    quiet.close()


def test_both_replay_judges_give_no_answer_to_a_question_the_recording_answered_differently():
    """Once a replay diverges, a recorded confirmation (no frontiers) can meet a frontier decision
    under the same id: neither replay judge hands it over (it could not fit), the harness's names it."""
    from edge.decision.frontiers import Frontier
    from edge.decision.goals import Goal
    from edge.decision.judge import JudgeAnswer, JudgeRequest, answer_to_json
    from edge.geometry.transforms import Pose2D
    from edge.runtime.interfaces import VLMAnswerRecord
    from edge.runtime.judges import ReplayJudge as RuntimeReplay
    from sim_harness.judge_record import ReplayJudge as HarnessReplay

    confirm = JudgeAnswer(5, (), 0.9)
    fr = tuple(Frontier((i, i), 10, 0.5, 0.5, 3.0) for i in range(3))
    req = JudgeRequest(5, 0, 1, Goal("object", "bed"), Pose2D(0, 0, 0), fr, ((0, 0),) * 3, None)
    harness = HarnessReplay(0)
    harness.expect(
        [
            {
                "decision": 5,
                "n_frontiers": 0,
                "status": "ok",
                "detail": None,
                "answer": answer_to_json(confirm),
            }
        ],
        "step 7",
    )
    assert harness.judge(req) is None and harness.last_status == "replay_mismatch"
    assert harness.drain() == ["step 7: agent 0 decision 5 judged 3 frontiers, the recording 0"]
    runtime = RuntimeReplay([VLMAnswerRecord(5, 0.0, confirm, "ok", None)])
    assert runtime.judge(req) is None and runtime.last_status == "replay_mismatch"
    # The same record answers the question it was recorded for.
    assert runtime.judge(dataclasses.replace(req, frontiers=(), purpose="confirm")) == confirm
