"""The robot process: an asyncio pipeline around the one agent step.

Stages, each working on the newest input (a one-slot Mailbox) so that none waits for another:

- intake: frames from the source, poses, goals and the e-stop as they arrive. Every arrival
  updates freshness (safety) and the recorder hooks.
- perception: in its own thread, at ``runtime.perception_hz`` (default ``map.update_hz``): the
  frame nearest each tick is taken the moment it arrives (``RateGate``), so no frame waits for a
  timer and a 15 fps camera is sampled every 7th or 8th frame at 2 Hz. The detector runs on
  every ``nav.detector_interval_steps``-th perceived frame of a goal (the first one included),
  as in the simulator harness.
- step: mapping, then the decision, for the newest perceived frame, in the core thread, at
  ``map.update_hz`` at most. The frame is paired with the pose at its stamp. Mapping and
  decision are timed separately but always run as a pair: the agent judges each motion by the
  next frame, so a frame mapped without a decision after a moving action would mark a phantom
  obstacle.
- act: the decision goes to the sink, unless safety holds the robot.

Supervisors on the loop: safety (hold on stale data or e-stop, resume when data returns), status
export, checkpoints every ``runtime.checkpoint_interval_s``, and the systemd watchdog, fed only
while mapping steps keep completing and no stage is stuck on one item.

Lockstep (the simulator, replays): each frame is carried through perception, step and act before
the next one is pulled, by the same stage code; nothing is dropped and time is the frames' own
(a ManualClock), so the actions are exactly those of the harness's direct run.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

from edge.config.schema import EdgeConfig
from edge.decision.actions import Action
from edge.decision.agent import Agent, StepResult
from edge.decision.goals import Goal
from edge.deferred import raw as raw_field
from edge.perception.interface import Perception, PerceptionInput, PerceptionOutput
from edge.runtime.checkpoint import Checkpointer, CheckpointRefused
from edge.runtime.clock import Clock, Pacer, RateGate, WallClock
from edge.runtime.core import CoreStep
from edge.runtime.errors import PoseError, SourceError, StartupError
from edge.runtime.goal_inbox import GoalInbox
from edge.runtime.goals import GoalManager
from edge.runtime.interfaces import (
    ActionCommand,
    ActionSink,
    CameraFrame,
    EStop,
    FrameSource,
    GoalError,
    GoalRequest,
    GoalSource,
    PerceptionRecord,
    PoseSample,
    PoseSource,
    RuntimeEvents,
    SafetyEvent,
    VLMAnswerRecord,
)
from edge.runtime.judges import RecordingJudge
from edge.runtime.lifelong import restore
from edge.runtime.mailbox import Mailbox
from edge.runtime.poses import PoseBuffer, posed
from edge.runtime.safety import Holds, SafetyMonitor, SafetyState
from edge.runtime.stats import StageStats
from edge.runtime.status import status_line, team_status, unhealthy
from edge.runtime.time_bases import TimeBaseCheck

log = logging.getLogger("edge.runtime")

STAGES = ("frames", "poses", "perception", "mapping", "decision", "act")


@dataclass
class _Perceived:
    frame: CameraFrame
    arrived: float
    gen: int | None
    goal: Goal | None
    detect: bool
    output: PerceptionOutput


@dataclass(frozen=True)
class RunSummary:
    reason: str
    frames: int
    decisions: int
    goals_finished: int
    status: dict


class Runtime:
    """One robot's runtime. ``submit`` (the goal API) is safe from any thread; everything else
    runs on the loop that awaits ``run``."""

    def __init__(
        self,
        cfg: EdgeConfig,
        source: FrameSource,
        sink: ActionSink,
        perception: Perception,
        *,
        pose_source: PoseSource | None = None,
        goal_sources: Sequence[GoalSource] = (),
        estop: EStop | None = None,
        events: Sequence[RuntimeEvents] = (),
        clock: Clock | None = None,
        lockstep: bool = False,
        judge=None,
        checkpointer: Checkpointer | None = None,
        notifier=None,
        signals: bool = False,
        team=None,
    ):
        """``team``: an ``edge.team.member.TeamMember`` (this robot's peers over DDS), or None."""
        self.cfg = cfg
        self.team = team
        self.rcfg = cfg.runtime
        self.source, self.sink, self.perception = source, sink, perception
        self.pose_source, self.goal_sources, self.estop = pose_source, list(goal_sources), estop
        self.events = list(events)
        self.clock = clock or WallClock()
        self.lockstep = lockstep
        self.checkpointer = checkpointer
        self.notifier = notifier
        self.signals = signals  # SIGTERM / SIGINT end the run cleanly (the process's main runtime)
        self.stats = {n: StageStats(n) for n in STAGES}
        self.latency = StageStats("frame_to_action")
        self.goals = GoalManager(cfg, lambda ev: self._emit("on_goal", ev), self.clock)
        self.inbox = GoalInbox(self.goals, cfg.goals.max_text_chars)
        # The heartbeat is a wall-clock watch on a live e-stop: a lockstep replay has none.
        heartbeat = cfg.ros.estop_heartbeat_s if estop is not None and not lockstep else 0.0
        self.safety = SafetyMonitor(self.rcfg.staleness_s, heartbeat)
        set_guard = getattr(sink, "set_guard", None)
        if set_guard is not None:  # the sink's own timer holds the robot, whatever the loop is doing
            set_guard(self._guard)
        self.poses = PoseBuffer(self.rcfg.pose_buffer_s, self.rcfg.pose_tolerance_s)
        self.period = 1.0 / cfg.map.update_hz
        self._judge = self._make_judge(judge)
        self._disabled: set[tuple[int, str]] = set()
        want_maps = any(type(e).on_map is not RuntimeEvents.on_map for e in self.events)
        self.core = CoreStep(cfg, self._judge, team, want_maps)  # the core thread's agent
        self._loop: asyncio.AbstractEventLoop | None = None
        self._loop_thread: int | None = None
        self._stop: asyncio.Event | None = None
        self._stop_reason = ""
        self._failure: BaseException | None = None
        self._frame_box: Mailbox | None = None
        self._perceived_box: Mailbox | None = None
        self._last_seq: int | None = None
        self._frames_in = 0
        self._decisions = 0
        self.holds = Holds(sink, lambda ev: self._emit("on_safety", ev), self.clock)
        self._interrupted = False
        self._stopping = False
        self._ready = False
        self._t0 = 0.0
        self._last_progress = 0.0
        self._watchdog_fed = 0
        self._watchdog_unhealthy = ""
        self._stamp = 0.0  # stamp of the frame being stepped (for judge records)
        # perception-side goal state (loop thread)
        self._perc_gen: int | None = None
        self._perc_goal: Goal | None = None
        self._perc_count = 0
        # core-thread state
        self._restored_seq: int | None = None
        self._restored = False  # the checkpoint folder was read: saving is allowed from here on
        self._time_bases = TimeBaseCheck(self.rcfg.startup_timeout_s)

    # --- public API ----------------------------------------------------------------------------

    @property
    def agent(self) -> Agent | None:
        """The one agent (built with the first frame); touched only on the core thread."""
        return self.core.agent

    def submit(self, raw: Any, source: str = "") -> GoalRequest:
        """Queue a goal from any thread; GoalError (logged, reported) when it is malformed. A goal
        submitted before ``run`` is queued (the restored checkpoint's goals go first)."""
        return self.inbox.submit(raw, source)

    def reject(self, reason: str, source: str, raw: Any = "") -> None:
        """Report a goal that could not even be read (a malformed image message), from any thread."""
        self.inbox.reject(reason, source, raw)

    def request_stop(self, reason: str = "stop requested") -> None:
        """Thread-safe; SIGTERM's handler. The run ends cleanly: STOP, zero twist, checkpoint."""
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        if threading.get_ident() == self._loop_thread:
            self._set_stop(reason)
        else:
            loop.call_soon_threadsafe(self._set_stop, reason)

    def status(self) -> dict[str, Any]:
        now = self.clock.now()
        cur = self.goals.current
        ck = self.checkpointer
        return {
            "uptime_s": round(now - self._t0, 3),
            "state": "holding" if self.holds.holding else ("running" if cur else "idle"),
            "hold_reason": self.holds.reason if self.holds.holding else "",
            "holds": self.holds.count,
            "goal": None
            if cur is None
            else {"describe": cur.request.describe(), "id": cur.request.goal_id, "gen": cur.gen},
            "queued_goals": len(self.goals.queue),
            "goals_finished": self.goals.finished,
            "frames": self._frames_in,
            "decisions": self._decisions,
            "stages": {n: s.summary() for n, s in self.stats.items()},
            "frame_to_action": self.latency.summary(),
            "superseded": {
                "frames": self._frame_box.dropped if self._frame_box else 0,
                "perceived": self._perceived_box.dropped if self._perceived_box else 0,
            },
            "checkpoint": None
            if ck is None
            else {
                "saves": ck.saves,
                "seq": ck.seq,
                "last_s": ck.last_duration_s,
                "restored": self._restored_seq,
            },
            "watchdog": {"fed": self._watchdog_fed, "unhealthy": self._watchdog_unhealthy},
            # peers (alive, goal index, tiles held, claim), refused messages by reason, bytes sent
            # by kind, the last peer events
            "team": None if self.team is None else team_status(self.team.status()),
        }

    def healthy(self) -> str:
        """'' while the pipeline makes progress; else why not (the watchdog is then not fed)."""
        return unhealthy(
            self.stats.values(), self.clock.now(), self.rcfg.progress_timeout_s, self._last_progress
        )

    # --- run -------------------------------------------------------------------------------

    async def run(self) -> RunSummary:
        self._loop = asyncio.get_running_loop()
        self._loop_thread = threading.get_ident()
        self.inbox.bind(self._loop)  # goals submitted before this went to the queue directly
        self._stop = asyncio.Event()
        self._frame_box, self._perceived_box = Mailbox("frames"), Mailbox("perceived")
        self._perc_exec = ThreadPoolExecutor(1, thread_name_prefix="edge-perception")
        self._core_exec = ThreadPoolExecutor(1, thread_name_prefix="edge-core")
        self._io_exec = ThreadPoolExecutor(1, thread_name_prefix="edge-io")
        self._t0 = self._last_progress = self.clock.now()
        tasks: list[asyncio.Task] = []
        if self.signals:
            for sig in (signal.SIGTERM, signal.SIGINT):
                self._loop.add_signal_handler(sig, self._set_stop, sig.name)
        try:
            self._restore()
            await self.source.start()
            if self.pose_source is not None:
                await self.pose_source.start()
            self.sink.hold("starting")
            tasks = [self._task(self._intake_frames(), "frames")]
            if self.pose_source is not None:
                tasks.append(self._task(self._intake_poses(), "poses"))
            tasks += [self._task(self._intake_goals(s), f"goals:{s.name}") for s in self.goal_sources]
            if self.estop is not None:
                tasks.append(self._task(self._watch_estop(), "estop"))
            if not self.lockstep:
                tasks += [
                    self._task(self._perception_stage(), "perception"),
                    self._task(self._step_stage(), "step"),
                    self._task(self._safety_task(), "safety"),
                ]
            tasks.append(self._task(self._startup_watch(), "startup"))
            tasks.append(self._task(self._status_task(), "status"))
            if self.checkpointer is not None:
                tasks.append(self._task(self._checkpoint_task(), "checkpoint"))
            if self.notifier is not None and self.notifier.watchdog_interval_s:
                tasks.append(self._task(self._watchdog_task(), "watchdog"))
            await self._stop.wait()
        finally:
            await self._shutdown(tasks)
        if self._failure is not None:
            raise self._failure
        return RunSummary(
            self._stop_reason, self._frames_in, self._decisions, self.goals.finished, self.status()
        )

    def _task(self, coro, name: str) -> asyncio.Task:
        async def guarded():
            try:
                await coro
            except asyncio.CancelledError:
                raise
            except StartupError as exc:
                self._fail(exc)
            except Exception as exc:
                log.exception("runtime task %s failed", name)
                self._fail(exc)

        return asyncio.get_running_loop().create_task(guarded(), name=f"edge-{name}")

    def _fail(self, exc: BaseException) -> None:
        if self._failure is None:
            self._failure = exc
        self._set_stop(f"failed: {exc}")

    def _set_stop(self, reason: str) -> None:
        if self._stop is not None and not self._stop.is_set():
            self._stop_reason = reason
            log.info("stopping: %s", reason)
            self._stop.set()

    # --- intake ----------------------------------------------------------------------------

    async def _intake_frames(self) -> None:
        st = self.stats["frames"]
        async for frame in self.source.frames():
            now = self.clock.now()
            if self._last_seq is not None and frame.seq <= self._last_seq:
                st.drop("out_of_order")
                continue
            self._last_seq = frame.seq
            self._frames_in += 1
            st.tick()
            if not self.safety.frame(now, frame.stamp):
                st.drop("stale_stamp")
            if frame.pose is not None:
                self._add_pose(frame.pose, now)
            self._emit("on_frame", frame)
            self._maybe_ready()
            if self.lockstep:
                p = await self._perceive(frame, now)
                if p is not None:
                    await self._step(p)
            else:
                self._frame_box.put((frame, now))
        self._set_stop("end of stream")

    def _add_pose(self, sample: PoseSample, now: float) -> None:
        if not self.poses.add(sample):
            self.stats["poses"].drop("duplicate_or_invalid")
            return
        self.stats["poses"].tick()
        self.safety.pose(now, sample.stamp)
        self._emit("on_pose", sample)
        self._maybe_ready()

    async def _intake_poses(self) -> None:
        async for sample in self.pose_source.poses():
            self._add_pose(sample, self.clock.now())

    async def _intake_goals(self, src: GoalSource) -> None:
        replayable = getattr(src, "replayable", False)
        base_dir = getattr(src, "base_dir", None)
        k = 0
        async for raw in src.goals():
            label = f"{src.name}#{k}"
            k += 1
            if replayable and label in self.goals.replayed:
                log.info("goal %s was delivered before the restart; not queued again", label)
                continue
            with contextlib.suppress(GoalError):  # logged and reported by the manager
                self.goals.submit(raw, label, base_dir, replayable)

    async def _watch_estop(self) -> None:
        engaged = None
        async for state in self.estop.states():
            now = self.clock.now()
            if state.heard:
                self.safety.estop_heard(now)
            if state.engaged != engaged:  # a repeated state is only a heartbeat
                engaged = state.engaged
                log.warning(
                    "e-stop %s%s",
                    "ENGAGED" if state.engaged else "released",
                    f": {state.reason}" * bool(state.reason),
                )
                self.safety.estop(state.engaged, state.reason)
                self._emit("on_safety", SafetyEvent("estop", state.reason, engaged=state.engaged, stamp=now))
            self._apply_safety(self.safety.evaluate(now))

    def _maybe_ready(self) -> None:
        if self._ready or self._frames_in == 0 or len(self.poses) == 0:
            return
        self._ready = True
        log.info("running: first frame and pose received from %s", self.source.name)
        if self.notifier is not None:
            self.notifier.ready("running")

    async def _startup_watch(self) -> None:
        timeout = self.rcfg.startup_timeout_s
        await self.clock.sleep_until(self._t0 + timeout)
        if self._frames_in == 0:
            raise SourceError(f"no camera: no frame from {self.source.name} within {timeout:g} s")
        if len(self.poses) == 0 and self.poses.newest is None:
            where = self.pose_source.name if self.pose_source is not None else "the frames (none attached)"
            raise PoseError(f"no pose from {where} within {timeout:g} s")

    # --- stages ----------------------------------------------------------------------------

    async def _perception_stage(self) -> None:
        gate = RateGate(self.rcfg.perception_hz or self.cfg.map.update_hz)
        while True:
            frame, arrived = await self._frame_box.get()
            if not gate.admit(arrived):
                self.stats["perception"].drop("rate")  # between ticks: a later frame is nearer
                continue
            p = await self._perceive(frame, arrived)
            if p is not None:
                self._perceived_box.put((p, self.clock.now()))

    async def _step_stage(self) -> None:
        gate = RateGate(self.cfg.map.update_hz)
        while True:
            p, ready = await self._perceived_box.get()
            if not gate.admit(ready):
                self.stats["mapping"].drop("rate")
                continue
            await self._step(p)

    async def _in(self, executor, stats: StageStats | None, fn: Callable, *args):
        if stats is not None:
            stats.begin(self.clock.now())
        t0 = time.perf_counter()
        try:
            return await asyncio.get_running_loop().run_in_executor(executor, fn, *args)
        finally:
            if stats is not None:
                stats.done((time.perf_counter() - t0) * 1e3)

    async def _perceive(self, frame: CameraFrame, arrived: float) -> _Perceived | None:
        st = self.stats["perception"]
        cur = self.goals.current
        gen = cur.gen if cur is not None else None
        if gen != self._perc_gen:
            self._perc_gen, self._perc_goal, self._perc_count = gen, None, 0
            if cur is not None:
                try:
                    self._perc_goal = await self._in(
                        self._perc_exec, st, self.perception.prepare_goal, cur.request.to_goal()
                    )
                except Exception as exc:
                    log.error("perception could not prepare goal %s: %s", cur.request.describe(), exc)
                    self.goals.finish(gen, f"failed: perception could not prepare the goal ({exc})")
                    return None
        if gen is None:
            detect, out = False, PerceptionOutput(goal_detections=None)
        else:
            detect = self._perc_count % self.cfg.nav.detector_interval_steps == 0
            self._perc_count += 1
            inp = PerceptionInput(raw_field(frame, "rgb"), frame.depth, frame.stamp, frame.instance)
            try:
                out = await self._in(
                    self._perc_exec, st, self.perception.perceive, inp, self._perc_goal, detect
                )
            except Exception as exc:
                st.drop("error")
                log.error("perception failed on frame %d: %s", frame.seq, exc)
                return None
        self._emit("on_perception", PerceptionRecord(frame.seq, frame.stamp, detect, out))
        return _Perceived(frame, arrived, gen, self._perc_goal, detect, out)

    async def _step(self, p: _Perceived) -> None:
        cur = self.goals.current
        gen = cur.gen if cur is not None else None
        st = self.stats["mapping"]
        if p.gen != gen:
            st.drop("goal_switched")
            return
        pose = self.poses.at(p.frame.stamp)
        if not self.lockstep:  # a simulation or replay pairs every frame with its own pose
            newest = self.poses.newest
            elapsed = self.clock.now() - self._t0
            self._time_bases.frame(elapsed, p.frame.stamp, pose is not None, newest and newest.stamp)
        if pose is None:
            st.drop("no_pose")
            return
        state = self.safety.evaluate(self.clock.now())
        self._apply_safety(state)
        decide = cur is not None and not state.hold
        budget = cur.budget(self.cfg) if cur is not None else None
        interrupted, self._interrupted = self._interrupted, False
        self._stamp = p.frame.stamp
        goal_id = cur.request.goal_id if cur is not None else ""
        st.begin(self.clock.now())
        try:
            out = await asyncio.get_running_loop().run_in_executor(
                self._core_exec,
                self.core.step,
                p.frame,
                posed(p.output, self.poses, st),  # an async result: the pose at its own frame's stamp
                p.goal,
                pose.pose,
                gen,
                budget,
                decide,
                interrupted,
                goal_id,
            )
        except Exception as exc:
            st.abort()
            if self.lockstep or isinstance(exc, StartupError):
                raise  # a simulation or replay must not go on past a failed step
            # Hold and go on: a transient fault passes; a persistent one stops mapping progress,
            # so the watchdog stops being fed and systemd restarts the service.
            st.drop("error")
            log.error("step on frame %d failed: %s: %s", p.frame.seq, type(exc).__name__, exc)
            self.sink.hold(f"step failed: {type(exc).__name__}")
            self._interrupted = True
            return
        st.done(out.mapping_ms)
        if out.decision_ms is not None:
            self.stats["decision"].done(out.decision_ms)
        self._last_progress = self.clock.now()
        if out.snapshot is not None:
            self._emit("on_map", out.snapshot)
        if out.result is not None:
            self._act(p, out.result, gen)

    def _act(self, p: _Perceived, res: StepResult, gen: int) -> None:
        st = self.stats["act"]
        if self.holds.holding or self._stopping:
            st.drop("held")
            self._interrupted = True
            return
        now = self.clock.now()
        self._decisions += 1
        cur = self.goals.current
        cmd = ActionCommand(
            action=res.action,
            status=res.status,
            seq=self._decisions,
            stamp=p.frame.stamp,
            frame_seq=p.frame.seq,
            goal_id=cur.request.goal_id if cur is not None else "",
            period_s=self.period,
            trace=res.trace,
            latency_s=now - p.arrived,
        )
        t0 = time.perf_counter()
        self.sink.send(cmd)
        st.done((time.perf_counter() - t0) * 1e3)
        self.latency.done(cmd.latency_s * 1e3)
        self._emit("on_action", cmd)
        if res.action == Action.STOP:
            self.goals.finish(gen, "stopped")
        elif res.action is None:
            self.goals.finish(gen, res.status)

    # --- safety ------------------------------------------------------------------------------

    def _guard(self) -> str:
        """Why the robot must not move now ('' when it may); any thread (the sink's timer)."""
        state = self.safety.evaluate(self.clock.now())
        return state.reason if state.hold else ""

    async def _safety_task(self) -> None:
        pacer = Pacer(self.clock, self.rcfg.safety_hz)
        while True:
            await pacer.wait()
            self._apply_safety(self.safety.evaluate(self.clock.now()))

    def _apply_safety(self, state: SafetyState) -> None:
        if self.holds.apply(state):
            self._interrupted = True

    # --- status, watchdog ------------------------------------------------------------------

    async def _status_task(self) -> None:
        pacer = Pacer(self.clock, self.rcfg.status_hz)
        while True:
            await pacer.wait()
            s = self.status()
            self._emit("on_status", s)
            if self.notifier is not None:
                self.notifier.status(status_line(s))

    async def _watchdog_task(self) -> None:
        pacer = Pacer(self.clock, 1.0 / self.notifier.watchdog_interval_s)
        while True:
            await pacer.wait()
            if not self._ready:  # until READY=1, systemd's start timeout applies, not the watchdog
                continue
            why = self.healthy()
            if why:
                if why != self._watchdog_unhealthy:
                    log.error("watchdog not fed: %s", why)
                self._watchdog_unhealthy = why
                continue
            self._watchdog_unhealthy = ""
            self.notifier.watchdog()
            self._watchdog_fed += 1

    # --- checkpoints -----------------------------------------------------------------------

    def _restore(self) -> None:
        """The lifelong state, read before anything is written (``edge/runtime/lifelong.py``)."""
        if self.checkpointer is None:
            return
        restored = restore(self.checkpointer, self.cfg, self.goals)
        if restored is not None:
            self.core.pending, self._restored_seq = restored.pending, restored.seq
        self._restored = True

    async def _checkpoint(self) -> None:
        loop = asyncio.get_running_loop()
        sections, progress = await loop.run_in_executor(self._core_exec, self.core.export)
        sections["goals"] = self.goals.export_state(progress)
        extra = {"clock": self.clock.now(), "decisions": self._decisions}
        await loop.run_in_executor(self._io_exec, self.checkpointer.save, sections, extra)

    async def _checkpoint_task(self) -> None:
        pacer = Pacer(self.clock, 1.0 / self.rcfg.checkpoint_interval_s)
        await pacer.wait()  # the first tick is now: nothing new to save yet
        while True:
            await pacer.wait()
            try:
                await self._checkpoint()
            except (OSError, CheckpointRefused) as exc:
                log.error("checkpoint failed (will retry next interval): %s", exc)

    # --- shutdown ----------------------------------------------------------------------------

    async def _shutdown(self, tasks: list[asyncio.Task]) -> None:
        self._stopping = True
        with contextlib.suppress(Exception):
            self.sink.close()  # STOP and zero twist first: the robot stands still from here on
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        loop = asyncio.get_running_loop()
        limit = self.rcfg.shutdown_timeout_s
        core_free = True
        try:  # the single core thread is free once the step in flight is done
            await asyncio.wait_for(loop.run_in_executor(self._core_exec, lambda: None), limit)
        except TimeoutError:
            core_free = False
            log.error("the step in flight did not finish within %.1f s", limit)
        for stop in (self.source.stop, getattr(self.pose_source, "stop", None)):
            if stop is not None:
                try:
                    await asyncio.wait_for(stop(), limit)
                except Exception as exc:
                    log.warning("stopping a source failed: %s", exc)
        if self.checkpointer is not None and self.checkpointer.locked:
            if core_free and self._restored:
                try:
                    await asyncio.wait_for(self._checkpoint(), limit)
                    log.info("final checkpoint written: %s", self.checkpointer.current)
                except Exception as exc:
                    log.error("final checkpoint failed: %s", exc)
            self.checkpointer.release()
        if self.notifier is not None:
            self.notifier.stopping()
        close = getattr(self._judge, "close", None)
        if close is not None:
            close()
        for ex in (self._perc_exec, self._core_exec, self._io_exec):
            ex.shutdown(wait=False, cancel_futures=True)
        if self.signals:
            for sig in (signal.SIGTERM, signal.SIGINT):
                loop.remove_signal_handler(sig)

    # --- helpers -----------------------------------------------------------------------------

    def _make_judge(self, judge):
        if judge is None and self.cfg.vlm.enabled:
            from edge.vlm.judge import VLMJudge

            judge = VLMJudge(self.cfg, seed=0)
        if judge is None:
            return None
        return RecordingJudge(judge, self._post_vlm, lambda: self._stamp)

    def _post_vlm(self, record: VLMAnswerRecord) -> None:
        loop = self._loop
        if loop is not None:
            loop.call_soon_threadsafe(self._emit, "on_vlm_answer", record)

    def _emit(self, hook: str, arg: Any) -> None:
        for ev in self.events:
            key = (id(ev), hook)
            if key in self._disabled:
                continue
            try:
                getattr(ev, hook)(arg)
            except Exception:
                log.exception("event hook %s.%s failed; disabled", type(ev).__name__, hook)
                self._disabled.add(key)
