"""``python -m sim_harness``: run GOAT-Bench episodes on the runtime, replay a recording, explain a run's
failures, generate scenes."""

from __future__ import annotations

import argparse
import gzip
import json
import sys
from pathlib import Path

from edge.config.loader import ConfigError
from sim_harness.episodes import EpisodeError, write_split
from sim_harness.metrics import json_safe
from sim_harness.paths import BUNDLED_EPISODES, BUNDLED_SCENES
from sim_harness.perception_models import DEFAULT_PRESET, PRESETS, RELEVANCE_MODES
from sim_harness.run_setup import select_episodes, setup_run
from sim_harness.scene import SceneError


def _cmd_run(args: argparse.Namespace) -> int:
    from sim_harness.serial import run

    if args.distributed:
        from sim_harness.distributed import cmd_run_distributed

        return cmd_run_distributed(args)
    if args.resume:
        if args.out is not None and Path(args.out) != Path(args.resume):
            print(
                f"sim_harness: --resume {args.resume} and --out {args.out} disagree; give one",
                file=sys.stderr,
            )
            return 2
        args.out = args.resume
    out = Path(args.out or "out/sim")
    shard = parse_shard(args.shard) if args.shard else None
    if args.workers < 1:
        print(f"sim_harness: --workers must be 1 or more, got {args.workers}", file=sys.stderr)
        return 2
    episodes = select_episodes(args)
    if not episodes:
        print(f"sim_harness: no episodes in {args.episodes}", file=sys.stderr)
        return 2
    info = {
        "episodes": str(args.episodes),
        "scenes": str(args.scenes),
        "profile": args.profile,
        "per_scene": args.per_scene,
        "backend": args.backend,
    }
    pool = None
    if shard is not None:
        from sim_harness.merge import shard_info

        info.update(shard_info(episodes, *shard))
        episodes = episodes[shard[0] :: shard[1]]  # may be empty: the shard still writes its (empty) results
    cfg, opts, backend, perception, vlm = setup_run(args)
    if vlm:
        print(f"VLM: {vlm.describe()['summary']} at {vlm.url}", file=sys.stderr)
    if args.workers > 1:
        from sim_harness.parallel import EpisodePool, episode_costs

        costs = episode_costs(episodes, Path(args.schedule_from)) if args.schedule_from else None
        pool = EpisodePool(worker_args(args), args.workers, costs)
        print(f"workers: {args.workers} processes", file=sys.stderr)
    shown = opts.perception if perception is None else perception
    print(f"perception: {shown.describe()['summary']}", file=sys.stderr)
    try:
        metrics = run(
            episodes,
            backend,
            cfg,
            opts,
            out,
            record_first=args.record,
            resume=bool(args.resume),
            info=info,
            perception=perception,
            vlm=vlm,
            pool=pool,
        )
    except KeyboardInterrupt:
        print(f"\ninterrupted: finished results are in {out}; continue with --resume {out}", file=sys.stderr)
        return 130
    finally:
        if vlm:
            vlm.close()
    keys = (
        "subtask_sr",
        "spl",
        "subtask_sr_goat_code",
        "spl_goat_code",
        "soft_spl",
        "dtg_at_stop",
        "dtg_at_end",
        "episode_sr",
        "false_stop_share",
        "budget_exhausted_share",
        "unreachable_share",
        "n_subtasks",
        "n_measured",
        "n_unreachable",
        "n_episodes",
        "n_errored_episodes",
    )
    line = {"perception": metrics["run"]["perception"]["short"], **{k: metrics.get(k) for k in keys}}
    print(json.dumps(json_safe(line)))
    print(f"results: {out / 'metrics.json'}, {out / 'subtasks.csv'}, pictures in {out / 'episodes'}")
    if vlm:
        share = metrics["vlm_decisions"]["answered_share"]
        answered = "n/a" if share is None else f"{share:.2f}"
        print(f"vlm: {metrics['run']['vlm']}; decisions answered: {answered}")
    if metrics["errors"]:
        print(
            f"sim_harness: {len(metrics['errors'])} episode(s) failed with an error "
            f"(see {out / 'errors.log'})",
            file=sys.stderr,
        )
        return 1
    return 0


