"""Late judge answers (``vlm.late_answers: apply``): carried over to the frontiers of the step they
arrive at, subject to the hysteresis, dropped (and counted) when their frontiers are gone; the
decision never waits for them; runs with them replay identically."""

from __future__ import annotations

import dataclasses
import json
import threading
from pathlib import Path

import numpy as np
import pytest
from helpers import closed_loop, make_cfg

from edge.config.loader import ConfigError
from edge.decision.agent import Agent
from edge.decision.goals import Goal
from edge.decision.judge import JudgeAnswer, LateAnswer
from edge.decision.late import carry_over
from edge.demo.flat_demo import flat_scene
from edge.geometry.transforms import Pose2D
from edge.vlm.judge import VLMJudge
from sim_harness.cli import main as harness
from sim_harness.recording import replay

START = Pose2D(-3.0, -0.5, 0.0)


def test_carry_over_realigns_the_answer_with_the_current_frontiers():
    judged = np.array([[100, 100], [100, 140], [150, 100]], float)
    answer = JudgeAnswer(4, (0.6, 0.3, 0.0), 0.8)  # the third frontier was not marked
    current = np.array([[151, 99], [103, 141], [98, 102], [40, 40]], float)
    carried, matched = carry_over(answer, judged, current, radius=5)
    assert carried.p_vlm == (0.0, 0.3, 0.6, 0.0) and carried.gate == 0.8 and carried.decision_id == 4
    assert matched == [2, 1]  # most probable first
    assert carried.judged is None  # the answer did not say which frontier its gate judged
    with_judged = JudgeAnswer(4, (0.6, 0.3, 0.0), 0.3, judged=1)
    assert carry_over(with_judged, judged, current, radius=5)[0].judged == 1  # (100, 140) -> (103, 141)
    first = JudgeAnswer(4, (0.6, 0.3, 0.0), 0.3, judged=0)
    assert carry_over(first, judged, current, radius=5)[0].judged == 2  # (100, 100) -> (98, 102)
    # One judged frontier (p > 0) without a current one within the radius: the answer is moot.
    assert carry_over(answer, judged, current[[0, 2, 3]], radius=5) is None
    assert carry_over(answer, judged, current, radius=2) is None  # (103, 141) is 3.2 cells away
    with pytest.raises(ValueError, match="late answer for 3 frontiers, the decision had 2"):
        carry_over(answer, judged[:2], current, radius=5)


class LateJudge:
    """Answers no decision in time; the answer (all probability on ``pick(request)``, gate 0.9)
    arrives at the next poll."""

    def __init__(self, pick, on_poll=None):
        self.pick, self.on_poll, self.requests, self.out = pick, on_poll, [], None
        self.last_status, self.last_detail = "idle", None

    def judge(self, request):
        self.requests.append(request)
        k = self.pick(request)
        p = tuple(1.0 if i == k else 0.0 for i in range(len(request.frontiers)))
        self.out = LateAnswer(request.decision_id, JudgeAnswer(request.decision_id, p, 0.9), "arrived")
        self.last_status, self.last_detail = "late", {"marked": [k]}
        return None

    def late_answer(self, now):
        out, self.out = self.out, None
        if out is not None and self.on_poll is not None:
            self.on_poll()
        return out


MU = (1.0, 0.6)  # the frozen frontiers' means (the rest 0, variances 0): UCB shares 1, 0.6, 0, ...


def _run(cfg, judge, box=None, steps=2):
    """``steps`` steps in the flat; the frontier set is frozen at the first step's anchors with the
    UCBs of ``MU`` (so the numbers are hand-set and the previous target stays)."""
    agent = Agent(cfg, judge=judge)
    if box is not None:
        box["agent"] = agent
    agent.start_goal(Goal("object", "unicorn"), 0.0)
    real, frozen = agent.exploration.find_frontiers, []

    def fixed(st, start, shared, rect, frame, trace):
        crop, found, kind = real(st, start, shared, rect, frame, trace)
        if not frozen:
            mus = list(MU) + [0.0] * len(found)
            frozen.extend(dataclasses.replace(f, mu=mus[i], var=0.0) for i, f in enumerate(found))
        return crop, list(frozen), kind

    agent.exploration.find_frontiers = fixed
    results, _ = closed_loop(agent, cfg, flat_scene(), START, 999, max_steps=steps)
    return agent, results


def _cfg(**extra):
    # The scores below are worked with the judge's raw softmax (the paper's blend); how a late answer
    # is carried over does not depend on the scale, which test_frontiers_scoring_allocation covers.
    return make_cfg("go1", **{"vlm.late_answers": "apply", "scoring.p_vlm_scale": "raw", **extra})


