"""One GOAT-Bench episode: the runtime's agents drive a simulator backend; each subtask is measured.

A subtask ends at the first accepted STOP of any agent (in the fixed agent order) or when the
step budget is spent; success is judged where the stopping agent stands. The measured agent is
the one the rule designates: the stopper, or agent 0 when the budget ran out (never the agent
that happens to be closest, which would flatter teams). Its own start distance, path and DTG
are reported; ``team_path_m`` sums every agent's path. A failed STOP records whether another
agent met the success rule at that moment (``peer_at_goal``) and what the stopper stood by.

A run of many episodes (files, resume, workers) is ``serial.py``'s, above this module; nothing here
imports it.
"""

from __future__ import annotations

import dataclasses
import math
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from edge.config.schema import EdgeConfig
from edge.decision.actions import Action
from edge.decision.agent import Observation, StepResult
from edge.decision.goals import Goal
from edge.deferred import raw
from sim_harness.backend import Backend
from sim_harness.episodes import Episode, Subtask
from sim_harness.metrics import SubtaskOutcome
from sim_harness.oracle import OraclePerception
from sim_harness.perception_models import DEFAULT_PRESET, PRESETS, Preset
from sim_harness.recording import Recorder
from sim_harness.sensor_noise import NoiseProcess
from sim_harness.sim_perception import SimFrame, SimulatedPerception, episode_seed
from sim_harness.team import Team

RULES = ("paper", "goat_code")
GOAT_CODE_SUCCESS_M = 0.25


@dataclass(frozen=True)
class RunOptions:
    agents: int = 1
    rule: str = "paper"
    seed: int = 0
    max_steps: int | None = None  # per subtask; None: the profile's nav.max_steps
    perception: Preset = field(default_factory=lambda: PRESETS[DEFAULT_PRESET])

    def __post_init__(self) -> None:
        if self.rule not in RULES:
            raise ValueError(f"success rule must be one of {', '.join(RULES)}, got {self.rule!r}")


@dataclass
class EpisodeLog:
    episode: Episode
    paths: list[list[tuple[float, float]]]
    stops: list[tuple[float, float, bool, int]]  # x, y, success, subtask index
    outcomes: list[SubtaskOutcome]
    error: str = ""  # one line; the full traceback is in ``trace``
    trace: str = ""
    maps: list = field(default_factory=list)  # the agents' mappers, for the picture of the explored area


def goal_for(subtask: Subtask, backend: Backend) -> Goal:
    target = subtask.target
    if subtask.modality == "description":
        return Goal("description", subtask.category, text=target.lang_desc)
    if subtask.modality == "image":
        return Goal(
            "image", subtask.category, image=backend.image_goal(target.image_goals[subtask.image_index])
        )
    return Goal("object", subtask.category)


def build_perception(preset: Preset, cfg: EdgeConfig, seed: int, objects: bool):
    if preset.is_oracle:
        return OraclePerception(preset.perception, seed=seed, objects=objects)
    return SimulatedPerception(preset, cfg, seed=seed, objects=objects)


def one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