def worker_args(args) -> dict:
    """The run's arguments as plain values: what a worker process gets to rebuild the run."""
    return {k: v for k, v in vars(args).items() if k != "func"}


def parse_shard(text: str) -> tuple[int, int]:
    """``i/n`` -> (i, n) with 0 <= i < n; a ValueError with one line otherwise."""
    head, sep, tail = text.partition("/")
    try:
        i, n = int(head), int(tail)
    except ValueError:
        i = n = -1
    if not sep or n < 1 or not 0 <= i < n:
        raise ValueError(f"--shard: expected i/n with 0 <= i < n (e.g. 0/4), got {text!r}")
    return i, n


def _cmd_merge(args: argparse.Namespace) -> int:
    from sim_harness.merge import MergeError, merge

    try:
        metrics = merge([Path(d) for d in args.dirs], Path(args.out))
    except MergeError as exc:
        print(f"sim_harness merge: {exc}", file=sys.stderr)
        return 2
    n_ep, n_sub, sr = metrics["n_episodes"], metrics["n_subtasks"], metrics.get("subtask_sr")
    print(f"merged {len(args.dirs)} shards: {n_ep} episodes, {n_sub} subtasks, subtask SR {sr}")
    print(f"results: {Path(args.out) / 'metrics.json'}, {Path(args.out) / 'subtasks.csv'}")
    if metrics["errors"]:
        print(
            f"sim_harness merge: {len(metrics['errors'])} episode(s) had failed with an error",
            file=sys.stderr,
        )
    return 0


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
    from sim_harness.episodes import load_episodes
    from sim_harness.generator import generate_episodes, generate_scene

    if not 0.0 <= args.off_room <= 1.0:
        print(f"sim_harness: --off-room must be in [0, 1], got {args.off_room}", file=sys.stderr)
        return 2
    out = Path(args.out)
    (out / "scenes").mkdir(parents=True, exist_ok=True)
    per_scene = {}
    for k in range(args.scenes):
        seed = args.seed + k
        doc = generate_scene(seed, style=args.style, off_room=args.off_room)
        (out / "scenes" / f"{doc['name']}.scene.json.gz").write_bytes(
            gzip.compress(json.dumps(doc, separators=(",", ":")).encode(), mtime=0)
        )
        per_scene[doc["name"]] = generate_episodes(
            doc, seed, args.episodes_per_scene, view_points=args.view_points
        )
        print(f"generated {doc['name']}: {len(doc['objects'])} objects", file=sys.stderr)
    top = write_split(out / "episodes", args.split, per_scene)
    eps = load_episodes(top) if per_scene else []
    print(
        f"wrote {out / 'scenes'} and {top}: {len(eps)} episodes, {sum(len(e.subtasks) for e in eps)} subtasks"
    )
    return 0


