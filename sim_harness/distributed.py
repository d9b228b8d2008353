"""``sim_harness run --agents N --distributed``: N robot processes, one agent each, over real DDS.

Each robot process runs the robot runtime with the simulator source (``edge run --source sim``'s
``run_episode``) for its own agent of the shared scene (``AgentView``: the backend seen from agent
i, started where the in-process team starts it), and joins the team over ROS 2 on loopback, in a
private domain (``ROS_DOMAIN_ID`` picked per run, discovery limited to this machine). The robots
share nothing else: maps, claims, STOPs and heartbeats travel as edge/team messages. In lockstep
simulation the robots pace on their peers' heartbeats so that they advance step by step together
(``TeamMember.pace``); each episode uses topics of its own, so no map crosses episodes.

Subtasks end by the in-process team's rule: the first accepted STOP of any robot ends the subtask
for all (a goal event), or the budget. The parent merges the robots' outcomes per subtask: the
stopping robot's outcome (the earliest, then the lowest id), else the robot closest to the goal.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from edge.config.schema import EdgeConfig
from sim_harness.metrics import SubtaskOutcome, aggregate, subtask_row


class AgentView:
    """A multi-agent backend seen by one agent: agent 0 of this view is agent ``index`` of ``n``."""

    def __init__(self, inner, index: int, n: int):
        if not 0 <= index < n:
            raise ValueError(f"agent index {index} is not in [0, {n})")
        self.inner, self.index, self.n = inner, index, n

    def load(self, episode, n_agents: int):
        if n_agents != 1:
            raise ValueError("AgentView drives one agent")
        return [self.inner.load(episode, self.n)[self.index]]

    def render(self, agent: int):
        return self.inner.render(self.index)

    def act(self, agent: int, action):
        return self.inner.act(self.index, action)

    def pose(self, agent: int):
        return self.inner.pose(self.index)

    def __getattr__(self, name: str):
        return getattr(self.inner, name)


RUN_ENV = "ANYGOAL_TEAM_RUN"


def robot_id(i: int) -> str:
    return f"robot{i}"


def team_config(cfg: EdgeConfig, index: int, n: int, episode: int, run: str = "") -> EdgeConfig:
    """This robot's team section, with topics of one run and episode (``/anygoal_team/<run>/e<k>/...``)."""
    t = cfg.team
    prefix = f"/anygoal_team/{run or 'run'}/e{episode}"
    return dataclasses.replace(
        cfg,
        team=dataclasses.replace(
            t,
            enabled=True,
            robot_id=robot_id(index),
            peers=",".join(robot_id(j) for j in range(n) if j != index),
            # Lockstep simulation runs faster than the wall clock: many more messages per second
            # than a robot at 2 Hz sends, none of them a flood.
            max_messages_per_s=max(t.max_messages_per_s, 2000.0),
            map_topic=prefix + t.map_topic,
            claims_topic=prefix + t.claims_topic,
            goals_topic=prefix + t.goals_topic,
            heartbeat_topic=prefix + t.heartbeat_topic,
        ),
    )


