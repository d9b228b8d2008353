"""The built-in simulator as the runtime's frame source and action sink: ``edge run --source sim``
(``edge_run.py``) closes the loop through the very pipeline the robot runs, on ``runner.EpisodeSim``
(the harness's own bookkeeping of goals, success, steps and paths, and its perception). It lives in
the harness: edge never imports the simulator.

Lockstep (default): the simulator's clock is the runtime's clock; a frame is rendered, carried
through perception, mapping, decision and the sink, and only then is the next one rendered. The
actions are then exactly those of the harness's direct run (``tests/test_runtime_sim.py``).
Real time (``--realtime``): frames at ``fps`` on the wall clock from a render thread, actions
applied as they come; timing decides which frames are used, as on the robot.
"""

from __future__ import annotations

import asyncio
import time
import traceback
from collections import deque
from collections.abc import AsyncIterator, Callable, Sequence

import numpy as np

from edge.config.schema import EdgeConfig
from edge.decision.agent import Observation, StepResult
from edge.decision.goals import Goal
from edge.deferred import raw
from edge.mapping.frame import intrinsics_from_config
from edge.runtime.clock import Clock, ManualClock, WallClock
from edge.runtime.errors import StartupError
from edge.runtime.interfaces import (
    ActionCommand,
    CameraFrame,
    GoalRequest,
    PerceptionRecord,
    PoseSample,
    RuntimeEvents,
)
from edge.runtime.pipeline import Runtime
from sim_harness.runner import EpisodeLog, EpisodeSim, RunOptions, one_line
from sim_harness.sim_perception import SimFrame


class _PosedPerception:
    """The simulated perception behind the runtime: the pipeline hands it plain camera inputs, and
    this adds the true pose each frame was rendered from (looked up by stamp), which a simulated
    detector needs to decide what the camera could see; the decision layer never gets it."""

    def __init__(self, inner, poses: dict[float, object]):
        self.inner, self.poses = inner, poses

    def prepare_goal(self, goal: Goal) -> Goal:
        return self.inner.prepare_goal(goal)

    def perceive(self, inp, goal: Goal, detect: bool):
        frame = SimFrame(raw(inp, "rgb"), inp.depth, inp.stamp, inp.instance, pose=self.poses.get(inp.stamp))
        return self.inner.perceive(frame, goal, detect)

    def __getattr__(self, name: str):
        return getattr(self.inner, name)


class _TeamView:
    """What the harness's run log reads of a team, for the runtime's one agent."""

    def __init__(self, agent, judged: list[dict]):
        self.agents = [agent]
        self.judged = [judged]


class SimEpisodeIO(RuntimeEvents):
    """One episode: frames (each carrying its pose), the episode's goals, and the action sink.

    With an ``observer`` (the harness's ``decision_log.RunLog``) it also hands the harness's run log
    what the harness loop hands it (subtask starts, each decision with the observation it was made
    on and the judge's answers), so ``edge run --source sim`` writes the same logs and feeds the
    simulated VLM its ground truth; it must then be one of the runtime's event hooks.
    """

    name = "sim"

    def __init__(self, sim: EpisodeSim, clock: Clock, lockstep: bool = True, fps: float = 15.0):
        self.sim = sim
        self.clock = clock
        self.lockstep = lockstep
        self.fps = fps
        self.submit: Callable[[GoalRequest], object] | None = None  # the runtime's goal API
        self.intrinsics = getattr(sim.backend, "intr", None) or intrinsics_from_config(sim.cfg)
        self.holds = 0
        self.render_cpu_s = 0.0  # CPU the render thread spent (the bench subtracts it)
        self._ended = False
        self._sent = False
        self._commands: deque[ActionCommand] = deque()
        self._cache: tuple | None = None
        self.observer = None
        self.on_subtask: Callable | None = None  # called with each subtask's outcome as it ends
        self.agent_of = None  # () -> the runtime's Agent
        self.judge = None  # a LoggedJudge, whose records go to the observer
        self._perceived: dict[int, PerceptionRecord] = {}
        self.poses: dict[float, object] = {}  # stamp -> the pose a frame was rendered from (recent)

    def on_perception(self, record: PerceptionRecord) -> None:
        if self.observer is not None:
            self._perceived = {record.frame_seq: record}

    @property
    def perception(self) -> _PosedPerception:
        """The episode's perception as the runtime must call it (with the rendered poses)."""
        return _PosedPerception(self.sim.perception, self.poses)

    async def start(self) -> None:
        if self.submit is None:
            raise RuntimeError("SimEpisodeIO.submit must be bound to the runtime's goal API")

    async def stop(self) -> None:
        pass

    async def frames(self) -> AsyncIterator[CameraFrame]:
        sim = self.sim
        seq = 0
        for subtask in sim.episode.subtasks:
            goal = sim.begin(subtask)
            if self.observer is not None:
                self.observer.begin_subtask(sim, subtask)
            self.submit(self._request(goal, subtask.index))
            self._ended = False
            next_t = self.clock.now()
            while not self._ended:
                if self.lockstep:
                    self.clock.set(sim.stamp)
                    self._sent = False
                    yield self._render(seq, sim.stamp)
                    if not self._sent:
                        raise RuntimeError(f"lockstep simulation: no decision for frame {seq}")
                else:
                    frame = await asyncio.to_thread(self._realtime_frame, seq)
                    if frame is not None:
                        yield frame
                    next_t = max(next_t + 1.0 / self.fps, self.clock.now())
                    await self.clock.sleep_until(next_t)
                seq += 1
            outcome = sim.end()
            if self.observer is not None and hasattr(self.observer, "end_subtask"):
                self.observer.end_subtask(sim, outcome)
            if self.on_subtask is not None:
                self.on_subtask(outcome)

    def _request(self, goal: Goal, index: int) -> GoalRequest:
        ep = self.sim.episode
        return GoalRequest(
            kind=goal.modality,
            name=goal.category,
            text=goal.text,
            image=goal.image,
            goal_id=f"{ep.episode_id}/{index}",
            max_steps=self.sim.max_steps,
            preempt=True,  # the simulator decides when a subtask ends
            source=f"sim:{ep.scene_id}:{ep.episode_id}:{index}",
        )

    def _render(self, seq: int, stamp: float) -> CameraFrame:
        b = self.sim.backend
        pose = b.pose(0)
        if self._cache is None or self._cache[0] != pose:
            self._cache = (pose, b.render(0))
        fr = self._cache[1]
        self.sim.truth_frames = [fr]  # ground truth for the run log (funnel.jsonl), never the runtime
        self.poses[stamp] = pose
        while len(self.poses) > 64:
            del self.poses[next(iter(self.poses))]
        noise = self.sim.noise  # the same sensor noise as the harness loop (off unless a preset asks)
        return CameraFrame(
            rgb=raw(fr, "rgb"),  # lazy colour stays lazy: cast only where the runtime reads it
            depth=fr.depth if noise is None else noise.depth(fr.depth),
            stamp=stamp,
            intrinsics=self.intrinsics,
            seq=seq,
            pose=PoseSample(pose if noise is None else noise.estimates[0], stamp),
            instance=fr.instance,
        )

    def _realtime_frame(self, seq: int) -> CameraFrame | None:
        t0 = time.thread_time()
        try:
            while self._commands and not self._ended:
                self._apply(self._commands.popleft())
            return None if self._ended else self._render(seq, self.clock.now())
        finally:
            self.render_cpu_s += time.thread_time() - t0

    def _apply(self, cmd: ActionCommand) -> None:
        result = StepResult(cmd.action, cmd.status, None, cmd.trace)
        if self.observer is not None:
            self._observe(cmd, result)
        self._ended = self.sim.apply([result])

    def _observe(self, cmd: ActionCommand, result: StepResult) -> None:
        rec = self._perceived.get(cmd.frame_seq)
        out = None if rec is None else rec.output
        obs = Observation(
            depth=np.zeros((1, 1), np.float32),  # the run log reads only the pose and the detections
            pose=self.sim.backend.pose(0),
            stamp=cmd.stamp,
            goal_detections=None if out is None else out.goal_detections,
        )
        judged = self.judge.take() if self.judge is not None else []
        self.observer.step(self.sim, _TeamView(self.agent_of(), judged), [obs], [result])

    # --- ActionSink ----------------------------------------------------------------------------

    def send(self, command: ActionCommand) -> None:
        if self.lockstep:
            self._sent = True
            self._apply(command)
        else:
            self._commands.append(command)

    def hold(self, reason: str) -> None:
        self.holds += 1  # a simulated robot has no velocity to zero

    def close(self) -> None:
        pass


