"""Run GOAT-Bench episodes: the runtime's agents drive a simulator backend; measure and write results.

A subtask ends at the first accepted STOP of any agent (in the fixed agent order) or when the
step budget is spent; success is judged where the stopping agent stands. Its SPL uses that
agent's start distance and path; at budget end the agent closest to the goal is reported.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from edge.config.schema import EdgeConfig
from edge.decision.actions import Action
from edge.decision.agent import Observation, StepResult
from edge.decision.goals import Goal
from edge.perception.interface import PerceptionInput
from sim_harness.backend import Backend
from sim_harness.episodes import Episode, Subtask
from sim_harness.metrics import SubtaskOutcome, aggregate, subtask_row
from sim_harness.oracle import OracleConfig, OraclePerception
from sim_harness.recording import Recorder
from sim_harness.team import Team

RULES = ("paper", "goat_code")
GOAT_CODE_SUCCESS_M = 0.25


@dataclass(frozen=True)
class RunOptions:
    agents: int = 1
    rule: str = "paper"
    seed: int = 0
    max_steps: int | None = None  # per subtask; None: the profile's nav.max_steps
    oracle: OracleConfig = field(default_factory=OracleConfig)

    def __post_init__(self) -> None:
        if self.rule not in RULES:
            raise ValueError(f"success rule must be one of {', '.join(RULES)}, got {self.rule!r}")


@dataclass
class EpisodeLog:
    episode: Episode
    paths: list[list[tuple[float, float]]]
    stops: list[tuple[float, float, bool, int]]  # x, y, success, subtask index
    outcomes: list[SubtaskOutcome]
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


class EpisodeSim:
    """The simulator's side of one episode: the world, perception, the clock and the bookkeeping
    of each subtask (start distance, path, success, outcome).

    The harness loop below and the runtime's simulator source drive this same object, so both
    judge success, count steps and measure paths identically. Per subtask: ``begin`` -> (``observe``
    -> the team decides -> ``apply``) until ``apply`` says the subtask ended -> ``end``.
    """

    def __init__(
        self, episode: Episode, backend: Backend, cfg: EdgeConfig, opts: RunOptions, perception=None
    ):
        self.episode, self.backend, self.cfg, self.opts = episode, backend, cfg, opts
        poses = backend.load(episode, opts.agents)
        self.perception = perception or OraclePerception(
            opts.oracle,
            seed=hash((opts.seed, episode.scene_id, episode.episode_id)) & 0x7FFFFFFF,
            objects=cfg.memory.enabled,
        )
        self.max_steps = opts.max_steps or cfg.nav.max_steps
        self.dt = 1.0 / cfg.map.update_hz
        self.stamp = 0.0
        self.log = EpisodeLog(episode, [[(p.x, p.y)] for p in poses], [], [])
        self._subtask: Subtask | None = None
        self._goal: Goal | None = None

    @property
    def n_agents(self) -> int:
        return self.opts.agents

    def begin(self, subtask: Subtask) -> Goal:
        """Start a subtask: the goal the agents get (prepared by perception) and its budget."""
        b, n = self.backend, self.opts.agents
        begin = getattr(self.perception, "begin_subtask", None)
        if begin is not None:
            begin(subtask, getattr(b, "scene", None))
        self._subtask = subtask
        self._goal = self.perception.prepare_goal(goal_for(subtask, b))
        self._region = b.goal_region_field(subtask.instances, self.opts.rule, self.cfg.nav.success_distance_m)
        self._start_d = [b.geodesic(self._region, b.pose(i).x, b.pose(i).y) for i in range(n)]
        self._path = [0.0] * n
        self._t = 0
        self._steps = 0
        self._stopper: int | None = None
        return self._goal

    def observe(self) -> list[Observation]:
        """Render every agent's frame and run perception on it (the detector every k-th step)."""
        detect = self._t % self.cfg.nav.detector_interval_steps == 0
        obs = []
        for i in range(self.opts.agents):
            fr = self.backend.render(i)
            out = self.perception.perceive(
                PerceptionInput(fr.rgb, fr.depth, self.stamp, fr.instance), self._goal, detect
            )
            obs.append(
                Observation(
                    depth=fr.depth,
                    pose=self.backend.pose(i),
                    stamp=self.stamp,
                    rgb=fr.rgb,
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
            after = self.backend.act(i, r.action)
            self._path[i] += math.hypot(after.x - before.x, after.y - before.y)
            self.log.paths[i].append((after.x, after.y))
        return self._t > self.max_steps

    def end(self) -> SubtaskOutcome:
        b, opts, subtask, stopper = self.backend, self.opts, self._subtask, self._stopper
        end_d = [b.geodesic(self._region, b.pose(i).x, b.pose(i).y) for i in range(opts.agents)]
        who = stopper if stopper is not None else min(range(opts.agents), key=lambda i: end_d[i])
        p = b.pose(who)
        if stopper is None:
            success = False
        elif opts.rule == "paper":
            success = (
                min(b.distance_to_instance(p.x, p.y, g) for g in subtask.instances)
                <= self.cfg.nav.success_distance_m
            )
        else:
            success = end_d[who] < GOAT_CODE_SUCCESS_M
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
            end_distance_m=end_d[who],
            steps=self._steps,
            agent=who,
        )
        self.log.outcomes.append(outcome)
        if stopper is not None:
            self.log.stops.append((p.x, p.y, success, subtask.index))
        self._subtask = None
        return outcome


def run_episode(
    episode: Episode,
    backend: Backend,
    cfg: EdgeConfig,
    opts: RunOptions,
    recorder: Recorder | None = None,
    perception=None,
    observer=None,
) -> EpisodeLog:
    """``observer`` (a ``decision_log.RunLog``) sees each subtask start and each step, with the
    simulator's ground truth, to log for calibration and to feed the simulated VLM."""
    team = Team(cfg, opts.agents)
    sim = EpisodeSim(episode, backend, cfg, opts, perception)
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
        sim.end()
    team.close()
    sim.log.maps = [a.mapper for a in team.agents]
    return sim.log


class Progress:
    """A one-line progress bar on stderr (no dependency)."""

    def __init__(self, total: int, stream=sys.stderr):
        self.total, self.stream, self.t0, self.done = total, stream, time.perf_counter(), 0

    def update(self, note: str) -> None:
        self.done += 1
        frac = self.done / max(self.total, 1)
        el = time.perf_counter() - self.t0
        eta = el / frac - el if frac > 0 else 0.0
        bar = "#" * int(24 * frac) + "." * (24 - int(24 * frac))
        self.stream.write(f"\r[{bar}] {self.done}/{self.total} episodes  {note}  eta {eta:5.0f}s ")
        self.stream.flush()
        if self.done == self.total:
            self.stream.write("\n")


def run(
    episodes: list[Episode],
    backend: Backend,
    cfg: EdgeConfig,
    opts: RunOptions,
    out_dir: Path,
    record_first: bool = False,
    pictures: bool = True,
    vlm=None,
    perception=None,
    episode_runner=None,
) -> dict:
    """Run, writing ``subtasks.csv`` as results arrive, ``metrics.json`` after every episode, and
    one top-down PNG per episode under ``episodes/``; ``decisions.jsonl`` and ``detections.jsonl``
    for calibration (``decision_log``). ``vlm``: the endpoint ``cfg`` points at (``sim_vlm``).
    ``episode_runner`` replaces ``run_episode`` (``edge run --source sim`` passes the robot
    runtime's, with the same arguments)."""
    from sim_harness.decision_log import RunLog
    from sim_harness.viz import episode_picture

    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "episodes").mkdir(exist_ok=True)
    outcomes: list[SubtaskOutcome] = []
    progress = Progress(len(episodes))
    fields = [f.name for f in dataclasses.fields(SubtaskOutcome)] + [
        "success",
        "spl",
        "soft_spl",
        "dtg",
        "outcome",
    ]
    fields = list(dict.fromkeys(fields))
    runlog = RunLog(out_dir, cfg, vlm)
    with contextlib.closing(runlog), (out_dir / "subtasks.csv").open("w", newline="") as fcsv:
        writer = csv.DictWriter(fcsv, fieldnames=fields)
        writer.writeheader()
        for k, ep in enumerate(episodes):
            recorder = Recorder(out_dir / "recording", cfg, opts.agents) if record_first and k == 0 else None
            try:
                log = (episode_runner or run_episode)(
                    ep, backend, cfg, opts, recorder, perception, observer=runlog
                )
            finally:
                if recorder:
                    recorder.close()
            for o in log.outcomes:
                writer.writerow(subtask_row(o))
            fcsv.flush()
            outcomes.extend(log.outcomes)
            if pictures:
                name = f"{Path(ep.scene_id).name.split('.')[0]}_ep{ep.episode_id}.png"
                episode_picture(backend, log, out_dir / "episodes" / name)
            metrics = _metrics(outcomes, cfg, opts, vlm, runlog, perception)
            (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
            progress.update(f"subtask SR {metrics['subtask_sr']:.2f}")
    return metrics


def _metrics(outcomes, cfg: EdgeConfig, opts: RunOptions, vlm=None, runlog=None, perception=None) -> dict:
    m = aggregate(outcomes)
    m["run"] = {
        "perception": (
            f"ORACLE (instance masks; miss {opts.oracle.miss_rate:.2f}, "
            f"false positive {opts.oracle.false_positive_rate:.2f})"
            if perception is None
            else perception.describe()["summary"]
        ),
        "vlm": "none (UCB only)" if vlm is None else vlm.describe()["summary"],
        "vlm_params": None if vlm is None else vlm.describe()["params"],
        "gate_threshold": cfg.scoring.gate_threshold,
        "policy": cfg.decision.policy,
        "agents": opts.agents,
        "success_rule": opts.rule,
        "max_steps": opts.max_steps or cfg.nav.max_steps,
        "seed": opts.seed,
        "memory": cfg.memory.enabled,
    }
    if runlog is not None:
        m["vlm_decisions"] = runlog.summary()
    return m
