"""Benchmark: what the decentralized team costs on the wire, and how fast a change reaches a peer.

Bandwidth: an in-process team of N agents explores the first bundled episodes (oracle perception,
no VLM) exactly as ``sim_harness run --agents N`` does; each agent's ``TeamLink`` publishes at
``map.update_hz`` (one publication per simulated step, 2 Hz), and every message's bytes are
counted per robot and per simulated second: deltas (tiles changed since the last publication) and
the rolling refresh apart, claims and heartbeats included in the total. The baseline in the same
run: a full broadcast of the same robot's whole map every tick with the same codec, and the paper's
deployment baseline, a full ``nav_msgs/OccupancyGrid`` (one byte per cell of the explored
bounding box) at 2 Hz.

Propagation: two robots over real ROS 2 DDS on loopback (two participants, a private domain);
robot A publishes each of the run's deltas, robot B polls; the time from A's publication (the
stamp in the message) to the tiles being in B's map, median over the deltas.

Prints one JSON line. On a shared machine times are noisy (the medians are what to quote).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("ROS_DOMAIN_ID", str(120 + os.getpid() % 100))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

import dataclasses

from edge.config.loader import load_profile
from edge.team.link import TeamLink
from edge.team.protocol import decode, encode
from edge.team.transport import MemoryBus
from sim_harness.backend import BuiltinBackend
from sim_harness.episodes import load_episodes
from sim_harness.paths import BUNDLED_EPISODES, BUNDLED_SCENES
from sim_harness.runner import EpisodeSim, RunOptions
from sim_harness.team import Team


def _per_second(samples: list[tuple[float, int]]) -> list[int]:
    """Bytes per whole simulated second from (stamp, bytes) samples."""
    out: dict[int, int] = {}
    for t, n in samples:
        out[int(t)] = out.get(int(t), 0) + n
    return [out[k] for k in sorted(out)]


def bandwidth(cfg, episodes, agents: int, max_steps: int):
    per_robot: list[dict[str, list[tuple[float, int]]]] = [
        {"delta": [], "refresh": [], "other": [], "full": [], "grid": []} for _ in range(agents)
    ]
    deltas: list[bytes] = []  # robot 0's map messages, replayed over DDS for the propagation figure
    backend = BuiltinBackend(cfg, str(BUNDLED_SCENES))
    t_offset = 0.0
    for ep in episodes:
        opts = RunOptions(agents=agents, max_steps=max_steps)
        team = Team(cfg, agents)
        sim = EpisodeSim(ep, backend, cfg, opts)
        bus = MemoryBus()
        links = [TeamLink(cfg, bus.endpoint(), f"robot{i}", session=f"b{i}") for i in range(agents)]
        full = [TeamLink(cfg, MemoryBus().endpoint(), f"robot{i}", session=f"f{i}") for i in range(agents)]
        tap = bus.endpoint()
        for subtask in ep.subtasks:
            goal = sim.begin(subtask)
            team.start_goal(goal, sim.stamp, sim.max_steps)
            while True:
                obs = sim.observe()
                results = team.step(obs)
                now = sim.stamp
                for i, (link, agent) in enumerate(zip(links, team.agents, strict=True)):
                    before = dict(link.traffic.bytes)
                    link.publish_map(agent.mapper, now)
                    link.publish_claim(0, "g", results[i].target, 0.0)
                    link.heartbeat(0, agent.mapper.version, force=True)
                    grew = {k: v - before.get(k, 0) for k, v in link.traffic.bytes.items()}
                    rec = per_robot[i]
                    rec["delta"].append((t_offset + now, grew.get("delta", 0)))
                    rec["refresh"].append((t_offset + now, grew.get("refresh", 0)))
                    other = grew.get("claims", 0) + grew.get("heartbeat", 0)
                    rec["other"].append((t_offset + now, other))
                    # Baseline: every tile, every tick, same codec (a fresh link has sent nothing).
                    every = agent.mapper.changed_tiles(-1, evidence=True)
                    fb = full[i].send_tiles(agent.mapper, every, agent.mapper.version, refresh=True)
                    rec["full"].append((t_offset + now, fb))
                    g = agent.mapper.to_ros_occupancy()
                    rec["grid"].append((t_offset + now, 0 if g is None else len(g.data)))
                deltas += [d for ch, d in tap.poll() if ch == "map" and decode(d).env.robot == "robot0"]
                if sim.apply(results):
                    break
            sim.end()
        team.close()
        t_offset += sim.stamp + 1.0
    return per_robot, deltas


def propagation(cfg, deltas: list[bytes], limit: int) -> list[float]:
    """ms from robot A's publication to the tiles being in robot B's map, over DDS on loopback."""
    from edge.ros.team_transport import RosTransport

    t = cfg.team
    pre = f"/bench_team_{os.getpid()}"
    tcfg = dataclasses.replace(
        cfg,
        team=dataclasses.replace(
            t,
            map_topic=pre + t.map_topic,
            claims_topic=pre + t.claims_topic,
            goals_topic=pre + t.goals_topic,
            heartbeat_topic=pre + t.heartbeat_topic,
            max_messages_per_s=1e5,
        ),
    )
    a_tr = RosTransport(tcfg, name=f"bench_a_{os.getpid()}")
    b = TeamLink(tcfg, RosTransport(tcfg, name=f"bench_b_{os.getpid()}"), "robot1")
    out: list[float] = []
    try:
        t0 = time.monotonic()
        while not b.peers and time.monotonic() - t0 < 20:  # discovery: until B hears A
            a_tr.send("map", deltas[0])
            b.poll()
            time.sleep(0.05)
        for raw in deltas[:limit]:
            msg = decode(raw)
            fresh = dataclasses.replace(msg, env=dataclasses.replace(msg.env, stamp=time.time()))
            before = b.received["MapDelta"]
            t_send = time.time()
            a_tr.send("map", encode(fresh))
            while b.received["MapDelta"] == before and time.time() - t_send < 2.0:
                b.poll()
            if b.received["MapDelta"] > before:
                out.append((time.time() - fresh.env.stamp) * 1e3)
    finally:
        a_tr.close()
        b.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--agents", type=int, default=2)
    ap.add_argument("--max-steps", type=int, default=120)
    ap.add_argument("--propagation-samples", type=int, default=200)
    args = ap.parse_args()
    cfg = load_profile("sim_goat")
    episodes = load_episodes(str(BUNDLED_EPISODES))[: args.episodes]
    per_robot, deltas = bandwidth(cfg, episodes, args.agents, args.max_steps)
    totals, d_only, r_only, full, grid = [], [], [], [], []
    for rec in per_robot:
        merged = [
            (t, d + r + o)
            for (t, d), (_, r), (_, o) in zip(rec["delta"], rec["refresh"], rec["other"], strict=True)
        ]
        totals += _per_second(merged)
        d_only += _per_second(rec["delta"])
        r_only += _per_second(rec["refresh"])
        full += _per_second(rec["full"])
        grid += _per_second(rec["grid"])
    prop = propagation(cfg, deltas, args.propagation_samples)
    report = {
        "bytes_per_s_per_robot_median": statistics.median(totals),
        "bytes_per_s_per_robot_peak": max(totals),
        "delta_bytes_per_s_median": statistics.median(d_only),
        "delta_bytes_per_s_peak": max(d_only),
        "refresh_bytes_per_s_median": statistics.median(r_only),
        "refresh_bytes_per_s_peak": max(r_only),
        "full_broadcast_bytes_per_s": statistics.median(full),
        "full_broadcast_bytes_per_s_peak": max(full),
        "occupancy_grid_broadcast_bytes_per_s": statistics.median(grid),
        "ratio_to_full_broadcast": statistics.median(totals) / max(statistics.median(full), 1),
        "budget_bytes_per_s": 50_000,
        "propagation_ms_median": statistics.median(prop) if prop else None,
        "propagation_ms_p90": sorted(prop)[int(0.9 * (len(prop) - 1))] if prop else None,
        "propagation_samples": len(prop),
        "seconds_measured_per_robot": len(totals) // max(len(per_robot), 1),
        "agents": args.agents,
        "episodes": args.episodes,
        "update_hz": cfg.map.update_hz,
        "refresh_period_s": cfg.team.refresh_period_s,
        "perception": "ORACLE (instance masks), no VLM",
        "transport": "bandwidth: encoded bytes as sent; propagation: ROS 2 DDS (rmw default) on loopback",
    }
    print(json.dumps(report))


if __name__ == "__main__":
    main()
