"""The VLM judge against a real local HTTP server: answers, deadlines, faults, breaker, CLI."""

from __future__ import annotations

import dataclasses
import math
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from fake_vlm_server import FakeVLM
from helpers import make_cfg

from edge.decision.frontiers import Frontier
from edge.decision.goals import Goal
from edge.decision.judge import JudgeRequest
from edge.geometry.grid import GridSpec
from edge.geometry.transforms import CameraMount, Pose2D
from edge.mapping.frame import intrinsics_from_config
from edge.vlm.breaker import CircuitBreaker
from edge.vlm.judge import VLMJudge
from edge.vlm.markers import egocentric, pick_marked, project
from edge.vlm.protocol import BadAnswer, letter_probabilities, yes_probability


def _cfg(url, **extra):
    base = {
        "vlm.enabled": True,
        "vlm.base_url": url,
        "vlm.decision_budget_s": 3.0,
        "vlm.timeout_s": 2.0,
        "vlm.connect_timeout_s": 0.5,
        "vlm.max_retries": 1,
        "vlm.retry_jitter_s": 0.01,
        "vlm.breaker_backoff_s": 0.5,
        "vlm.max_body_bytes": 100_000,
    }
    base.update(extra)
    return make_cfg("sim_goat", **base)


def _request(cfg, n=3, decision_id=1):
    grid = GridSpec.from_config(cfg.map)
    occ = np.full(grid.shape, -1, np.int8)
    occ[200:280, 200:280] = 0
    frontiers = tuple(Frontier((240, 250 + 10 * i), 20, 0.5, 0.5 - 0.1 * i, 30.0) for i in range(n))
    xs, ys = grid.cell_to_world([f.anchor[0] for f in frontiers], [f.anchor[1] for f in frontiers])
    rgb = np.full((cfg.camera.height, cfg.camera.width, 3), 120, np.uint8)
    return JudgeRequest(
        decision_id=decision_id,
        agent=0,
        step=40,
        goal=Goal("object", "stove"),
        pose=Pose2D(0.0, 0.0, 0.0),
        frontiers=frontiers,
        frontier_xy=tuple(zip(map(float, xs), map(float, ys), strict=True)),
        rgb=rgb,
        goal_index=2,
        steps_left=460,
        occupancy=occ,
        grid=grid,
        camera=(intrinsics_from_config(cfg), CameraMount.from_config(cfg.camera)),
        detections=("sink", "chair"),
    )


def test_happy_path_probabilities_and_prompts():
    with FakeVLM() as srv:
        cfg = _cfg(srv.url)
        judge = VLMJudge(cfg)
        ans = judge.judge(_request(cfg))
        assert judge.last_status == "ok"
        # Letters A, B, C map to frontiers 0, 1, 2: softmax of (-1.5, -0.3, -2.5).
        e = np.exp([-1.5, -0.3, -2.5])
        np.testing.assert_allclose(ans.p_vlm, e / e.sum())
        assert ans.gate == pytest.approx(1 / (1 + math.exp(-1.6)))  # softmax of Yes -0.2 vs No -1.8
        # The gate judged the frontier in view: C at (1.525, 0.025) is 0.9 deg off the heading, A 2.7.
        assert ans.judged == 2
        assert judge.last_detail["caption"].startswith("A kitchen")
        sel = srv.stage_requests("select")[0]
        assert sel["path"] == "/v1/chat/completions"
        body = sel["body"]
        assert body["temperature"] == 0 and body["max_tokens"] == 8 and body["logprobs"] is True
        text = body["messages"][1]["content"][0]["text"]
        assert "Subtask 3" in text and "stove" in text and "460 steps" in text and "Markers: A, B, C" in text
        images = [c for c in body["messages"][1]["content"] if c["type"] == "image_url"]
        assert len(images) == 2 and all(
            i["image_url"]["url"].startswith("data:image/jpeg;base64,") for i in images
        )
        gate_text = srv.stage_requests("gate")[0]["body"]["messages"][1]["content"][0]["text"]
        assert "typically found in a kitchen" in gate_text and "chair, sink" in gate_text
        judge.close()


def test_api_key_goes_in_the_header_and_never_in_the_body(monkeypatch):
    monkeypatch.setenv("ANYGOAL_VLM_API_KEY", "s3cret")
    with FakeVLM() as srv:
        cfg = _cfg(srv.url)
        judge = VLMJudge(cfg)
        judge.judge(_request(cfg))
        r = srv.requests[0]
        assert r["headers"]["Authorization"] == "Bearer s3cret"
        assert "s3cret" not in str(r["body"])
        judge.close()


