"""``edge run``: build the runtime from the command line (sources, sink, perception, goals,
checkpoints, systemd notifier), run it, and turn start-up failures into one line and an exit code
(``edge/runtime/errors.py``)."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import os
import sys
import threading
from functools import partial
from pathlib import Path

from edge.config.loader import load
from edge.config.schema import EdgeConfig
from edge.runtime.checkpoint import Checkpointer
from edge.runtime.clock import WallClock
from edge.runtime.errors import (
    EXIT_OK,
    CheckpointStorageError,
    MiddlewareError,
    RecordingDamaged,
    SourceError,
    StartupError,
)
from edge.runtime.goals import ScriptedGoalSource
from edge.runtime.interfaces import ActionCommand, GoalError, RobotIO, RuntimeEvents, parse_goal
from edge.runtime.perception import build_robot_perception
from edge.runtime.pipeline import Runtime

log = logging.getLogger("edge.runtime")

SOURCES = ("realsense", "playback", "ros", "sim")


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--profile", default=None, help="profile name or YAML (default: go1; sim_goat with --source sim)"
    )
    p.add_argument("--source", default="realsense", choices=SOURCES)
    p.add_argument("--recording", default=None, help="librealsense .db3 recording (--source playback)")
    p.add_argument("--goals", default=None, help="goals file (YAML list) for a scripted run")
    p.add_argument(
        "--checkpoint-dir", default=None, help="lifelong checkpoints (default: runtime.checkpoint_dir)"
    )
    p.add_argument("--no-checkpoint", action="store_true", help="neither restore nor write checkpoints")
    p.add_argument(
        "--fresh-map",
        action="store_true",
        help="start an empty lifelong map: the old checkpoint files are moved aside (*.fresh-<time>)",
    )
    p.add_argument(
        "--checkpoint-interval", type=float, default=None, help="seconds (runtime.checkpoint_interval_s)"
    )
    p.add_argument("--record", default=None, help="record inputs and decisions to this MCAP file")
    p.add_argument("--no-ros", action="store_true", help="no ROS 2 node: actions are only logged")
    p.add_argument("--pose-topic", default=None, help="PoseStamped or Odometry topic (default: the node's)")
    p.add_argument("--robot", default=None, help="robot name (the paper's /vicon/<robot>/... topics)")
    p.add_argument(
        "--log-level",
        default=None,
        choices=("DEBUG", "INFO", "WARNING", "ERROR"),
        help="default: INFO (sim: WARNING)",
    )
    sim = p.add_argument_group("simulator (--source sim)")
    sim.add_argument("--episodes", default=None, help="GOAT split or content file (default: the bundled set)")
    sim.add_argument("--scenes", default=None, help="directory of scene bundles (default: the bundled ones)")
    sim.add_argument("--limit", type=int, default=None, help="run only the first K episodes")
    sim.add_argument("--out", default="out/run_sim", help="metrics.json, subtasks.csv and pictures")
    sim.add_argument("--max-steps", type=int, default=None, help="per subtask (default: the profile's)")
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument("--rule", default="paper", choices=("paper", "goat_code"))
    sim.add_argument("--realtime", action="store_true", help="wall clock, free-running stages (not lockstep)")
    sim.add_argument("--fps", type=float, default=15.0, help="camera rate with --realtime")


def main_run(args: argparse.Namespace) -> int:
    logging.basicConfig(
        level=args.log_level or ("WARNING" if args.source == "sim" else "INFO"),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    cfg = load(args.profile or ("sim_goat" if args.source == "sim" else "go1"))
    cfg = _with_overrides(cfg, args)
    try:
        if args.source == "sim":
            return _run_sim(cfg, args)
        return _run_robot(cfg, args)
    except StartupError as exc:
        print(f"edge run: {exc}", file=sys.stderr)
        return exc.exit_code


def _with_overrides(cfg: EdgeConfig, args) -> EdgeConfig:
    from edge.config.loader import apply_overrides

    over = {}
    if args.checkpoint_interval is not None:
        over["checkpoint_interval_s"] = args.checkpoint_interval
    if args.no_checkpoint:
        over["checkpoints"] = False
    return apply_overrides(cfg, {"runtime": over}, "the command line") if over else cfg


def checkpoint_dir(cfg: EdgeConfig, override: str | None) -> Path:
    """--checkpoint-dir, else runtime.checkpoint_dir, else $STATE_DIRECTORY (systemd's
    StateDirectory=), else ~/.local/state/anygoal-edge."""
    chosen = override or cfg.runtime.checkpoint_dir or os.environ.get("STATE_DIRECTORY", "").split(":")[0]
    return Path(chosen or "~/.local/state/anygoal-edge").expanduser()


def _events(cfg: EdgeConfig, args) -> list[RuntimeEvents]:
    if not args.record:
        return []
    try:
        from edge.runtime.recording_mcap import McapRecorder
    except ImportError as exc:
        raise MiddlewareError(f"--record needs the MCAP recorder (rosbags): {exc}") from None
    return [McapRecorder(args.record, cfg)]


def usable_checkpoint_root(root: Path) -> None:
    """The simulator keeps one checkpoint folder per episode under ``root``: fail at start (exit 6)
    when it cannot be created or written, not as an error inside every episode."""
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CheckpointStorageError(
            f"checkpoint dir {str(root)!r} cannot be created: {exc.strerror or exc}"
        ) from None
    if not root.is_dir() or not os.access(root, os.W_OK | os.X_OK):
        raise CheckpointStorageError(f"checkpoint dir {str(root)!r} is not a writable folder")


class LogSink:
    """Where no ROS node runs (--no-ros): decisions are only logged; nothing moves."""

    name = "log"

    def send(self, command: ActionCommand) -> None:
        log.info(
            "action %s (%s) frame %d",
            command.action.name if command.action else None,
            command.status,
            command.frame_seq,
        )

    def hold(self, reason: str) -> None:
        log.info("hold: %s", reason)

    def close(self) -> None:
        log.info("STOP (shutdown)")


class _Submitter:
    """The runtime's goal API, handed to the ROS node before the runtime exists: goals that arrive
    before it does are checked at once (a malformed one is refused with its reason) and queued, in
    order, then handed over by ``attach``; their 'accepted' events go out then."""

    def __init__(self, cfg: EdgeConfig):
        self.cfg = cfg
        self.runtime: Runtime | None = None
        self._early: list[tuple[str, object, str]] = []  # ("goal", request, source) / ("reject", why, source)
        self._lock = threading.Lock()

    def submit(self, raw, source: str = ""):
        with self._lock:
            if self.runtime is None:
                try:
                    req = parse_goal(raw, source, max_text_chars=self.cfg.goals.max_text_chars)
                except GoalError as exc:
                    self._early.append(("reject", exc.reason, source))
                    raise
                self._early.append(("goal", req, source))
                return req
        return self.runtime.submit(raw, source)

    def reject(self, reason: str, source: str, raw=""):
        with self._lock:
            if self.runtime is None:
                self._early.append(("reject", reason, source))
                return
        self.runtime.reject(reason, source, raw)

    def attach(self, runtime: Runtime) -> None:
        with self._lock:  # in arrival order: a goal arriving now waits behind the early ones
            for kind, what, source in self._early:
                if kind == "reject":
                    runtime.reject(what, source)
                    continue
                with contextlib.suppress(GoalError):  # a full queue: rejected with the reason
                    runtime.submit(what, source)
            self._early = []
            self.runtime = runtime


def _open_team(cfg: EdgeConfig, args):
    """With ``team.enabled``: this robot's end of the team over ROS 2 DDS (edge/team; README, "Team"),
    on a node of its own; None for a lone robot."""
    if not cfg.team.enabled:
        return None
    if args.no_ros:
        raise MiddlewareError("team.enabled: the team talks over ROS 2 DDS; it cannot run with --no-ros")
    try:
        from edge.ros.team_transport import RosTransport
        from edge.team.member import TeamMember
    except ImportError as exc:
        raise MiddlewareError(f"team.enabled: ROS 2 is unavailable ({exc}); install 'ros'") from None
    member = TeamMember(cfg, RosTransport(cfg))
    log.info("team: robot %s, peers %s, frame %s", member.robot, cfg.team.peers or "(any)", cfg.team.frame)
    return member


def _run_robot(cfg: EdgeConfig, args) -> int:
    from edge.service.sdnotify import SdNotifier

    clock = WallClock()
    goal_sources = [ScriptedGoalSource(args.goals, clock)] if args.goals else []
    perception = build_robot_perception(cfg)
    if args.source == "playback" and not args.recording:
        raise SourceError("--source playback needs --recording FILE.db3")
    if args.source == "ros" and args.no_ros:
        raise SourceError("--source ros reads the camera from ROS topics: it cannot run with --no-ros")
    source = None
    if args.source != "ros":
        try:
            from edge.runtime.sources.realsense import RealSenseSource
        except ImportError as exc:
            raise SourceError(f"no camera: the RealSense source is unavailable ({exc})") from None
        if args.source == "playback":  # at the recorded rate, as the camera delivered it
            source = RealSenseSource(cfg, recording=args.recording, real_time=True)
        else:
            source = RealSenseSource(cfg)
    submitter = _Submitter(cfg)
    io = RobotIO(sink=LogSink())
    if not args.no_ros:
        try:
            from edge.runtime.ros import open_ros
        except ImportError as exc:
            raise MiddlewareError(
                f"ROS 2 is unavailable ({exc}); install the 'ros' extra or use --no-ros"
            ) from None
        options = {"pose_topic": args.pose_topic, "pose_type": None, "robot": args.robot}
        if args.source == "ros":
            options["camera"] = "ros"
        io = open_ros(cfg, submitter, options)
    if source is None:
        source = io.frame_source
        if source is None:
            raise SourceError("no camera: the ROS node provides no camera topics")
    team = _open_team(cfg, args)
    events = [*io.events, *_events(cfg, args)]
    checkpointer = None
    if cfg.runtime.checkpoints:
        checkpointer = Checkpointer(checkpoint_dir(cfg, args.checkpoint_dir), fresh=args.fresh_map)
    runtime = Runtime(
        cfg,
        source,
        io.sink or LogSink(),
        perception,
        pose_source=io.pose_source,
        goal_sources=[*goal_sources, *io.goal_sources],
        estop=io.estop,
        events=events,
        clock=clock,
        checkpointer=checkpointer,
        notifier=SdNotifier.from_env(),
        signals=True,
        team=team,
    )
    submitter.attach(runtime)
    try:
        summary = asyncio.run(runtime.run())
    finally:
        for ev in events:
            close = getattr(ev, "close", None)
            if close is not None:
                close()
        if io.close is not None:
            io.close()
        if team is not None:
            team.close()
    log.info(
        "run ended (%s): %d frames, %d decisions, %d goals finished",
        summary.reason,
        summary.frames,
        summary.decisions,
        summary.goals_finished,
    )
    bad, limit = getattr(source, "bad_frames", 0), cfg.playback.max_bad_frames
    if bad > limit:
        raise RecordingDamaged(
            f"{args.recording}: {bad} damaged frame(s) skipped, more than playback.max_bad_frames ({limit}); "
            f"the run went on to the end ({summary.frames} frames, {summary.decisions} decisions)"
        )
    return EXIT_OK


class Terminated(Exception):
    """SIGTERM/SIGINT during a simulated run: stop after this episode's clean shutdown."""


