"""``python -m sim_harness``: run GOAT-Bench episodes on the runtime, replay a recording, generate scenes."""

from __future__ import annotations

import argparse
import dataclasses
import gzip
import json
import sys
from pathlib import Path

from edge.config.loader import ConfigError, load
from sim_harness.episodes import EpisodeError, load_episodes, write_split
from sim_harness.oracle import OracleConfig
from sim_harness.scene import SceneError

DATA = Path(__file__).parent / "data"
BUNDLED_EPISODES = DATA / "episodes" / "bundled" / "bundled.json.gz"
BUNDLED_SCENES = DATA / "scenes"


def _run_config(args: argparse.Namespace):
    cfg = load(args.profile)
    cfg = dataclasses.replace(cfg, decision=dataclasses.replace(cfg.decision, policy=args.policy))
    if args.no_memory:
        cfg = dataclasses.replace(cfg, memory=dataclasses.replace(cfg.memory, enabled=False))
    return cfg


def _cmd_run(args: argparse.Namespace) -> int:
    from sim_harness.runner import RunOptions, run

    if args.distributed:
        from sim_harness.distributed import cmd_run_distributed

        return cmd_run_distributed(args)
    cfg = _run_config(args)
    episodes = load_episodes(args.episodes)
    if args.limit is not None:
        episodes = episodes[: args.limit]
    if not episodes:
        print(f"sim_harness: no episodes in {args.episodes}", file=sys.stderr)
        return 2
    vlm = None
    if args.vlm:
        from sim_harness.sim_vlm import open_vlm

        vlm = open_vlm(args.vlm)
        cfg = vlm.configure(cfg)
        print(f"VLM: {vlm.describe()['summary']} at {vlm.url}", file=sys.stderr)
    perception = None
    if args.perception == "onnx":  # the real models on rendered RGB (random weights: plumbing + latency)
        from edge.perception import build_perception

        cfg = dataclasses.replace(cfg, perception=dataclasses.replace(cfg.perception, backend="onnx"))
        perception = build_perception(cfg)
    backend = _backend(args, cfg)
    opts = RunOptions(
        agents=args.agents,
        rule=args.rule,
        seed=args.seed,
        max_steps=args.max_steps,
        oracle=OracleConfig(miss_rate=args.miss_rate, false_positive_rate=args.false_positive_rate),
    )
    out = Path(args.out)
    try:
        metrics = run(
            episodes, backend, cfg, opts, out, record_first=args.record, vlm=vlm, perception=perception
        )
    finally:
        if vlm:
            vlm.close()
    keys = ("subtask_sr", "spl", "soft_spl", "episode_sr", "n_subtasks", "n_episodes")
    print(json.dumps({k: metrics[k] for k in keys}))
    print(f"results: {out / 'metrics.json'}, {out / 'subtasks.csv'}, pictures in {out / 'episodes'}")
    if vlm:
        share = metrics["vlm_decisions"]["answered_share"]
        answered = "n/a" if share is None else f"{share:.2f}"
        print(f"vlm: {metrics['run']['vlm']}; decisions answered: {answered}")
    return 0


def _backend(args, cfg):
    if args.backend == "habitat":
        from sim_harness.habitat_backend import HabitatBackend

        return HabitatBackend(cfg, args.scenes)
    from sim_harness.backend import BuiltinBackend

    return BuiltinBackend(cfg, args.scenes)


def _cmd_replay(args: argparse.Namespace) -> int:
    from sim_harness.recording import replay

    report = replay(args.recording)
    if report.problem is not None:
        print(f"replay refused: {report.problem}", file=sys.stderr)
        return 1
    if report.identical:
        print(f"replay identical: {report.steps} steps, every action and decision trace matched")
        return 0
    for m in report.mismatches:
        print(m, file=sys.stderr)
    print(f"replay differs after {report.steps} steps", file=sys.stderr)
    return 1


