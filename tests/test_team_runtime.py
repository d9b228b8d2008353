"""The robot runtime in a team: it decides on its peers' maps and claims, publishes its own, ends a
goal on a peer's STOP; and ``sim_harness run --distributed`` runs N robot processes over real DDS."""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np
import pytest

from edge.config.loader import load_profile
from edge.team.link import TeamLink
from edge.team.member import TeamMember
from edge.team.transport import MemoryBus
from sim_harness.backend import BuiltinBackend
from sim_harness.distributed import AgentView, collect, merge
from sim_harness.episodes import load_episodes
from sim_harness.metrics import SubtaskOutcome
from sim_harness.paths import BUNDLED_EPISODES, BUNDLED_SCENES
from sim_harness.runner import RunOptions
from sim_harness.runtime_source import run_episode as runtime_episode


def _team_cfg(robot: str):
    cfg = load_profile("sim_goat")
    # lockstep simulation outruns the wall clock: no flood limit here (the harness does the same)
    team = dataclasses.replace(cfg.team, enabled=True, robot_id=robot, max_messages_per_s=100000.0)
    return dataclasses.replace(cfg, team=team)


def test_the_runtime_publishes_its_map_and_claims_and_a_peers_stop_ends_each_goal():
    cfg = _team_cfg("robot1")
    ep = load_episodes(str(BUNDLED_EPISODES))[1]
    bus = MemoryBus()
    peer = TeamLink(_team_cfg("robot0"), bus.endpoint(), "robot0", session="p")
    member = TeamMember(cfg, bus.endpoint())
    # robot0 already found the second subtask's goal: robot1 must end it at its first decision.
    peer.publish_goal_event("stop", 1, f"{ep.episode_id}/1")
    peer.publish_claim(0, f"{ep.episode_id}/0", (10, 10), 1.0)
    backend = AgentView(BuiltinBackend(cfg, str(BUNDLED_SCENES)), 1, 2)
    log = runtime_episode(ep, backend, cfg, RunOptions(max_steps=8), team=member)
    out = {o.index: o for o in log.outcomes}
    assert out[1].steps == 0 and not out[1].stopped  # ended by the peer's STOP, no step of its own
    assert all(o.steps > 0 for i, o in out.items() if i != 1)
    peer.poll()
    assert peer.alive() == ["robot1"] and peer.drops == {}
    assert peer.received["MapDelta"] > 0 and peer.received["Claim"] > 0
    assert peer.peers["robot1"].map.n_tiles > 0
    # robot1 announced every goal switch, with the team's goal index
    assert [e.goal_index for e in peer.take_events() if e.event == "switch"] == list(range(len(ep.subtasks)))
    # It started where the in-process team starts agent 1, not at agent 0's start.
    inner = BuiltinBackend(cfg, str(BUNDLED_SCENES))
    starts = inner.load(ep, 2)
    assert log.paths[0][0] == (starts[1].x, starts[1].y) != (starts[0].x, starts[0].y)


def test_edge_run_joins_the_team_only_when_enabled_and_only_over_ros():
    from argparse import Namespace

    from edge.runtime.app import _open_team
    from edge.runtime.errors import MiddlewareError

    assert _open_team(load_profile("go1"), Namespace(no_ros=False)) is None
    with pytest.raises(MiddlewareError, match="cannot run with --no-ros"):
        _open_team(_team_cfg("robot0"), Namespace(no_ros=True))


def _o(agent, stopped, steps, end_d, success=False):
    return SubtaskOutcome("e", "s", 0, "object", "chair", stopped, success, 3.0, 2.0, end_d, steps, agent)


def test_the_team_outcome_is_the_stopping_robots_else_robot_0s():
    assert merge([_o(0, False, 50, 1.0), _o(1, True, 20, 0.1, True)]).agent == 1
    assert merge([_o(0, True, 20, 2.0), _o(1, True, 19, 0.1)]).agent == 1  # the earlier STOP
    # At budget end the in-process rule's designated agent, not the closest (that would flatter N > 1).
    at_end = merge([_o(1, False, 50, 0.5), _o(0, False, 50, 1.0)])
    assert at_end.agent == 0 and at_end.end_distance_m == 1.0 and at_end.team_path_m == 4.0
    with pytest.raises(ValueError, match="agent index"):
        AgentView(None, 2, 2)


def test_outcomes_are_collected_per_episode_of_the_run_though_episode_ids_repeat(tmp_path):
    """Episode ids repeat across scenes ("0" of every apartment): the run position tells them apart."""
    for agent, stop in ((0, True), (1, False)):
        lines = []
        for k in (0, 1):  # two episodes, both with id "e"
            o = dataclasses.asdict(_o(agent, stop and k == 1, 10 + k, 0.5 + agent))
            lines.append(json.dumps({"outcome": o, "episode": k, "joined": True}))
            lines.append(json.dumps({"episode": k, "team": {"robot": f"robot{agent}"}}))
        (tmp_path / f"robot{agent}.jsonl").write_text("\n".join(lines) + "\n")
    (tmp_path / "robot2.jsonl").write_text('{"outcome": {"episode_id"')  # a robot killed mid-line
    merged, teams = collect(tmp_path)
    assert [(o.agent, o.stopped) for o in merged] == [(0, False), (0, True)] and len(teams) == 4