def test_deadline_holds_and_the_late_answer_is_dropped():
    with FakeVLM() as srv:
        srv.plan["select"].append("delay:1.5")
        cfg = _cfg(srv.url, **{"vlm.decision_budget_s": 0.3})
        judge = VLMJudge(cfg)
        t0 = time.monotonic()
        ans = judge.judge(_request(cfg))
        took = time.monotonic() - t0
        assert ans is None and judge.last_status == "late"
        assert took < 0.3 + 0.25
        time.sleep(1.4)  # the late answer arrives now; the next decision must not get it
        nxt = judge.judge(_request(cfg, decision_id=2))
        assert nxt is not None and nxt.decision_id == 2
        judge.close()


@pytest.mark.parametrize(
    ("fault", "kind"),
    [
        ("http_500", "http_500"),
        ("http_404", "http_404"),
        ("reset", None),
        ("malformed", "non_json"),
        ("truncated", "truncated"),
        ("huge", "too_large"),
        ("missing", "missing_field"),
        ("letter:E", "wrong_letter"),
    ],
)
def test_each_bad_answer_is_no_answer(fault, kind):
    with FakeVLM() as srv:
        srv.default["select"] = fault
        cfg = _cfg(srv.url, **{"vlm.max_retries": 0})
        judge = VLMJudge(cfg)
        ans = judge.judge(_request(cfg))
        assert ans is None
        got = judge.last_detail["failures"]["select"]
        if kind is None:  # a reset surfaces as the connection dropping
            assert got in {"unreachable", "truncated"}
        else:
            assert got == kind and judge.last_status == f"failed:{kind}"
        assert judge.telemetry.failures[got] >= 1
        judge.close()


def test_missing_logprobs_fall_back_to_the_text():
    with FakeVLM() as srv:
        srv.default["*"] = "nologprobs"
        cfg = _cfg(srv.url)
        judge = VLMJudge(cfg)
        ans = judge.judge(_request(cfg))
        assert ans.p_vlm == (0.0, 1.0, 0.0) and ans.gate == 1.0
        assert judge.last_detail["sources"]["select"] == "text"
        judge.close()


def test_retries_are_bounded():
    with FakeVLM() as srv:
        srv.default["select"] = "http_503"
        cfg = _cfg(srv.url, **{"vlm.max_retries": 2, "vlm.breaker_failures": 100})
        judge = VLMJudge(cfg)
        assert judge.judge(_request(cfg)) is None
        assert judge.last_status == "failed:http_503"
        assert len(srv.stage_requests("select")) == 3
        judge.close()


def test_breaker_opens_then_recovers_after_a_probe():
    with FakeVLM() as srv:
        srv.default["*"] = "http_500"
        cfg = _cfg(srv.url, **{"vlm.breaker_failures": 3, "vlm.max_retries": 1, "vlm.stages": "gate,select"})
        judge = VLMJudge(cfg)
        assert judge.judge(_request(cfg)) is None
        assert judge.breaker.state == "open"
        before = len(srv.requests)
        assert judge.judge(_request(cfg, decision_id=2)) is None
        assert judge.last_status == "breaker_open" and len(srv.requests) == before  # no call went out
        srv.default.clear()  # the server is healthy again
        time.sleep(0.6)
        ans = judge.judge(_request(cfg, decision_id=3))
        assert ans is not None and judge.breaker.state == "closed"
        judge.close()


def test_breaker_states_with_an_injected_clock():
    now = [0.0]
    b = CircuitBreaker(2, 10.0, clock=lambda: now[0])
    b.record(False)
    assert b.state == "closed" and b.allow()
    b.record(False)
    assert b.state == "open" and not b.allow()
    now[0] = 10.0
    assert b.state == "half_open" and b.allow() and not b.allow()  # exactly one probe
    b.record(False)
    assert b.state == "open"
    now[0] = 20.0
    assert b.allow()
    b.record(True)
    assert b.state == "closed"


def test_nothing_listening_is_unreachable_and_never_raises():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cfg = _cfg(f"http://127.0.0.1:{port}", **{"vlm.max_retries": 0, "vlm.breaker_failures": 100})
    judge = VLMJudge(cfg)
    assert judge.judge(_request(cfg)) is None
    assert judge.last_status == "failed:unreachable"
    judge.close()


