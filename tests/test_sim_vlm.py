"""The SIMULATED VLM: its quality model by hand and by sampling, and the real client against it
over real HTTP (answers, logprobs as vLLM sends them, grounding, latency, faults)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import requests
from helpers import make_cfg

from edge.decision.frontiers import Frontier
from edge.decision.goals import Goal
from edge.decision.judge import JudgeRequest
from edge.geometry.grid import GridSpec
from edge.geometry.transforms import CameraMount, Pose2D
from edge.mapping.frame import intrinsics_from_config
from edge.vlm import prompts
from edge.vlm.judge import VLMJudge
from edge.vlm.markers import facing
from sim_harness.sim_vlm import (
    SimVLM,
    SimVLMParams,
    SubtaskTruth,
    choice_beliefs,
    confirm_probability,
    fit_temperature,
    gate_probability,
    open_vlm,
    place_noise,
    target_top1,
    utilities,
)


def test_params_parse_presets_and_errors():
    p = SimVLMParams.parse("")
    assert (p.gate_accuracy, p.choice_top1, p.latency, p.timeout_rate) == (0.7, 0.5, "0", 0.0)
    p = SimVLMParams.parse("quality=strong,gate_bias=0.5,latency=paper,seed=3")
    assert (p.gate_accuracy, p.choice_top1, p.gate_bias, p.latency, p.seed) == (0.85, 0.75, 0.5, "paper", 3)
    assert SimVLMParams.parse("gate_accuracy=0.9,quality=chance").gate_accuracy == 0.9  # explicit wins
    with pytest.raises(ValueError, match="unknown parameter 'gate_acc'"):
        SimVLMParams.parse("gate_acc=0.8")
    with pytest.raises(ValueError, match=r"gate_accuracy must be in \[0.5, 0.999\], got 1.5"):
        SimVLMParams.parse("gate_accuracy=1.5")
    with pytest.raises(ValueError, match="latency must be 'paper' or seconds"):
        SimVLMParams.parse("latency=fast")
    with pytest.raises(ValueError, match="expected key=value"):
        SimVLMParams.parse("gate_accuracy")
    with pytest.raises(ValueError, match="expected 'sim"):
        open_vlm("simulated")
    assert "SIMULATED VLM (gate accuracy 0.70" in SimVLMParams().summary()


def test_gate_accuracy_and_calibration_by_sampling():
    rng = np.random.default_rng(0)
    truth = rng.random(6000) < 0.5
    p = SimVLMParams()
    pr = np.array([gate_probability(bool(t), p, rng) for t in truth])
    assert np.mean((pr >= 0.5) == truth) == pytest.approx(0.70, abs=0.02)
    # Calibrated at 50 % prevalence: among answers near q the goal lay that way about q of the time.
    for lo, hi in ((0.2, 0.4), (0.6, 0.8)):
        sel = (pr >= lo) & (pr < hi)
        assert truth[sel].mean() == pytest.approx(pr[sel].mean(), abs=0.05)
    # Over-confident: the same ranking, more extreme probabilities than the frequencies warrant.
    over = np.array([gate_probability(bool(t), SimVLMParams(gate_calibration=3.0), rng) for t in truth])
    sel = (over >= 0.8) & (over < 0.95)
    assert truth[sel].mean() < over[sel].mean() - 0.1
    # A bias shifts the operating point: more Yes, still the same separation.
    biased = np.array([gate_probability(bool(t), SimVLMParams(gate_bias=1.5), rng) for t in truth])
    assert np.mean(biased >= 0.5) > np.mean(pr >= 0.5) + 0.15


def test_choice_names_the_geodesic_best_at_the_stated_rate():
    assert target_top1(0.5, 4) == pytest.approx(0.5)
    assert target_top1(0.5, 2) == pytest.approx(2 / 3)
    assert target_top1(0.25, 3) == pytest.approx(1 / 3)
    u = utilities([4.0, 2.0, math.inf, 3.0])
    # inf counts as one spread (2 m) beyond the worst reachable (4 m): 6 m; u = -(d - 2) / 4.
    assert u.tolist() == pytest.approx([-0.5, 0.0, -1.0, -0.25])
    t = fit_temperature(u, 1, 0.5)
    e = np.exp(u / t)
    assert e[1] / e.sum() == pytest.approx(0.5, abs=1e-6)
    rng = np.random.default_rng(1)
    for top1 in (0.25, 0.5, 0.8):
        p = SimVLMParams(choice_top1=top1)
        hits = 0
        for _ in range(3000):
            d = list(rng.uniform(1.0, 12.0, 4))
            hits += int(np.argmax(choice_beliefs(d, p, rng)) == int(np.argmin(d)))
        assert hits / 3000 == pytest.approx(top1, abs=0.03)
    # The wrong picks still favour nearer-to-goal frontiers: second best beats the worst.
    picks = [int(np.argmax(choice_beliefs([1.0, 2.0, 6.0, 9.0], SimVLMParams(), rng))) for _ in range(3000)]
    assert picks.count(1) > picks.count(3) * 1.5


def test_facing_picks_the_marker_nearest_the_heading():
    pose = Pose2D(0.0, 0.0, math.pi / 2)
    assert facing(pose, [(1.0, 0.0), (0.2, 3.0), (-2.0, 1.0)]) == 1
    assert facing(Pose2D(0, 0, math.pi), [(1.0, 0.1), (-1.0, -0.5)]) == 1
    assert facing(pose, []) is None


def _request(cfg, xy, pose=None, decision_id=1, goal_index=0):
    pose = pose or Pose2D(0.0, 0.0, 0.0)
    grid = GridSpec.from_config(cfg.map)
    occ = np.full(grid.shape, -1, np.int8)
    cells = [tuple(int(v) for v in grid.world_to_cell(x, y)) for x, y in xy]
    frontiers = tuple(Frontier(c, 20, 0.5, 0.5, 30.0) for c in cells)
    return JudgeRequest(
        decision_id=decision_id,
        agent=0,
        step=10,
        goal=Goal("object", "stove"),
        pose=pose,
        frontiers=frontiers,
        frontier_xy=tuple(xy),
        rgb=np.full((cfg.camera.height, cfg.camera.width, 3), 100, np.uint8),
        goal_index=goal_index,
        steps_left=100,
        occupancy=occ,
        grid=grid,
        camera=(intrinsics_from_config(cfg), CameraMount.from_config(cfg.camera)),
    )


def _cfg(url, **extra):
    base = {
        "vlm.enabled": True,
        "vlm.base_url": url,
        "vlm.decision_budget_s": 3.0,
        "vlm.timeout_s": 2.0,
        "vlm.max_retries": 0,
        "vlm.breaker_backoff_s": 60.0,
    }
    base.update(extra)
    return make_cfg("sim_goat", **base)


# Frontiers ahead (+x), left (+y) and behind; the goal sits at (5, 0): "ahead" leads towards it.
XY = [(2.0, 0.0), (0.0, 2.0), (-2.0, 0.0)]


def _truth(position=0):
    return SubtaskTruth(position, "stove", lambda x, y: math.hypot(x - 5.0, y), lambda x, y: "kitchen")


def test_the_real_client_gets_grounded_answers_over_http():
    with SimVLM(SimVLMParams(gate_accuracy=0.999, choice_top1=1.0)) as vlm:
        vlm.begin_subtask(_truth())
        cfg = vlm.configure(_cfg("unused"))
        judge = VLMJudge(cfg)
        ans = judge.judge(_request(cfg, XY))
        assert judge.last_status == "ok" and judge.last_detail["sources"]["select"] == "logprobs"
        assert ans.gate > 0.9  # facing +x, the frontier ahead leads towards the goal
        assert int(np.argmax(ans.p_vlm)) == 0 and sum(ans.p_vlm) == pytest.approx(1.0)
        assert "kitchen" in judge.last_detail["caption"]
        behind = judge.judge(_request(cfg, XY, pose=Pose2D(0.0, 0.0, math.pi), decision_id=2))
        assert behind.gate < 0.1  # facing -x, the frontier behind leads away
        judge.close()
        s = vlm.stats()
        assert s["counts"]["gate:grounded"] == 2 and s["gate_right_share"] == 1.0


def test_answers_look_like_vllm_and_are_deterministic():
    with SimVLM() as vlm:
        vlm.begin_subtask(_truth())
        cfg = vlm.configure(_cfg("unused"))
        from edge.vlm.judge import VLMJudge as J

        body = J(cfg).prepare(_request(cfg, XY)).bodies["select"]
        url = vlm.url + "/v1/chat/completions"
        a = requests.post(url, json=body, timeout=5).json()
        b = requests.post(url, json=body, timeout=5).json()
        assert a == b  # seeded by the prompt, not by arrival order
        choice = a["choices"][0]
        first = choice["logprobs"]["content"][0]
        top = first["top_logprobs"]
        assert len(top) == body["top_logprobs"] == 5
        assert choice["message"]["content"] == first["token"] == top[0]["token"]
        assert [t["logprob"] for t in top] == sorted((t["logprob"] for t in top), reverse=True)
        letters = {t["token"] for t in top} & set("ABC")
        assert letters == {"A", "B", "C"} and all(t["bytes"] == list(t["token"].encode()) for t in top)
        assert sum(math.exp(t["logprob"]) for t in top if t["token"] in letters) == pytest.approx(0.97)
        no_lp = requests.post(url, json={**body, "logprobs": False}, timeout=5).json()
        assert no_lp["choices"][0]["logprobs"] is None
        other = SimVLM(SimVLMParams(seed=1)).start()
        other.begin_subtask(_truth())
        c = requests.post(other.url + "/v1/chat/completions", json=body, timeout=5).json()
        other.close()
        assert c != a
        bad = requests.post(url, json={"messages": [{"content": "hi"}, {"content": "x"}]}, timeout=5)
        assert bad.status_code == 400 and bad.json()["message"].startswith("unknown system prompt")
        assert requests.get(vlm.url + "/v1/models", timeout=5).json()["data"][0]["id"] == "simulated-vlm"


def test_a_request_from_another_subtask_is_answered_ungrounded():
    with SimVLM() as vlm:
        vlm.begin_subtask(_truth(position=1))
        cfg = vlm.configure(_cfg("unused"))
        judge = VLMJudge(cfg)
        assert judge.judge(_request(cfg, XY, goal_index=0)) is not None
        judge.close()
        assert vlm.stats()["counts"]["select:ungrounded"] == 1


def test_latency_timeouts_and_errors_reach_the_client_as_late_and_failed():
    with SimVLM(SimVLMParams(latency="0.5")) as vlm:
        vlm.begin_subtask(_truth())
        cfg = vlm.configure(_cfg("unused", **{"vlm.decision_budget_s": 0.15}))
        judge = VLMJudge(cfg)
        assert judge.judge(_request(cfg, XY)) is None and judge.last_status == "late"
        judge.close()
    with SimVLM(SimVLMParams(timeout_rate=1.0)) as vlm:
        cfg = vlm.configure(_cfg("unused", **{"vlm.decision_budget_s": 0.3}))
        judge = VLMJudge(cfg)
        assert judge.judge(_request(cfg, XY)) is None and judge.last_status == "late"
        judge.close()
        assert vlm.stats()["counts"]["select:held"] >= 1
    with SimVLM(SimVLMParams(error_rate=1.0)) as vlm:
        cfg = vlm.configure(_cfg("unused", **{"vlm.stages": "select"}))
        judge = VLMJudge(cfg)
        for k in range(3):
            assert judge.judge(_request(cfg, XY, decision_id=k + 1)) is None
        assert judge.last_status == "failed:http_500" and judge.breaker.state == "open"
        judge.close()


def test_header_carries_pose_and_markers_the_server_reads():
    h = prompts.header(Goal("object", "bed"), 2, 9, Pose2D(1.234, -0.5, 3.5), [("A", (1.0, 2.0))])
    assert "[Robot] x=1.23 m, y=-0.50 m, heading -159.5 deg" in h
    assert "A at (1.00, 2.00)" in h and prompts.SUBTASK_RE.search(h).group(1) == "3"
    w_pose, w_xy = prompts.as_written(Pose2D(1.234, -0.5, 3.5), [(1.004, 2.0)])
    assert (w_pose.x, w_pose.y, round(math.degrees(w_pose.yaw), 1), w_xy) == (
        1.23,
        -0.5,
        -159.5,
        [(1.0, 2.0)],
    )


def test_a_stage_cut_by_the_deadline_is_late_and_never_opens_the_breaker():
    # Half the paper's latencies: the caption (~0.47 s) always outlives a 0.3 s budget, the
    # selection (~0.12 s) never does. Late captions must not count as server failures.
    with SimVLM(SimVLMParams(latency="paper", latency_scale=0.5)) as vlm:
        vlm.begin_subtask(_truth())
        cfg = vlm.configure(_cfg("unused", **{"vlm.decision_budget_s": 0.3, "vlm.breaker_failures": 2}))
        judge = VLMJudge(cfg)
        statuses = []
        for k in range(4):
            judge.judge(_request(cfg, XY, decision_id=k + 1))
            statuses.append(judge.last_status)
            assert "caption" in judge.last_detail["late"]
        # Before the fix two late captions opened the breaker and the last decisions were skipped.
        assert judge.breaker.state == "closed" and "breaker_open" not in statuses
        assert statuses.count("ok") >= 2  # the selection fits the budget (a busy machine may delay one)
        judge.close()


# --- the stop confirmation (vlm.confirm_stops) -------------------------------------------------


def test_confirm_accuracy_and_persistence_by_sampling():
    rng = np.random.default_rng(4)
    truth = rng.random(6000) < 0.5
    for rho in (0.0, 0.5, 1.0):
        p = SimVLMParams(confirm_persistence=rho)
        places = rng.standard_normal(truth.size)
        first = np.array(
            [confirm_probability(bool(t), p, e, rng) for t, e in zip(truth, places, strict=True)]
        )
        again = np.array(
            [confirm_probability(bool(t), p, e, rng) for t, e in zip(truth, places, strict=True)]
        )
        # Every ask alone is right the gate's 70 % of the time, whatever the persistence...
        assert np.mean((first >= 0.5) == truth) == pytest.approx(0.70, abs=0.02)
        # ...and a second ask at the same place repeats the first one's mistake more often the more
        # of the noise belongs to the place: independent 0.3 * 0.3 = 0.09; all of it: 0.3.
        both_wrong = np.mean(((first >= 0.5) != truth) & ((again >= 0.5) != truth))
        expected = {0.0: 0.09, 1.0: 0.30}.get(rho)
        if expected is not None:
            assert both_wrong == pytest.approx(expected, abs=0.02)
        else:
            assert 0.12 < both_wrong < 0.25
    assert SimVLMParams(gate_accuracy=0.85).confirm_acc == 0.85  # follows the gate unless set
    assert SimVLMParams(confirm_accuracy=0.6).confirm_acc == 0.6
    # One place draw per 1 m cell and subtask, the same on every call.
    assert place_noise(0, "s/e/1", 2.1, 3.9) == place_noise(0, "s/e/1", 2.9, 3.1)
    assert place_noise(0, "s/e/1", 2.1, 3.9) != place_noise(0, "s/e/2", 2.1, 3.9)
    with pytest.raises(ValueError, match=r"confirm_persistence must be in \[0.0, 1.0\], got 2.0"):
        SimVLMParams.parse("confirm_persistence=2")
    with pytest.raises(ValueError, match=r"confirm_accuracy must be in \[0.5, 0.999\], got 0.2"):
        SimVLMParams.parse("confirm_accuracy=0.2")
    assert "stop confirmation accuracy 0.70, persistence 0.5" in SimVLMParams().summary()


def _confirm_request(cfg, xy, decision_id=1, goal_index=0):
    return JudgeRequest(
        decision_id=decision_id,
        agent=0,
        step=10,
        goal=Goal("object", "stove"),
        pose=Pose2D(4.0, 0.0, 0.0),
        frontiers=(),
        frontier_xy=(xy,),
        rgb=np.full((cfg.camera.height, cfg.camera.width, 3), 100, np.uint8),
        goal_index=goal_index,
        steps_left=100,
        camera=(intrinsics_from_config(cfg), CameraMount.from_config(cfg.camera)),
        purpose="confirm",
    )


def _confirm_truth():
    # The stove's footprint is the point (5, 0): within 0.5 m of it is on the goal.
    return SubtaskTruth(
        0, "stove", lambda x, y: math.hypot(x - 5.0, y), None, lambda x, y: math.hypot(x - 5.0, y), "k"
    )


def test_confirm_is_one_yes_no_call_on_the_real_client():
    with SimVLM(SimVLMParams(gate_accuracy=0.999)) as vlm:
        vlm.begin_subtask(_confirm_truth())
        cfg = vlm.configure(_cfg("unused"))
        judge = VLMJudge(cfg)
        body = judge.prepare_confirm(_confirm_request(cfg, (5.2, 0.1)))
        assert body["messages"][0]["content"] == prompts.CONFIRM_SYSTEM
        assert "A at (5.20, 0.10)" in body["messages"][1]["content"][0]["text"]
        on = judge.judge(_confirm_request(cfg, (5.2, 0.1)))
        assert judge.last_status == "ok" and on.p_vlm == () and on.gate > 0.9 and on.judged is None
        off = judge.judge(_confirm_request(cfg, (2.0, 1.5), decision_id=2))  # a look-alike 3 m away
        assert off.gate < 0.1
        judge.close()
        s = vlm.stats()
        assert s["counts"]["confirm:truth_True"] == s["counts"]["confirm:truth_False"] == 1
        assert s["confirm_right_share"] == 1.0 and "select:requests" not in s["counts"]
        # Without the place truth (a harness that gives none) the server cannot tell: 0.5.
        vlm.begin_subtask(_truth())
        judge = VLMJudge(cfg)
        assert judge.judge(_confirm_request(cfg, (5.2, 0.1), decision_id=3)).gate == pytest.approx(0.5)
        judge.close()


def test_a_confirm_at_a_goal_out_of_sight_is_a_no():
    # A candidate on the goal seen from behind a wall: the image shows the wall, so the truth is No.
    seen = []

    def in_sight(pose, x, y):
        seen.append((pose.x, pose.y, x, y))
        return False

    truth = dataclasses.replace(_confirm_truth(), in_sight=in_sight)
    with SimVLM(SimVLMParams(gate_accuracy=0.999)) as vlm:
        vlm.begin_subtask(truth)
        cfg = vlm.configure(_cfg("unused"))
        judge = VLMJudge(cfg)
        assert judge.judge(_confirm_request(cfg, (5.2, 0.1))).gate < 0.1
        judge.close()
        s = vlm.stats()["counts"]
    assert seen == [(4.0, 0.0, 5.2, 0.1)]  # the prompt's pose and marker, as the header wrote them
    assert s["confirm:truth_False"] == s["confirm:out_of_sight_True"] == 1


def test_a_late_or_failed_confirm_is_no_answer():
    # The paper's gate latency (~0.14 s) does not fit a 0.1 s budget: late, never applied later.
    with SimVLM(SimVLMParams(latency="paper")) as vlm:
        vlm.begin_subtask(_confirm_truth())
        cfg = vlm.configure(_cfg("unused", **{"vlm.decision_budget_s": 0.1, "vlm.late_answers": "apply"}))
        judge = VLMJudge(cfg)
        assert judge.judge(_confirm_request(cfg, (5.2, 0.1))) is None and judge.last_status == "late"
        assert judge.late_answer(10.0) is None
        assert judge.last_detail["latency_s"]["confirm"] > 0.1
        judge.close()
    with SimVLM(SimVLMParams(error_rate=1.0)) as vlm:
        cfg = vlm.configure(_cfg("unused"))
        judge = VLMJudge(cfg)
        assert judge.judge(_confirm_request(cfg, (5.2, 0.1))) is None
        assert judge.last_status == "failed:http_500"
        judge.close()
    cfg = _cfg("http://127.0.0.1:9")
    judge = VLMJudge(cfg)
    with pytest.raises(ValueError, match=r"needs the candidate's position in frontier_xy\[0\]"):
        judge._confirm(dataclasses.replace(_confirm_request(cfg, (1.0, 1.0)), frontier_xy=()))
    judge.close()
