"""``edge run``: build the runtime from the command line (sources, sink, perception, goals,
checkpoints, systemd notifier), run it, and turn start-up failures into one line and an exit code
(``edge/runtime/errors.py``).

``--source sim`` is driven by the simulator harness, which edge never imports: an installed package
names its driver as the entry point ``sim`` of the group ``anygoal_edge.sources`` (this project's
pyproject.toml: ``sim_harness.edge_run:run_sim``); without one, ``edge run --source sim`` is one line
and exit 2."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import importlib.metadata
import logging
import os
import sys
import threading
from pathlib import Path

from edge.config.loader import load
from edge.config.paths import expand_home
from edge.config.schema import EdgeConfig
from edge.runtime.checkpoint import Checkpointer
from edge.runtime.clock import WallClock
from edge.runtime.errors import (
    EXIT_CONFIG,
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
SOURCE_DRIVERS = "anygoal_edge.sources"  # entry point group: name -> run(cfg, args) -> exit code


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
            driver = installed_driver("sim")
            if driver is None:
                print(
                    f"edge run: --source sim needs the simulator harness: no entry point 'sim' in the group "
                    f"{SOURCE_DRIVERS} is installed (pip install -e . or make installs it)",
                    file=sys.stderr,
                )
                return EXIT_CONFIG
            return driver(cfg, args)
        return _run_robot(cfg, args)
    except StartupError as exc:
        print(f"edge run: {exc}", file=sys.stderr)
        return exc.exit_code


def installed_driver(name: str):
    """The ``run(cfg, args) -> exit code`` an installed package registers for ``--source NAME`` (the
    entry point ``NAME`` of the group ``anygoal_edge.sources``), or None where none does."""
    found = list(importlib.metadata.entry_points(group=SOURCE_DRIVERS, name=name))
    return found[0].load() if found else None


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
    state = os.environ.get("STATE_DIRECTORY", "").split(":")[0]
    chosen, what = next(
        (
            (v, w)
            for v, w in (
                (override, "--checkpoint-dir"),
                (cfg.runtime.checkpoint_dir, "runtime.checkpoint_dir"),
                (state, "$STATE_DIRECTORY"),
            )
            if v
        ),
        ("~/.local/state/anygoal-edge", "the default checkpoint dir"),
    )
    try:
        return expand_home(chosen, what)
    except ValueError as exc:
        raise CheckpointStorageError(str(exc)) from None


def record_events(cfg: EdgeConfig, args) -> list[RuntimeEvents]:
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
    """With ``team.enabled``: this robot's end of the team over ROS 2 DDS (edge/team; docs/team.md),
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
    events = [*io.events, *record_events(cfg, args)]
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