def test_unexpected_transport_error_does_not_reach_the_caller():
    class Exploding:
        def post(self, body, read_timeout):
            raise RuntimeError("kaboom")

    cfg = _cfg("http://127.0.0.1:9")
    judge = VLMJudge(cfg, transport=Exploding())
    assert judge.judge(_request(cfg)) is None
    assert judge.last_status == "error:RuntimeError" and judge.last_detail is None
    judge.breaker.record(True)
    assert judge.judge(_request(cfg, decision_id=2)) is None  # and again: the loop keeps going
    assert judge.last_status == "error:RuntimeError"
    judge.close()


def test_telemetry_summary():
    with FakeVLM() as srv:
        cfg = _cfg(srv.url)
        judge = VLMJudge(cfg)
        for k in range(3):
            judge.judge(_request(cfg, decision_id=k + 1))
        s = judge.telemetry.summary()
        assert set(s) == {"caption", "gate", "frontier", "select"}
        assert s["select"]["calls"] == 3 and s["select"]["ok"] == 3
        assert s["select"]["p10_s"] <= s["select"]["median_s"] <= s["select"]["p90_s"]
        judge.close()


def test_parsers_by_hand():
    ok = {
        "choices": [
            {
                "message": {"content": "No"},
                "logprobs": {
                    "content": [
                        {
                            "token": " No",
                            "logprob": -0.1,
                            "top_logprobs": [
                                {"token": " No", "logprob": -0.1},
                                {"token": "Yes", "logprob": -2.1},
                            ],
                        }
                    ]
                },
            }
        ]
    }
    p, src = yes_probability(ok)
    assert src == "logprobs" and p == pytest.approx(1 / (1 + math.exp(2.0)))
    with pytest.raises(BadAnswer) as exc:
        yes_probability({"choices": [{"message": {"content": "Maybe"}}]})
    assert exc.value.kind == "unparseable"
    probs, src = letter_probabilities({"choices": [{"message": {"content": "(C) because"}}]}, ["A", "B", "C"])
    assert probs == [0.0, 0.0, 1.0] and src == "text"


def test_markers_project_with_the_camera_model():
    cfg = _cfg("http://x")
    req = _request(cfg)
    intr = req.camera[0]
    # A point 3 m straight ahead at camera height projects onto the principal point.
    uv = project(req, 3.0, 0.0, z=cfg.camera.height_m)
    assert uv == (round(intr.cx), round(intr.cy))
    assert project(req, -3.0, 0.0) is None  # behind
    img1, drawn = egocentric(req, [0, 1, 2])
    assert drawn == [2]  # the two nearer anchors fall below the 68 deg vertical field of view
    img2, _ = egocentric(req, [0, 1, 2])
    assert np.array_equal(img1, img2)  # deterministic drawing


def test_agent_uses_the_vlm_answer_in_its_trace():
    from helpers import closed_loop

    from edge.decision.agent import Agent
    from edge.demo.flat_demo import flat_scene

    with FakeVLM() as srv:
        cfg = _cfg(
            srv.url,
            **{
                "camera.width": 424,
                "camera.height": 240,
                "camera.hfov_deg": 87.0,
                "camera.depth_downsample": 2,
                "scoring.p_vlm_scale": "raw",  # the trace then holds the judge's softmax itself
            },
        )
        judge = VLMJudge(cfg)
        agent = Agent(cfg, judge=judge)
        agent.start_goal(Goal("object", "unicorn"), 0.0)
        results, _ = closed_loop(agent, cfg, flat_scene(), Pose2D(-3.0, -0.5, 0.0), 999, max_steps=1)
        ev = results[0].trace["eval"]
        assert ev["scoring"] == "vlm" and ev["gate"] == pytest.approx(1 / (1 + math.exp(-1.6)))
        assert sum(f["p_vlm"] for f in ev["frontiers"]) == pytest.approx(1.0)
        judge.close()


def _check(*args):
    return subprocess.run(
        [sys.executable, "-m", "edge", "vlm", "check", *args], capture_output=True, text=True, timeout=60
    )


def test_vlm_check_cli():
    with FakeVLM() as srv:
        ok = _check("--url", srv.url, "--goal", "stove")
        assert ok.returncode == 0, ok.stderr
        for stage in ("caption", "gate", "frontier", "select"):
            assert stage in ok.stdout
        srv.default["*"] = "nologprobs"
        no_lp = _check("--url", srv.url)
        assert (
            no_lp.returncode == 1
            and no_lp.stderr.strip() == "vlm check failed: no logprobs (answers parsed from text)"
        )
        srv.default["*"] = "malformed"
        bad = _check("--url", srv.url)
        assert bad.returncode == 1 and bad.stderr.startswith("vlm check failed: bad response")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    down = _check("--url", f"http://127.0.0.1:{port}")
    assert down.returncode == 1 and down.stderr.startswith("vlm check failed: unreachable")
    assert "Traceback" not in down.stderr