# sim_harness.generator's STYLES and VIEW_POINTS, without importing the generator here
STYLES = ("grid", "corridor", "office")
VIEW_POINTS = ("dense", "sparse")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sim_harness", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run episodes and write metrics.json, subtasks.csv and pictures")
    r.add_argument("--episodes", default=str(BUNDLED_EPISODES), help="GOAT split file or content file")
    r.add_argument("--scenes", default=str(BUNDLED_SCENES), help="directory of scene bundles")
    r.add_argument("--agents", type=int, default=1, choices=(1, 2, 3))
    r.add_argument("--profile", default="sim_goat")
    r.add_argument("--out", default=None, help="results directory (default out/sim)")
    r.add_argument(
        "--resume", metavar="DIR", default=None, help="continue a run in DIR: skip finished episodes"
    )
    r.add_argument("--limit", type=int, default=None, help="run only the first K episodes")
    r.add_argument(
        "--per-scene",
        type=int,
        default=None,
        help="only the first K episodes of every scene (a stratified subset)",
    )
    r.add_argument("--policy", default="anygoal", choices=("anygoal", "nearest_frontier"))
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--rule", default="paper", choices=("paper", "goat_code"), help="success rule")
    r.add_argument("--max-steps", type=int, default=None, help="per subtask (default: the profile's)")
    r.add_argument(
        "--perception-model",
        default=DEFAULT_PRESET,
        choices=tuple(PRESETS),
        help=f"simulated perception preset (default {DEFAULT_PRESET}; ideal is the ground-truth ORACLE)",
    )
    r.add_argument(
        "--perception-param",
        action="append",
        metavar="SECTION.KEY=VALUE",
        help="override one preset parameter, e.g. detector.recall_max=0.5 or noise.depth_sigma_k=0.01",
    )
    r.add_argument("--relevance", default=None, choices=RELEVANCE_MODES, help="value-map relevance source")
    r.add_argument("--miss-rate", type=float, default=None, help="ideal (oracle) only: missed detections")
    r.add_argument(
        "--false-positive-rate", type=float, default=None, help="ideal only: wrong-object detections"
    )
    r.add_argument("--no-memory", action="store_true", help="object memory off (the paper's behaviour)")
    r.add_argument("--record", action="store_true", help="record the first episode for parity replay")
    r.add_argument("--backend", default="builtin", choices=("builtin", "habitat"))
    r.add_argument(
        "--workers",
        type=int,
        default=1,
        help="run episodes in K worker processes (results identical to a serial run, in the same order)",
    )
    r.add_argument(
        "--schedule-from",
        metavar="DIR",
        default=None,
        help="--workers: hand out the episodes that took most steps in this earlier run's results first "
        "(default: those with most subtasks)",
    )
    r.add_argument(
        "--shard",
        metavar="I/N",
        default=None,
        help="run only episodes I, I+N, I+2N, ... of the selection (0 <= I < N); combine with 'merge'",
    )
    r.add_argument(
        "--vlm",
        default=None,
        help="the frontier judge: 'sim[:key=value,...]' starts the SIMULATED VLM (sim_harness/sim_vlm.py), "
        "an http(s):// URL uses a real OpenAI-compatible server; default none (UCB only)",
    )
    r.add_argument(
        "--perception",
        default="sim",
        choices=("sim", "onnx"),
        help="sim (the simulated model --perception-model picks) or onnx (the robot's models on rendered "
        "RGB; the profile's manifest)",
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
    from sim_harness.explain_cli import add_parser as add_explain

    add_explain(sub)
    m = sub.add_parser("merge", help="merge the result directories of --shard 0/N ... N-1/N into one run")
    m.add_argument("dirs", nargs="+", metavar="DIR", help="one result directory per shard")
    m.add_argument("--out", required=True, help="the merged results directory (must not hold results)")
    m.set_defaults(func=_cmd_merge)
    g = sub.add_parser("generate", help="generate procedural apartments and GOAT episodes")
    g.add_argument("--out", required=True)
    g.add_argument("--scenes", type=int, default=10)
    g.add_argument("--episodes-per-scene", type=int, default=3)
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--split", default="bundled")
    g.add_argument(
        "--style",
        default="grid",
        choices=STYLES,
        help="grid (the bundled style), corridor (a long hallway) or office (a 25 x 20 m office floor)",
    )
    g.add_argument(
        "--off-room",
        type=float,
        default=0.15,
        metavar="SHARE",
        help="share of objects placed in a room atypical for them (default 0.15; 0 for the bundled set "
        "and the earlier held-out sets)",
    )
    g.add_argument(
        "--view-points",
        default="dense",
        choices=VIEW_POINTS,
        help="dense (GOAT-like: every navigable cell within 1 m in sight, 0.25 m apart) or sparse (the "
        "bundled set's ~12 per object)",
    )
    g.set_defaults(func=_cmd_generate)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, EpisodeError, SceneError, ValueError, OSError) as exc:
        print(f"sim_harness: {exc}", file=sys.stderr)
        return 2