@pytest.mark.skipif(pytest.importorskip("rclpy") is None, reason="the 'ros' extra")
def test_distributed_run_two_robot_processes_over_dds(tmp_path, monkeypatch):
    from sim_harness.cli import main

    monkeypatch.setenv("ROS_DOMAIN_ID", str(150 + os.getpid() % 80))
    out = tmp_path / "d2"
    rc = main(
        ["run", "--agents", "2", "--distributed", "--limit", "1", "--max-steps", "12", "--out", str(out)]
    )
    assert rc == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["n_subtasks"] == 5 and metrics["run"]["distributed"] is True
    assert metrics["run"]["team_bytes_sent"] > 0 and metrics["run"]["team_drops"] == {}
    for i in (0, 1):
        lines = [json.loads(x) for x in (out / f"robot{i}.jsonl").read_text().splitlines()]
        assert all(r["joined"] for r in lines if "outcome" in r)
        team = next(r["team"] for r in lines if "team" in r)
        peer = f"robot{1 - i}"
        assert team["peers"][peer]["tiles"] > 0  # each robot holds the other's map
    rows = (out / "subtasks.csv").read_text().splitlines()
    assert len(rows) == 6
    assert np.isfinite(metrics["subtask_sr"])


@pytest.mark.skipif(pytest.importorskip("rclpy") is None, reason="the 'ros' extra")
def test_a_killed_robot_is_dropped_and_a_restarted_one_resynchronises_and_rejoins(tmp_path, monkeypatch):
    """Three robot processes on the wall clock over DDS; robot2 is SIGKILLed a second after the team
    joined and started again 2.5 s later. The others carry on and drop it (its claim expires), the
    new robot2 gets their maps by the rolling refresh and works on the team's goal, not goal 0."""
    from sim_harness.cli import main

    T = 1.0
    profile = tmp_path / "team.yaml"
    profile.write_text(
        "extends: sim_goat\nmap:\n  update_hz: 10.0\n"
        f"team:\n  heartbeat_hz: 5.0\n  heartbeat_timeout_s: {T}\n  refresh_period_s: 2.0\n"
    )
    monkeypatch.setenv("ROS_DOMAIN_ID", str(150 + (os.getpid() + 7) % 80))
    out = tmp_path / "kr"
    args = ["run", "--agents", "3", "--distributed", "--realtime", "--fps", "20", "--limit", "1"]
    args += ["--max-steps", "40", "--profile", str(profile), "--join-timeout", "20", "--out", str(out)]
    assert main([*args, "--kill-after", "1.0", "--restart-after", "2.5"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    killed = metrics["run"]["killed"]
    assert killed["robot"] == "robot2" and killed["restarted"]["episode"] == 0
    assert metrics["n_subtasks"] == 5 and metrics["run"]["team_drops"] == {}

    def records(name):
        return [json.loads(x) for x in (out / f"{name}.jsonl").read_text().splitlines()]

    assert (out / "robot2.jsonl").read_text() == ""  # killed before it could write anything
    for r in ("robot0", "robot1"):
        recs = records(r)
        outcomes = [x["outcome"] for x in recs if "outcome" in x]
        assert [o["index"] for o in outcomes] == list(range(5))  # it carried on through every goal
        events = [
            e for e in next(x["team"] for x in recs if "team" in x)["peer_events"] if e["robot"] == "robot2"
        ]
        assert [e["what"] for e in events][:3] == ["joined", "lost", "restarted"]
        lost = events[1]
        # dropped once silent for T, and its claim with it (whether it held one depends on the load:
        # test_team_link checks the expiry against a fake clock)
        assert lost["silent_s"] >= T and isinstance(lost["claim_expired"], bool)
        assert lost["time"] >= killed["killed_at"]
        assert sum(o["steps"] for o in outcomes if o["index"] >= lost["goal_index"]) > 0
    # the restarted robot: empty at start, it holds both peers' maps, and it skipped the goals the
    # team had finished before it returned (no step of its own on them)
    back = records("robot2.run1")
    team = next(x["team"] for x in back if "team" in x)
    assert team["peers"]["robot0"]["tiles"] > 0 and team["peers"]["robot1"]["tiles"] > 0
    at_return = min(
        e["goal_index"]
        for r in ("robot0", "robot1")
        for e in next(x["team"] for x in records(r) if "team" in x)["peer_events"]
        if e["robot"] == "robot2" and e["what"] == "restarted"
    )
    outcomes = {x["outcome"]["index"]: x["outcome"] for x in back if "outcome" in x}
    assert all(outcomes[i]["steps"] == 0 and not outcomes[i]["stopped"] for i in range(at_return))
    assert any(o["steps"] > 0 for i, o in outcomes.items() if i >= at_return)