def test_vlm_bench_prints_its_json_line():
    import json
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    proc = subprocess.run(
        [sys.executable, str(root / "bench" / "vlm.py")],
        capture_output=True,
        text=True,
        check=True,
        cwd=root,
        timeout=120,
    )
    line = json.loads(proc.stdout.strip().splitlines()[-1])
    assert line["reps"] == 100
    assert line["decision_overhead_ms_median"] > 0 and line["baseline_jpeg_frame_ms_median"] > 0
    ratio = line["decision_overhead_ms_median"] / line["baseline_jpeg_frame_ms_median"]
    assert line["ratio_to_jpeg"] == pytest.approx(ratio, rel=0.02, abs=0.01)  # the ratio of the medians


def test_markers_letter_the_highest_ucb_or_the_nearest_frontiers():
    """Six frontiers; UCB falls with the index (mu 0.5, var 0.5 - 0.05 i) and distance rises with
    it except that frontier 5 is the nearest: 'ucb' letters 0-3, 'nearest' 5, 0, 1, 2 (in index order)."""
    cfg = make_cfg("sim_goat")
    fr = [Frontier((240, 250 + 10 * i), 20, 0.5, 0.5 - 0.05 * i, 30.0 + i) for i in range(6)]
    fr[5] = dataclasses.replace(fr[5], distance_cells=10.0)
    req = dataclasses.replace(_request(cfg, n=6), frontiers=tuple(fr))
    assert pick_marked(req, 1.7) == [0, 1, 2, 3]
    assert pick_marked(req, 1.7, by="nearest") == [0, 1, 2, 5]
    tie = dataclasses.replace(req, frontiers=tuple(dataclasses.replace(f, distance_cells=5.0) for f in fr))
    assert pick_marked(tie, 1.7, by="nearest") == [0, 1, 2, 3]  # ties: lower index
    with pytest.raises(ValueError, match="by must be 'ucb' or 'nearest', got 'far'"):
        pick_marked(req, 1.7, by="far")


def test_the_judge_sends_the_markers_the_config_names():
    with FakeVLM() as srv:
        cfg = _cfg(srv.url, **{"vlm.markers": "nearest"})
        fr = [Frontier((240, 250 + 10 * i), 20, 0.5, 0.5 - 0.05 * i, 30.0 - i) for i in range(6)]
        req = dataclasses.replace(_request(cfg, n=6), frontiers=tuple(fr))
        assert VLMJudge(cfg).prepare(req).marked == [2, 3, 4, 5]
        assert VLMJudge(_cfg(srv.url)).prepare(req).marked == [0, 1, 2, 3]


def test_stop_confirmation_on_the_wall_clock():
    """One Yes/No call (``vlm.confirm_stops``) with the view and marker A; on the wall clock it is
    cut at the decision budget like any other call, and the agent then stops as without it."""
    with FakeVLM() as srv:
        cfg = _cfg(srv.url, **{"vlm.decision_budget_s": 0.3})
        judge = VLMJudge(cfg)
        req = dataclasses.replace(_request(cfg), frontiers=(), frontier_xy=((1.5, 0.2),), purpose="confirm")
        ans = judge.judge(req)
        p_yes = math.exp(-0.2) / (math.exp(-0.2) + math.exp(-1.8))  # the fake's Yes/No logprobs
        assert judge.last_status == "ok" and ans.p_vlm == () and ans.gate == pytest.approx(p_yes)
        (sent,) = srv.requests
        body = sent["body"]
        assert body["messages"][0]["content"].startswith("The robot is about to stop")
        text = body["messages"][1]["content"][0]["text"]
        assert "A at (1.50, 0.20)" in text and "Is the object at marker A the target?" in text
        assert [c["type"] for c in body["messages"][1]["content"]] == ["text", "image_url"]
        srv.plan["gate"].append("delay:1.0")  # the confirmation shares the gate's Yes/No shape
        t0 = time.monotonic()
        assert judge.judge(dataclasses.replace(req, decision_id=2)) is None
        assert judge.last_status == "late" and time.monotonic() - t0 < 0.8
        judge.close()