def wait_for_peers(member, peers: set[str], timeout_s: float) -> bool:
    """Heartbeat until ``peers`` were heard (or the timeout): the team starts an episode together."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        member.link.heartbeat(member.goal_index, 0, 0, force=True)
        member.link.poll()
        if peers <= set(member.link.alive()):
            return True
        time.sleep(0.05)
    return False


def robot_main(args: argparse.Namespace) -> int:
    """One robot process: every episode, in order, as agent ``args.index`` of ``args.agents``."""
    from edge.ros.team_transport import RosTransport
    from edge.team.member import TeamMember
    from sim_harness.run_setup import run_backend, run_config, run_preset, select_episodes
    from sim_harness.runner import RunOptions
    from sim_harness.runtime_source import run_episode

    cfg = run_config(args)
    episodes = select_episodes(args)
    backend = AgentView(run_backend(args, cfg), args.index, args.agents)
    opts = RunOptions(
        agents=1, rule=args.rule, seed=args.seed, max_steps=args.max_steps, perception=run_preset(args)
    )
    out = Path(args.out)
    first = args.first_episode  # > 0 or a rejoin: a restarted robot picks up where the team is
    name = robot_id(args.index) + (f".run{args.attempt}" if args.attempt else "")
    with (out / f"{name}.jsonl").open("w") as f:
        expected = {robot_id(j) for j in range(args.agents) if j != args.index}
        for k, ep in enumerate(episodes):
            if k < first:
                continue
            tcfg = team_config(cfg, args.index, args.agents, k, os.environ.get(RUN_ENV, ""))
            member = TeamMember(
                tcfg, RosTransport(tcfg), pace=not args.realtime, pace_timeout_s=args.pace_timeout
            )
            try:
                joined = wait_for_peers(member, expected, args.join_timeout)
                (out / f"{name}.ready").touch()
                log = run_episode(ep, backend, tcfg, opts, team=member, realtime=args.realtime, fps=args.fps)
                # Linger a moment so a STOP's goal event reaches everyone before this robot leaves.
                t0 = time.monotonic()
                while time.monotonic() - t0 < 0.3:
                    member.link.heartbeat(member.goal_index, 0, member.steps, force=True)
                    member.link.poll()
                    time.sleep(0.05)
                status = member.status()
                # A robot lost during this episode is not waited for at the next one's start.
                expected = set(member.link.alive()) | (expected - set(member.link.peers))
            finally:
                member.close()
            for o in log.outcomes:
                row = {**dataclasses.asdict(o), "agent": args.index}
                f.write(json.dumps({"outcome": row, "episode": k, "joined": joined}) + "\n")
            f.write(json.dumps({"episode": k, "team": status}) + "\n")
            f.flush()
    return 0


def _kill_and_restart(args, out: Path, procs: list, start) -> dict:
    """Kill the last robot ``--kill-after`` s after the team joined, with SIGKILL (no goodbye), and
    with ``--restart-after`` start it again on the episode the others are on."""
    last = args.agents - 1
    t0 = time.monotonic()
    while not all((out / f"{robot_id(i)}.ready").exists() for i in range(args.agents)):
        if time.monotonic() - t0 > args.join_timeout + 30 or any(p.poll() is not None for p, _ in procs):
            return {"robot": robot_id(last), "proc": None, "note": "the team never joined"}
        time.sleep(0.05)
    time.sleep(args.kill_after)
    victim, log = procs[last]
    victim.kill()
    victim.wait()
    killed_at = time.time()
    log.close()
    info = {
        "robot": robot_id(last),
        "proc": victim,
        "after_join_s": args.kill_after,
        "killed_at": round(killed_at, 3),
        "restarted": None,
    }
    if args.restart_after is not None:
        time.sleep(args.restart_after)
        done = [(out / f"{robot_id(i)}.jsonl").read_text().count('"team"') for i in range(last)]
        episode = min(done) if done else 0
        if episode < (args.limit or 10**9):
            procs[last] = start(last, ("--first-episode", str(episode)), ".run1")
            info["restarted"] = {"after_s": args.restart_after, "episode": episode}
    return info


def merge(outcomes: list[SubtaskOutcome]) -> SubtaskOutcome:
    """The team's outcome of one subtask from its robots' (the in-process rule). A robot that only
    joined after the team had moved past the subtask (no step of its own) does not count."""
    stepped = [o for o in outcomes if o.steps > 0 or o.stopped]
    outcomes = stepped or outcomes
    stopped = [o for o in outcomes if o.stopped]
    # The designated robot: the first to STOP, else the lowest id (never the closest at budget end).
    chosen = (
        min(stopped, key=lambda o: (o.steps, o.agent)) if stopped else min(outcomes, key=lambda o: o.agent)
    )
    return dataclasses.replace(chosen, team_path_m=sum(o.path_length_m for o in outcomes))


def collect(out: Path) -> tuple[list[SubtaskOutcome], list[dict]]:
    """The team's outcome of every subtask (in run order) and every robot's team status per
    episode, from the robots' ``robot*.jsonl`` in ``out``. Subtasks are keyed by the episode's
    position in the run and the subtask index (episode ids repeat across scenes)."""
    per: dict[tuple[int, int], list[SubtaskOutcome]] = {}
    teams = []
    for path in sorted(out.glob("robot*.jsonl")):
        for line in path.read_text().splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue  # the last line of a killed robot
            if "outcome" in rec:
                o = SubtaskOutcome(**rec["outcome"])
                per.setdefault((rec["episode"], o.index), []).append(o)
            else:
                teams.append(rec["team"])
    return [merge(per[k]) for k in sorted(per)], teams


def run_distributed(args: argparse.Namespace, forward: list[str]) -> dict:
    """Start ``args.agents`` robot processes, wait for them, merge and write the results."""
    from sim_harness.run_setup import run_preset

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    env.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_LOCALHOST_ONLY"] = "1"
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    env[RUN_ENV] = f"p{os.getpid()}"  # topics of this run only, whatever else shares the domain

    def start(i: int, extra: tuple[str, ...] = (), suffix: str = ""):
        cmd = [sys.executable, "-m", "sim_harness.robot_process", "--index", str(i), *extra, *forward]
        log = (out / f"{robot_id(i)}{suffix}.log").open("w")
        return subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT), log

    for stale in out.glob("robot*.*"):
        stale.unlink()
    procs = [start(i) for i in range(args.agents)]
    killed = _kill_and_restart(args, out, procs, start) if args.kill_after is not None else None
    failed = []
    for i, (p, log) in enumerate(procs):
        rc = p.wait()
        log.close()
        if rc != 0 and not (killed is not None and killed["robot"] == robot_id(i) and p is killed["proc"]):
            failed.append(f"{robot_id(i)} exited {rc} (see {log.name})")
    if failed:
        raise RuntimeError("distributed run: " + "; ".join(failed))
    merged, teams = collect(out)
    if killed is not None and "killed_at" in killed:
        # How long after the SIGKILL each other robot dropped the lost one (its claims expired).
        killed["lost_after_s"] = {
            t["robot"]: round(e["time"] - killed["killed_at"], 3)
            for t in teams
            for e in t["peer_events"]
            if e["robot"] == killed["robot"] and e["what"] == "lost" and e["time"] >= killed["killed_at"]
        }
    with (out / "subtasks.csv").open("w", newline="") as fcsv:
        rows = [subtask_row(o) for o in merged]
        writer = csv.DictWriter(fcsv, fieldnames=list(rows[0]) if rows else ["episode_id"])
        writer.writeheader()
        writer.writerows(rows)
    metrics = aggregate(merged)
    sent = sum(sum(t["sent_bytes"].values()) for t in teams)
    drops: dict[str, int] = {}
    for t in teams:
        for k, v in t["drops"].items():
            drops[k] = drops.get(k, 0) + v
    metrics["run"] = {
        "perception": run_preset(args).describe(),
        "vlm": "none (UCB only)",
        "policy": args.policy,
        "agents": args.agents,
        "distributed": True,
        "transport": f"ROS 2 DDS on loopback, domain {env['ROS_DOMAIN_ID']}",
        "team_bytes_sent": sent,
        "team_drops": drops,
        "max_steps": args.max_steps,
        "seed": args.seed,
        "success_rule": args.rule,
        "killed": None if killed is None else {k: v for k, v in killed.items() if k != "proc"},
    }
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics


def forwarded(args: argparse.Namespace) -> list[str]:
    """The ``run`` options a robot process needs, from the parent's parsed ``args``."""
    out = ["--episodes", args.episodes, "--scenes", args.scenes, "--agents", str(args.agents)]
    out += ["--profile", args.profile, "--out", args.out, "--policy", args.policy, "--seed", str(args.seed)]
    out += ["--rule", args.rule, "--backend", args.backend, "--pace-timeout", str(args.pace_timeout)]
    out += ["--join-timeout", str(args.join_timeout), "--fps", str(args.fps)]
    out += ["--perception-model", args.perception_model]
    for flag in ("miss_rate", "false_positive_rate", "relevance", "per_scene"):
        if getattr(args, flag) is not None:
            out += [f"--{flag.replace('_', '-')}", str(getattr(args, flag))]
    for kv in args.perception_param or []:
        out += ["--perception-param", kv]
    if args.realtime:
        out.append("--realtime")
    if args.limit is not None:
        out += ["--limit", str(args.limit)]
    if args.max_steps is not None:
        out += ["--max-steps", str(args.max_steps)]
    if args.no_memory:
        out.append("--no-memory")
    return out


def cmd_run_distributed(args: argparse.Namespace) -> int:
    unsupported = [n for n, on in (("--vlm", args.vlm), ("--record", args.record)) if on]
    if args.perception == "onnx":
        unsupported.append("--perception onnx")
    if unsupported:
        print(f"sim_harness: --distributed does not take {', '.join(unsupported)} yet", file=sys.stderr)
        return 2
    if args.agents < 2:
        print("sim_harness: --distributed needs --agents 2 or more", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    metrics = run_distributed(args, forwarded(args))
    keys = ("subtask_sr", "spl", "soft_spl", "episode_sr", "n_subtasks", "n_episodes")
    print(json.dumps({k: metrics[k] for k in keys}))
    print(
        f"distributed team of {args.agents} processes in {time.perf_counter() - t0:.0f} s; results: "
        f"{Path(args.out) / 'metrics.json'}, logs {Path(args.out) / 'robot*.log'}"
    )
    return 0