class EpisodeSim:
    """The simulator's side of one episode: the world, perception, sensor noise, the clock and
    the bookkeeping of each subtask (start distance, path, success, outcome).

    The harness loop below and the runtime's simulator source drive this same object, so both
    judge success, count steps and measure paths identically. Per subtask: ``begin`` -> (``observe``
    -> the team decides -> ``apply``) until ``apply`` says the subtask ended -> ``end``; after an
    exception, ``abort`` closes the episode's remaining subtasks as errors.
    """

    def __init__(
        self, episode: Episode, backend: Backend, cfg: EdgeConfig, opts: RunOptions, perception=None
    ):
        self.episode, self.backend, self.cfg, self.opts = episode, backend, cfg, opts
        poses = backend.load(episode, opts.agents)
        seed = episode_seed(opts.seed, episode.scene_id, episode.episode_id)
        self.perception = perception or build_perception(opts.perception, cfg, seed, cfg.memory.enabled)
        noise = opts.perception.noise
        self.noise = NoiseProcess(noise, seed, poses) if noise.enabled else None
        self.max_steps = opts.max_steps or cfg.nav.max_steps
        self.dt = 1.0 / cfg.map.update_hz
        self.stamp = 0.0
        self.log = EpisodeLog(episode, [[(p.x, p.y)] for p in poses], [], [])
        self._subtask: Subtask | None = None
        self._goal: Goal | None = None
        self._field = None
        # The last frames rendered, one per agent: ground truth (instance ids) for the run log only.
        self.truth_frames: list = []

    @property
    def n_agents(self) -> int:
        return self.opts.agents

    @property
    def ticks(self) -> int:
        """Decisions taken in this subtask so far (the simulator's clock, in steps)."""
        return self._t

    def begin(self, subtask: Subtask) -> Goal:
        """Start a subtask: the goal the agents get (prepared by perception) and its budget."""
        b, n = self.backend, self.opts.agents
        begin = getattr(self.perception, "begin_subtask", None)
        if begin is not None:
            begin(subtask, getattr(b, "scene", None))
        self._subtask = subtask
        self._field = None
        self._goal = self.perception.prepare_goal(goal_for(subtask, b))
        fld = b.view_point_field(subtask.instances)
        self._start_d = [b.geodesic(fld, b.pose(i).x, b.pose(i).y) for i in range(n)]
        self._field = fld
        self._path = [0.0] * n
        self._t = 0
        self._steps = 0
        self._stopper: int | None = None
        return self._goal

    def observe(self) -> list[Observation]:
        """Render every agent's frame and run perception on it (the detector every k-th step)."""
        detect = self._t % self.cfg.nav.detector_interval_steps == 0
        obs = []
        self.truth_frames = []
        for i in range(self.opts.agents):
            fr = self.backend.render(i)
            self.truth_frames.append(fr)
            true_pose = self.backend.pose(i)
            depth = fr.depth if self.noise is None else self.noise.depth(fr.depth)
            rgb = raw(fr, "rgb")  # a lazy frame's colour is cast only if something reads it
            out = self.perception.perceive(
                SimFrame(rgb, depth, self.stamp, fr.instance, pose=true_pose), self._goal, detect
            )
            obs.append(
                Observation(
                    depth=depth,
                    pose=true_pose if self.noise is None else self.noise.estimates[i],
                    stamp=self.stamp,
                    rgb=rgb,
                    goal_detections=out.goal_detections,
                    object_detections=out.object_detections,
                    relevance=out.relevance,
                )
            )
        return obs

    def apply(self, results: list[StepResult]) -> bool:
        """Execute the team's actions; True when the subtask has ended (a STOP, or every budget spent)."""
        self.stamp += self.dt
        self._t += 1
        if any(r.action == Action.STOP for r in results):
            self._stopper = next(i for i, r in enumerate(results) if r.action == Action.STOP)
            return True
        if all(r.action is None for r in results):
            return True
        self._steps += 1
        for i, r in enumerate(results):
            if r.action is None:
                continue
            before = self.backend.pose(i)
            if self.noise is None:
                after = self.backend.act(i, r.action)
            else:
                f, t = self.noise.command(
                    r.action, self.cfg.nav.forward_m, math.radians(self.cfg.nav.turn_deg)
                )
                after = self.backend.act(i, r.action, forward_m=f, turn_rad=t)
                self.noise.moved(i, before, after)
            self._path[i] += math.hypot(after.x - before.x, after.y - before.y)
            self.log.paths[i].append((after.x, after.y))
        return self._t > self.max_steps

    def _dtg(self, i: int) -> float:
        p = self.backend.pose(i)
        return self.backend.geodesic(self._field, p.x, p.y)

    def _succeeds(self, i: int, rule: str | None = None) -> bool:
        """Whether agent ``i`` stopping where it stands meets the success rule (default: the run's).

        ``paper``: within ``nav.success_distance_m`` of a valid instance's footprint and with that
        instance in plain sight from the camera (not through a wall). ``goat_code``: DTG < 0.25 m."""
        b, p = self.backend, self.backend.pose(i)
        if (rule or self.opts.rule) == "paper":
            r = self.cfg.nav.success_distance_m
            near = [g for g in self._subtask.instances if b.distance_to_instance(p.x, p.y, g) <= r]
            return any(b.sees_instance(i, g) for g in near)
        return self._dtg(i) < GOAT_CODE_SUCCESS_M

    def _false_stop_kind(self, i: int) -> str:
        """What a failed STOP stood by: a look-alike of the goal's category, the goal within the
        radius but out of sight (through a wall), the goal itself but too far (within twice the
        success radius), another object, or nothing."""
        b, p, r = self.backend, self.backend.pose(i), self.cfg.nav.success_distance_m
        near = b.objects_near(p.x, p.y, r)
        valid = {g.object_id for g in self._subtask.instances}
        category = self._subtask.category.strip().lower()
        if any(oid not in valid and cat.strip().lower() == category for oid, cat in near):
            return "wrong_instance"
        within = [g for g in self._subtask.instances if b.distance_to_instance(p.x, p.y, g) <= r]
        if within and not any(b.sees_instance(i, g) for g in within):
            return "through_wall"
        if within or min(b.distance_to_instance(p.x, p.y, g) for g in self._subtask.instances) <= 2 * r:
            return "near_miss"
        return "other_object" if any(oid not in valid for oid, _ in near) else "no_object"

    def end(self) -> SubtaskOutcome:
        subtask, stopper = self._subtask, self._stopper
        who = 0 if stopper is None else stopper
        by_rule = {rule: stopper is not None and self._succeeds(stopper, rule) for rule in RULES}
        success = by_rule[self.opts.rule]
        failed_stop = stopper is not None and not success
        outcome = SubtaskOutcome(
            episode_id=self.episode.episode_id,
            scene_id=self.episode.scene_id,
            index=subtask.index,
            modality=subtask.modality,
            category=subtask.category,
            stopped=stopper is not None,
            success=success,
            start_distance_m=self._start_d[who],
            path_length_m=self._path[who],
            end_distance_m=self._dtg(who),
            steps=self._steps,
            agent=who,
            team_path_m=sum(self._path),
            peer_at_goal=failed_stop and any(self._succeeds(j) for j in range(self.opts.agents) if j != who),
            false_stop_kind=self._false_stop_kind(who) if failed_stop else "",
            success_paper=by_rule["paper"],
            success_goat_code=by_rule["goat_code"],
        )
        self.log.outcomes.append(outcome)
        if stopper is not None:
            p = self.backend.pose(stopper)
            self.log.stops.append((p.x, p.y, success, subtask.index))
        self._subtask = None
        return outcome

    def abort(self, message: str) -> list[SubtaskOutcome]:
        """Close the subtask in progress and every later one as errors (failed, with the message).
        Distances are measured from agent 0 where it stands, so the errors still count in every
        average; where even that fails they are NaN (``n_unmeasured``)."""
        out = []
        current = self._subtask
        for sub in self.episode.subtasks[len(self.log.outcomes) :]:
            in_progress = current is not None and sub.index == current.index
            try:
                fld = (
                    self._field
                    if in_progress and self._field is not None
                    else self.backend.view_point_field(sub.instances)
                )
                p = self.backend.pose(0)
                dtg = self.backend.geodesic(fld, p.x, p.y)
                d = self._start_d[0] if in_progress and self._field is not None else dtg
            except Exception:
                d = dtg = math.nan
            outcome = error_outcome(self.episode, sub, message, d, dtg)
            if in_progress and self._field is not None:
                outcome = dataclasses.replace(
                    outcome, path_length_m=self._path[0], steps=self._steps, team_path_m=sum(self._path)
                )
            self.log.outcomes.append(outcome)
            out.append(outcome)
        self._subtask = None
        return out