def _cmd_generate(args: argparse.Namespace) -> int:
    from sim_harness.generator import generate_episodes, generate_scene

    out = Path(args.out)
    (out / "scenes").mkdir(parents=True, exist_ok=True)
    per_scene = {}
    for k in range(args.scenes):
        seed = args.seed + k
        doc = generate_scene(seed)
        (out / "scenes" / f"{doc['name']}.scene.json.gz").write_bytes(
            gzip.compress(json.dumps(doc, separators=(",", ":")).encode(), mtime=0)
        )
        per_scene[doc["name"]] = generate_episodes(doc, seed, args.episodes_per_scene)
        print(f"generated {doc['name']}: {len(doc['objects'])} objects", file=sys.stderr)
    top = write_split(out / "episodes", args.split, per_scene)
    print(f"wrote {out / 'scenes'} and {top}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sim_harness", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run episodes and write metrics.json, subtasks.csv and pictures")
    r.add_argument("--episodes", default=str(BUNDLED_EPISODES), help="GOAT split file or content file")
    r.add_argument("--scenes", default=str(BUNDLED_SCENES), help="directory of scene bundles")
    r.add_argument("--agents", type=int, default=1, choices=(1, 2, 3))
    r.add_argument("--profile", default="sim_goat")
    r.add_argument("--out", default="out/sim")
    r.add_argument("--limit", type=int, default=None, help="run only the first K episodes")
    r.add_argument("--policy", default="anygoal", choices=("anygoal", "nearest_frontier"))
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--rule", default="paper", choices=("paper", "goat_code"), help="success rule")
    r.add_argument("--max-steps", type=int, default=None, help="per subtask (default: the profile's)")
    r.add_argument("--miss-rate", type=float, default=0.0, help="oracle perception: missed detections")
    r.add_argument("--false-positive-rate", type=float, default=0.0, help="oracle: wrong-object detections")
    r.add_argument("--no-memory", action="store_true", help="object memory off (the paper's behaviour)")
    r.add_argument("--record", action="store_true", help="record the first episode for parity replay")
    r.add_argument("--backend", default="builtin", choices=("builtin", "habitat"))
    r.add_argument(
        "--vlm",
        default=None,
        help="the frontier judge: 'sim[:key=value,...]' starts the SIMULATED VLM (sim_harness/sim_vlm.py), "
        "an http(s):// URL uses a real OpenAI-compatible server; default none (UCB only)",
    )
    r.add_argument(
        "--perception",
        default="oracle",
        choices=("oracle", "onnx"),
        help="oracle (instance masks) or onnx (the robot's models on rendered RGB; the profile's manifest)",
    )
    r.add_argument(
        "--distributed",
        action="store_true",
        help="one robot process per agent, talking only over ROS 2 DDS on loopback (edge/team)",
    )
    r.add_argument(
        "--pace-timeout", type=float, default=2.0, help="--distributed: longest wait for peers per step"
    )
    r.add_argument(
        "--join-timeout", type=float, default=60.0, help="--distributed: longest wait for peers per episode"
    )
    r.add_argument(
        "--realtime",
        action="store_true",
        help="--distributed: every robot on the wall clock at --fps (as real robots; no lockstep pacing)",
    )
    r.add_argument(
        "--fps", type=float, default=15.0, help="--distributed --realtime: camera frames per second"
    )
    r.add_argument(
        "--kill-after",
        type=float,
        default=None,
        help="--distributed: SIGKILL the last robot this long after joining",
    )
    r.add_argument(
        "--restart-after",
        type=float,
        default=None,
        help="--distributed: restart the killed robot after this long",
    )
    r.set_defaults(func=_cmd_run)
    rp = sub.add_parser(
        "replay", help="check a recording is whole, replay it through the runtime; exit 1 on any difference"
    )
    rp.add_argument("recording")
    rp.set_defaults(func=_cmd_replay)
    g = sub.add_parser("generate", help="generate procedural apartments and GOAT episodes")
    g.add_argument("--out", required=True)
    g.add_argument("--scenes", type=int, default=10)
    g.add_argument("--episodes-per-scene", type=int, default=3)
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--split", default="bundled")
    g.set_defaults(func=_cmd_generate)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, EpisodeError, SceneError, ValueError) as exc:
        print(f"sim_harness: {exc}", file=sys.stderr)
        return 2