def test_a_late_answer_re_scores_and_re_allocates_at_the_next_step():
    agent, res = _run(_cfg(), LateJudge(lambda request: 1))
    ev0 = res[0].trace["eval"]
    assert ev0["scoring"] == "ucb_only:late" and ev0["choice"] == 0 and len(ev0["frontiers"]) >= 3
    late = res[1].trace["late_vlm"]
    assert late == {"decision": 1, "outcome": "applied"} and agent.late_counts == {"applied": 1}
    ev1 = res[1].trace["eval"]
    assert ev1["due"] == "late answer" and ev1["scoring"] == "vlm" and ev1["gate"] == 0.9
    assert ev1["late"]["matched"] == [1]
    s = [f["s"] for f in ev1["frontiers"]]
    # go1 w = 0.5: s = 0.5 p + 0.5 UCB share; the decision had no previous target, so the answer
    # re-allocates freely (what waiting would have chosen): frontier 1 (0.8) over the stand-in 0 (0.5).
    assert s[:3] == pytest.approx([0.5, 0.8, 0.0]) and ev1["late"]["prev"] is None
    assert ev1["choice"] == 1 and not ev1["held"] and ev1["reason"] == "no previous target"
    assert res[1].target == tuple(ev1["frontiers"][1]["anchor"]) != res[0].target
    assert agent.state.last_eval == 0  # a re-allocation: the evaluation schedule stays


def test_the_hysteresis_holds_the_target_the_late_decision_replaced():
    box = {}

    class InTimeThenLate(LateJudge):
        """Decision 1 in time (all on frontier 0); then a forced decision 2 whose answer is late."""

        def judge(self, request):
            self.requests.append(request)
            n = len(request.frontiers)
            if request.decision_id == 1:
                self.last_status = "ok"
                return JudgeAnswer(1, tuple([1.0] + [0.0] * (n - 1)), 0.9)
            p = [0.0, 0.6, 0.4] + [0.0] * (n - 3)
            self.out = LateAnswer(2, JudgeAnswer(2, tuple(p), 0.9), "arrived")
            self.last_status = "late"
            return None

        def late_answer(self, now):
            if len(self.requests) == 1 and box["agent"].state.force_eval is None:
                box["agent"].state.force_eval = "test: a second decision"
            return super().late_answer(now)

    agent, res = _run(_cfg(), InTimeThenLate(None), box, steps=3)
    assert res[0].trace["eval"]["choice"] == 0 and res[1].trace["eval"]["scoring"] == "ucb_only:late"
    assert agent.late_counts == {"applied": 1}
    ev2 = res[2].trace["eval"]
    assert ev2["late"]["prev"] == list(res[0].target)  # decision 2 replaced decision 1's target
    s = [f["s"] for f in ev2["frontiers"]]
    assert s[:3] == pytest.approx([0.5, 0.6, 0.2])  # 0.6 < 1.5 x 0.5: held
    assert ev2["held"] and ev2["choice"] == 0 and ev2["reason"] == "held: 0.6000 < 1.5 x 0.5000"
    assert res[2].target == res[0].target


def test_a_late_answer_whose_frontiers_are_gone_is_dropped_and_counted():
    box = {}

    def move_away():  # hand-built: the judged frontiers lie far from any current one
        p = box["agent"].late.pending
        box["agent"].late.pending = dataclasses.replace(p, anchors=p.anchors + 500)

    judge = LateJudge(lambda r: 1, move_away)
    agent, res = _run(_cfg(), judge, box)
    assert res[1].trace["late_vlm"] == {"decision": 1, "outcome": "dropped:frontiers_gone"}
    assert agent.late_counts == {"dropped:frontiers_gone": 1}
    assert "eval" not in res[1].trace and res[1].target == res[0].target


def test_with_late_answers_dropped_the_agent_waits_for_none():
    # vlm.late_answers: drop (the VLMJudge then hands none over; this judge does regardless)
    agent, res = _run(make_cfg("go1"), LateJudge(lambda r: 1))
    assert agent.late.pending is None and res[1].trace["late_vlm"]["outcome"] == "dropped:not_pending"
    assert "eval" not in res[1].trace and res[1].target == res[0].target


def test_bad_mode_is_a_config_error():
    with pytest.raises(ConfigError, match=r"vlm\.late_answers = 'maybe': expected one of 'drop', 'apply'"):
        make_cfg("go1", **{"vlm.late_answers": "maybe"})


# --- the judge: never waits past the budget ----------------------------------------------------