def error_outcome(episode: Episode, sub: Subtask, message: str, d: float, dtg: float) -> SubtaskOutcome:
    return SubtaskOutcome(
        episode_id=episode.episode_id,
        scene_id=episode.scene_id,
        index=sub.index,
        modality=sub.modality,
        category=sub.category,
        stopped=False,
        success=False,
        start_distance_m=d,
        path_length_m=0.0,
        end_distance_m=dtg,
        steps=0,
        agent=0,
        error=message,
    )


def run_episode(
    episode: Episode,
    backend: Backend,
    cfg: EdgeConfig,
    opts: RunOptions,
    recorder: Recorder | None = None,
    perception=None,
    observer=None,
    on_subtask=None,
    record_errors: bool = False,
) -> EpisodeLog:
    """Run one episode. ``on_subtask(outcome)`` is called as each subtask ends. With
    ``record_errors`` an exception ends the episode as failed (``EpisodeLog.error``) instead of
    propagating; KeyboardInterrupt always propagates. ``observer`` (a ``decision_log.RunLog``)
    sees each subtask start and each step, with the simulator's ground truth, to log for
    calibration and to feed the simulated VLM."""
    emit = on_subtask or (lambda o: None)
    try:
        sim = EpisodeSim(episode, backend, cfg, opts, perception)
    except Exception as exc:
        if not record_errors:
            raise
        msg = one_line(exc)
        outcomes = [error_outcome(episode, s, msg, math.nan, math.nan) for s in episode.subtasks]
        for o in outcomes:
            emit(o)
        return EpisodeLog(episode, [], [], outcomes, error=msg, trace=traceback.format_exc())
    team = None
    try:
        team = Team(cfg, opts.agents)
        for subtask in episode.subtasks:
            goal = sim.begin(subtask)
            if observer:
                observer.begin_subtask(sim, subtask)
            team.start_goal(goal, sim.stamp, sim.max_steps)
            if recorder:
                recorder.goal(goal, sim.stamp, sim.max_steps)
            while True:
                obs = sim.observe()
                results = team.step(obs)
                if recorder:
                    recorder.step(obs, results, team.judged)
                if observer:
                    observer.step(sim, team, obs, results)
                if sim.apply(results):
                    break
            outcome = sim.end()
            if observer and hasattr(observer, "end_subtask"):
                observer.end_subtask(sim, outcome)
            emit(outcome)
    except Exception as exc:
        if not record_errors:
            raise
        sim.log.error, sim.log.trace = one_line(exc), traceback.format_exc()
        for o in sim.abort(sim.log.error):
            emit(o)
    finally:
        if team is not None:
            team.close()
            sim.log.maps = [a.mapper for a in team.agents]
    return sim.log


def episode_picture_for(backend: Backend, log: EpisodeLog, out_dir: Path, short: str) -> None:
    """The episode's top-down PNG under ``out_dir/episodes`` (where the backend has a scene to draw)."""
    from sim_harness.viz import episode_picture

    if log.paths and getattr(backend, "scene", None) is not None:
        name = f"{Path(log.episode.scene_id).name.split('.')[0]}_ep{log.episode.episode_id}.png"
        episode_picture(backend, log, out_dir / "episodes" / name, short)