def _run_sim(cfg: EdgeConfig, args) -> int:
    from sim_harness.backend import BuiltinBackend
    from sim_harness.episodes import load_episodes
    from sim_harness.paths import BUNDLED_EPISODES, BUNDLED_SCENES
    from sim_harness.runner import RunOptions
    from sim_harness.serial import run

    episodes = load_episodes(args.episodes or str(BUNDLED_EPISODES))
    if args.limit is not None:
        episodes = episodes[: args.limit]
    if not episodes:
        raise SourceError(f"no episodes in {args.episodes or BUNDLED_EPISODES}")
    backend = BuiltinBackend(cfg, args.scenes or str(BUNDLED_SCENES))
    opts = RunOptions(agents=1, rule=args.rule, seed=args.seed, max_steps=args.max_steps)
    events = _events(cfg, args)
    ck_root = (
        checkpoint_dir(cfg, args.checkpoint_dir) if args.checkpoint_dir and cfg.runtime.checkpoints else None
    )
    if ck_root is not None:
        usable_checkpoint_root(ck_root)
    from edge.service.sdnotify import SdNotifier

    runner = partial(
        _sim_episode,
        events=events,
        realtime=args.realtime,
        fps=args.fps,
        ck_root=ck_root,
        fresh=args.fresh_map,
        notifier=SdNotifier.from_env(),
    )
    out = Path(args.out)
    info = {  # the same run description as the harness's, so the two metrics.json files compare
        "episodes": str(args.episodes or BUNDLED_EPISODES),
        "scenes": str(args.scenes or BUNDLED_SCENES),
        "profile": args.profile or "sim_goat",
        "per_scene": None,
        "backend": "builtin",
    }
    try:
        metrics = run(episodes, backend, cfg, opts, out, episode_runner=runner, info=info)
    except Terminated as exc:
        log.info("%s: stopped cleanly", exc)
        return EXIT_OK
    finally:
        for ev in events:
            close = getattr(ev, "close", None)
            if close is not None:
                close()
    keys = ("subtask_sr", "spl", "soft_spl", "episode_sr", "n_subtasks", "n_episodes")
    print(json.dumps({k: metrics[k] for k in keys}))
    print(f"results: {out / 'metrics.json'}, {out / 'subtasks.csv'}, pictures in {out / 'episodes'}")
    return EXIT_OK


def _sim_episode(
    episode,
    backend,
    cfg,
    opts,
    recorder=None,
    perception=None,
    *,
    observer=None,
    on_subtask=None,
    record_errors=False,
    events,
    realtime,
    fps,
    ck_root,
    fresh,
    notifier,
):
    from edge.runtime.sim import run_episode

    checkpointer = None
    if ck_root is not None:  # one folder per episode: a restart resumes this episode's own map
        checkpointer = Checkpointer(
            ck_root / f"{Path(episode.scene_id).name.split('.')[0]}_ep{episode.episode_id}", fresh=fresh
        )
    stopped = []
    log_ = run_episode(
        episode,
        backend,
        cfg,
        opts,
        recorder,
        perception,
        observer=observer,
        on_subtask=on_subtask,
        record_errors=record_errors,
        events=events,
        realtime=realtime,
        fps=fps,
        checkpointer=checkpointer,
        notifier=notifier,
        signals=True,
        on_end=stopped.append,
    )
    if stopped and stopped[0].startswith("SIG"):
        raise Terminated(stopped[0])
    return log_