def run_episode(
    episode,
    backend,
    cfg: EdgeConfig,
    opts: RunOptions,
    recorder=None,
    perception=None,
    *,
    observer=None,
    events: Sequence[RuntimeEvents] = (),
    realtime: bool = False,
    fps: float = 15.0,
    checkpointer=None,
    notifier=None,
    signals: bool = False,
    on_end: Callable[[str], object] | None = None,
    on_subtask: Callable | None = None,
    record_errors: bool = False,
    team=None,
) -> EpisodeLog:
    """``sim_harness.runner.run_episode`` through the runtime (``serial.run`` takes it, with
    the same ``on_subtask`` and ``record_errors``). ``on_end`` gets why the runtime stopped ("end
    of stream", "SIGTERM", ...). ``team``: this robot's ``edge.team.member.TeamMember``
    (``sim_harness run --distributed``: one process per robot)."""
    if recorder is not None:
        raise ValueError(
            "the runtime records through its event hooks (edge run --record), not the harness recorder"
        )
    if opts.agents != 1:
        raise ValueError(
            f"edge run drives one robot, got agents={opts.agents}; a team is one process per robot "
            "(the in-process team: python -m sim_harness run --agents N)"
        )
    sim = EpisodeSim(episode, backend, cfg, opts, perception)
    clock = WallClock() if realtime else ManualClock(sim.stamp)
    io = SimEpisodeIO(sim, clock, lockstep=not realtime, fps=fps)
    io.on_subtask = on_subtask
    judge = None
    if cfg.vlm.enabled:
        from edge.vlm.judge import VLMJudge
        from sim_harness.judge_record import LoggedJudge

        judge = LoggedJudge(VLMJudge(cfg, seed=0))
    if observer is not None:
        io.observer, io.judge = observer, judge
        events = (*events, io)
    rt = Runtime(
        cfg,
        io,
        io,
        io.perception,
        clock=clock,
        lockstep=not realtime,
        events=events,
        judge=judge,
        checkpointer=checkpointer,
        notifier=notifier,
        signals=signals,
        team=team,
    )
    io.submit = rt.submit
    io.agent_of = lambda: rt.agent
    try:
        summary = asyncio.run(rt.run())
    except Exception as exc:
        if not record_errors or isinstance(exc, StartupError):
            raise  # a start-up failure (checkpoint folder, models) ends the run with its exit code
        sim.log.error, sim.log.trace = one_line(exc), traceback.format_exc()
        for o in sim.abort(sim.log.error):
            if on_subtask is not None:
                on_subtask(o)
    else:
        if on_end is not None:
            on_end(summary.reason)
    if rt.agent is not None:
        sim.log.maps = [rt.agent.mapper]  # the episode picture draws the explored map beneath
    return sim.log