def _completion(stage, latency, letters=("A", "B", "C")):
    if stage == "select":
        alts = [{"token": c, "logprob": lp} for c, lp in zip(letters, (-0.2, -1.0, -3.0), strict=False)]
    elif stage in ("gate", "frontier"):
        alts = [{"token": "Yes", "logprob": -0.1}, {"token": "No", "logprob": -2.4}]
    else:
        alts = [{"token": "A", "logprob": -0.1}]
    content = [{"token": alts[0]["token"], "logprob": alts[0]["logprob"], "top_logprobs": alts}]
    doc = {
        "choices": [{"message": {"content": alts[0]["token"]}, "logprobs": {"content": content}}],
    }
    if latency is not None:
        doc["simulated_latency_s"] = latency
    return doc


class StageTransport:
    """A transport stub: each stage answers with its latency; ``hold`` stages block on an event."""

    def __init__(self, latency, hold=()):
        self.latency, self.hold = latency, set(hold)
        self.release = threading.Event()
        self.calls: list[str] = []

    def post(self, body, read_timeout):
        from sim_harness.sim_vlm import read_prompt

        stage = read_prompt(body).stage
        self.calls.append(stage)
        if stage in self.hold:
            assert self.release.wait(10)
        return _completion(stage, self.latency.get(stage))


def _request(cfg, stamp):
    from test_vlm import _request as base

    return dataclasses.replace(base(cfg), stamp=stamp)


def _judge_cfg(**extra):
    base = {"vlm.enabled": True, "vlm.decision_budget_s": 0.35, "vlm.late_answers": "apply"}
    return make_cfg("sim_goat", **{**base, **extra})


def test_simulated_clock_the_decision_returns_at_the_budget_and_the_answer_arrives_later():
    cfg = _judge_cfg(**{"vlm.latency_clock": "simulated"})
    lat = {"caption": 0.9, "gate": 0.14, "frontier": 0.2, "select": 0.5}
    judge = VLMJudge(cfg, transport=StageTransport(lat))
    assert judge.judge(_request(cfg, 10.0)) is None and judge.last_status == "late"
    d = judge.last_detail
    assert (
        d["wait_s"] == 0.35 and sorted(d["late"]) == ["caption", "select"] and d["latency_s"]["gate"] == 0.14
    )
    assert judge.late_answer(10.49) is None  # arrives at 10.0 + 0.5
    late = judge.late_answer(10.5)
    assert (
        late.status == "arrived"
        and late.decision_id == 1
        and late.answer.gate == pytest.approx(0.9, abs=0.01)
    )
    e = np.exp([-0.2, -1.0, -3.0])
    np.testing.assert_allclose(late.answer.p_vlm, e / e.sum())
    assert judge.late_answer(11.0) is None  # handed over once
    # Past the horizon (late_max_age_s 2.0): never arrives; the agent hears it expired.
    judge2 = VLMJudge(cfg, transport=StageTransport({**lat, "select": 2.5}))
    assert judge2.judge(_request(cfg, 0.0)) is None
    assert judge2.late_answer(1.99) is None and judge2.late_answer(2.0).status == "expired"
    # A newer decision supersedes a pending one.
    judge3 = VLMJudge(cfg, transport=StageTransport(lat))
    judge3.judge(_request(cfg, 0.0))
    judge3.judge(dataclasses.replace(_request(cfg, 0.5), decision_id=2))
    assert judge3.late_counts["superseded"] == 1 and judge3.late_answer(0.99) is None
    assert judge3.late_answer(1.0).decision_id == 2
    for j in (judge, judge2, judge3):
        j.close()


def test_simulated_clock_needs_the_simulated_vlm():
    cfg = _judge_cfg(**{"vlm.latency_clock": "simulated"})
    judge = VLMJudge(cfg, transport=StageTransport(dict.fromkeys(("caption", "gate", "frontier", "select"))))
    assert judge.judge(_request(cfg, 0.0)) is None and judge.last_status == "failed:no_simulated_latency"
    assert judge.breaker.state == "closed" and judge.telemetry.failures["no_simulated_latency"] == 4
    judge.close()


def test_wall_clock_the_decision_returns_while_the_select_call_is_still_out():
    cfg = _judge_cfg(**{"vlm.decision_budget_s": 0.05, "vlm.timeout_s": 10.0})
    transport = StageTransport({}, hold=("select",))
    judge = VLMJudge(cfg, transport=transport)
    assert judge.judge(_request(cfg, 0.0)) is None and judge.last_status == "late"
    select = judge._pending.result.inflight["select"]
    assert not select.done()  # the decision returned without it (held, or not even sent yet)
    assert judge.late_answer(0.5) is None  # still out: the poll does not wait either
    transport.release.set()
    for fut in judge._pending.result.inflight.values():
        fut.result(timeout=10)
    late = judge.late_answer(0.5)
    assert late is not None and late.status == "arrived" and late.answer.p_vlm[0] > late.answer.p_vlm[1]
    judge.close()


# --- parity ------------------------------------------------------------------------------------


def test_a_run_applying_late_answers_replays_identically(tmp_path):
    profile = tmp_path / "apply.yaml"
    profile.write_text("extends: sim_goat\nvlm:\n  decision_budget_s: 0.35\n  late_answers: apply\n")
    out = tmp_path / "run"
    args = ["run", "--limit", "1", "--max-steps", "12", "--profile", str(profile), "--record"]
    args += ["--vlm", "sim:latency=paper,latency_scale=2", "--perception-model", "ideal", "--out", str(out)]
    assert harness(args) == 0
    m = json.loads((out / "metrics.json").read_text())["vlm_decisions"]
    assert m["late_applied"] >= 1 and m["status"]["late"] >= m["late_applied"]
    events = [json.loads(line) for line in (out / "recording" / "events.jsonl").read_text().splitlines()]
    late = [r for e in events for rs in e.get("judge", []) for r in rs if r.get("late")]
    assert len(late) >= m["late_applied"] and all(r["status"] == "arrived" for r in late)
    report = replay(out / "recording")
    assert report.identical, report.mismatches


class SeededLateJudge:
    """Answers no decision in time; an arbitrary (seeded) answer arrives at the next poll."""

    name = "seeded_late"

    def __init__(self, seed: int):
        self.rng = np.random.default_rng(seed)
        self.out, self.last_status, self.last_detail = None, "idle", None

    def judge(self, request):
        p = self.rng.dirichlet(np.ones(len(request.frontiers)))
        a = JudgeAnswer(request.decision_id, tuple(float(v) for v in p), 0.8)
        self.out, self.last_status = LateAnswer(request.decision_id, a, "arrived", {"seeded": True}), "late"
        return None

    def late_answer(self, now):
        out, self.out = self.out, None
        return out


def test_the_runtime_records_late_answers_and_replays_identically(tmp_path):
    pytest.importorskip("rosbags", reason="the 'ros' extra (rosbags)")
    import asyncio

    from edge.config.loader import load_file
    from edge.runtime.clock import ManualClock
    from edge.runtime.pipeline import Runtime
    from edge.runtime.recording_mcap import McapRecorder, read_recording
    from edge.runtime.replay import replay as mcap_replay
    from sim_harness.backend import BuiltinBackend
    from sim_harness.episodes import load_episodes
    from sim_harness.paths import BUNDLED_EPISODES, BUNDLED_SCENES
    from sim_harness.runner import EpisodeSim, RunOptions
    from sim_harness.runtime_source import SimEpisodeIO

    cfg = load_file(Path(__file__).parent / "data" / "sim_replay.yaml")
    cfg = dataclasses.replace(cfg, vlm=dataclasses.replace(cfg.vlm, enabled=True, late_answers="apply"))
    episode = load_episodes(str(BUNDLED_EPISODES))[0]
    episode = dataclasses.replace(episode, subtasks=episode.subtasks[:2])
    sim = EpisodeSim(episode, BuiltinBackend(cfg, str(BUNDLED_SCENES)), cfg, RunOptions(max_steps=20))
    clock = ManualClock(sim.stamp)
    io = SimEpisodeIO(sim, clock)
    rec = McapRecorder(tmp_path / "late", cfg)
    rt = Runtime(
        cfg, io, io, io.perception, clock=clock, lockstep=True, events=[rec], judge=SeededLateJudge(3)
    )
    io.submit = rt.submit
    asyncio.run(rt.run())
    rec.close()
    recording = read_recording(tmp_path / "late")
    late = [v for v in recording.vlm if v.late]
    assert late and all(v.status == "arrived" and v.answer is not None for v in late)
    applied = [
        a for a in recording.actions if (a.trace or {}).get("late_vlm", {}).get("outcome") == "applied"
    ]
    assert applied
    report = mcap_replay(tmp_path / "late")
    assert report.identical, report.mismatches


def test_the_simulated_vlm_clock_is_checked_and_configures_the_judge():
    from sim_harness.sim_vlm import SimVLM, SimVLMParams

    with pytest.raises(ValueError, match="--vlm sim: clock must be sim or wall, got 'later'"):
        SimVLMParams.parse("clock=later")
    cfg = make_cfg("sim_goat")
    assert SimVLM(SimVLMParams.parse("latency=paper")).configure(cfg).vlm.latency_clock == "simulated"
    assert SimVLM(SimVLMParams.parse("clock=wall")).configure(cfg).vlm.latency_clock == "wall"
    assert "sim clock" in SimVLMParams().summary()


# --- the agent's bookkeeping (LateAnswers), without an agent -------------------------------------


class PollJudge:
    """Hands over ``self.out`` at the next poll (once)."""

    def __init__(self):
        self.out = None

    def judge(self, request):
        return None

    def late_answer(self, now):
        out, self.out = self.out, None
        return out


def test_late_answers_wait_arrive_and_are_taken_once():
    from edge.decision.late import LateAnswers

    judge = PollJudge()
    late = LateAnswers(judge, True, 5)
    anchors = np.array([[100, 100], [100, 140]], float)
    trace: dict = {}
    late.track("late", 7, anchors, "frontier", 0, (1, 2), trace)  # decision 7 went unanswered
    assert late.pending.decision_id == 7 and late.pending.prev == (1, 2) and trace == {}
    anchors[0, 0] = -1  # the pending decision keeps its own copy
    assert late.pending.anchors[0, 0] == 100
    late.poll(1.0, 0, trace)
    assert late.arrived is None and trace == {}  # nothing arrived
    judge.out = LateAnswer(7, JudgeAnswer(7, (0.0, 1.0), 0.9), "arrived")
    late.poll(2.0, 0, trace)
    arrived = late.take()
    assert arrived[0].decision_id == 7 and arrived[1].decision_id == 7 and late.pending is None
    assert late.take() is None  # once
    current = np.array([[101, 139], [60, 60]], float)
    carried = late.carry(arrived, current, "frontier", trace)
    assert carried[0].p_vlm == (1.0, 0.0) and carried[1] == [0]
    assert trace["late_vlm"] == {"decision": 7, "outcome": "applied"} and late.counts == {"applied": 1}
    assert late.carry(arrived, current, "revisit", trace) is None  # another kind of frontier
    assert trace["late_vlm"]["outcome"] == "dropped:frontiers_gone"


@pytest.mark.parametrize(
    ("pending", "answer", "goal_index", "outcome"),
    [
        (None, JudgeAnswer(7, (1.0,), 0.9), 0, "dropped:not_pending"),
        (8, JudgeAnswer(7, (1.0,), 0.9), 0, "dropped:not_pending"),  # for an older decision
        (7, None, 0, "dropped:timeout"),  # it failed after all
        (7, JudgeAnswer(7, (1.0,), 0.9), 1, "dropped:goal_changed"),
    ],
)
def test_late_answers_that_are_dropped_on_arrival(pending, answer, goal_index, outcome):
    from edge.decision.late import LateAnswers

    judge = PollJudge()
    late = LateAnswers(judge, True, 5)
    if pending is not None:
        late.track("late", pending, np.zeros((1, 2)), "frontier", 0, None, {})
    judge.out = LateAnswer(7, answer, "timeout" if answer is None else "arrived")
    trace: dict = {}
    late.poll(2.0, goal_index, trace)
    assert late.arrived is None and trace["late_vlm"] == {"decision": 7, "outcome": outcome}
    assert late.counts == {outcome: 1}


def test_late_answers_superseded_unclaimed_and_off():
    from edge.decision.late import LateAnswers

    judge = PollJudge()
    late = LateAnswers(judge, True, 5)
    late.track("late", 1, np.zeros((1, 2)), "frontier", 0, None, {})
    trace: dict = {}
    late.track("", 2, np.zeros((1, 2)), "frontier", 0, None, trace)  # decision 2 answered in time
    assert late.pending is None and trace["late_vlm"] == {"decision": 1, "outcome": "dropped:superseded"}
    late.track("late", 3, np.zeros((1, 2)), "frontier", 0, None, {})
    late.track("no_judge", 4, np.zeros((1, 2)), "frontier", 0, None, {})  # nothing asked: no change
    assert late.pending.decision_id == 3
    judge.out = LateAnswer(3, JudgeAnswer(3, (1.0,), 0.9), "arrived")
    late.poll(1.0, 0, {})
    end: dict = {}
    late.unclaimed(end)  # the agent was not exploring this step
    assert end["late_vlm"] == {"decision": 3, "outcome": "dropped:not_exploring"} and late.arrived is None
    off = LateAnswers(judge, False, 5)  # vlm.late_answers: drop
    off.track("late", 5, np.zeros((1, 2)), "frontier", 0, None, {})
    assert off.pending is None
    assert LateAnswers(NoJudgeAtAll(), True, 5).poll(1.0, 0, {}) is None  # a judge without late answers


class NoJudgeAtAll:
    def judge(self, request):
        return None
