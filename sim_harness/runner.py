"""Run GOAT-Bench episodes: the runtime's agents drive a simulator backend; measure and write results.

A subtask ends at the first accepted STOP of any agent (in the fixed agent order) or when the
step budget is spent; success is judged where the stopping agent stands. Its SPL uses that
agent's start distance and path; at budget end the agent closest to the goal is reported.
"""

from __future__ import annotations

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
from edge.decision.agent import Observation
from edge.decision.goals import Goal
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


def goal_for(subtask: Subtask, backend: Backend) -> Goal:
    target = subtask.target
    if subtask.modality == "description":
        return Goal("description", subtask.category, text=target.lang_desc)
    if subtask.modality == "image":
        return Goal(
            "image", subtask.category, image=backend.image_goal(target.image_goals[subtask.image_index])
        )
    return Goal("object", subtask.category)


def run_episode(
    episode: Episode, backend: Backend, cfg: EdgeConfig, opts: RunOptions, recorder: Recorder | None = None
) -> EpisodeLog:
    team = Team(cfg, opts.agents)
    poses = backend.load(episode, opts.agents)
    oracle = OraclePerception(
        opts.oracle, seed=hash((opts.seed, episode.scene_id, episode.episode_id)) & 0x7FFFFFFF
    )
    max_steps = opts.max_steps or cfg.nav.max_steps
    dt = 1.0 / cfg.map.update_hz
    stamp = 0.0
    log = EpisodeLog(episode, [[(p.x, p.y)] for p in poses], [], [])
    scene = getattr(backend, "scene", None)
    for subtask in episode.subtasks:
        goal = goal_for(subtask, backend)
        team.start_goal(goal, stamp, max_steps)
        if recorder:
            recorder.goal(goal, stamp, max_steps)
        region = backend.goal_region_field(subtask.instances, opts.rule, cfg.nav.success_distance_m)
        start_d = [backend.geodesic(region, backend.pose(i).x, backend.pose(i).y) for i in range(opts.agents)]
        path = [0.0] * opts.agents
        stopper, steps = None, 0
        for t in range(max_steps + 1):
            frames = [backend.render(i) for i in range(opts.agents)]
            detect = t % cfg.nav.detector_interval_steps == 0
            obs = []
            for i, fr in enumerate(frames):
                obs.append(
                    Observation(
                        depth=fr.depth,
                        pose=backend.pose(i),
                        stamp=stamp,
                        rgb=fr.rgb,
                        goal_detections=oracle.detect(fr.instance, subtask, scene) if detect else None,
                        object_detections=oracle.objects(fr.instance, scene)
                        if detect and cfg.memory.enabled
                        else (),
                        relevance=oracle.relevance(fr.instance, subtask),
                    )
                )
            results = team.step(obs)
            if recorder:
                recorder.step(obs, results)
            stamp += dt
            if any(r.action == Action.STOP for r in results):
                stopper = next(i for i, r in enumerate(results) if r.action == Action.STOP)
                break
            if all(r.action is None for r in results):
                break
            steps += 1
            for i, r in enumerate(results):
                if r.action is None:
                    continue
                before = backend.pose(i)
                after = backend.act(i, r.action)
                path[i] += math.hypot(after.x - before.x, after.y - before.y)
                log.paths[i].append((after.x, after.y))
        end_d = [backend.geodesic(region, backend.pose(i).x, backend.pose(i).y) for i in range(opts.agents)]
        who = stopper if stopper is not None else min(range(opts.agents), key=lambda i: end_d[i])
        p = backend.pose(who)
        if stopper is None:
            success = False
        elif opts.rule == "paper":
            success = (
                min(backend.distance_to_instance(p.x, p.y, g) for g in subtask.instances)
                <= cfg.nav.success_distance_m
            )
        else:
            success = end_d[who] < GOAT_CODE_SUCCESS_M
        outcome = SubtaskOutcome(
            episode_id=episode.episode_id,
            scene_id=episode.scene_id,
            index=subtask.index,
            modality=subtask.modality,
            category=subtask.category,
            stopped=stopper is not None,
            success=success,
            start_distance_m=start_d[who],
            path_length_m=path[who],
            end_distance_m=end_d[who],
            steps=steps,
            agent=who,
        )
        log.outcomes.append(outcome)
        if stopper is not None:
            log.stops.append((p.x, p.y, success, subtask.index))
    return log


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
) -> dict:
    """Run, writing ``subtasks.csv`` as results arrive, ``metrics.json`` after every episode, and
    one top-down PNG per episode under ``episodes/``."""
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
    with (out_dir / "subtasks.csv").open("w", newline="") as fcsv:
        writer = csv.DictWriter(fcsv, fieldnames=fields)
        writer.writeheader()
        for k, ep in enumerate(episodes):
            recorder = Recorder(out_dir / "recording", cfg, opts.agents) if record_first and k == 0 else None
            try:
                log = run_episode(ep, backend, cfg, opts, recorder)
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
            metrics = _metrics(outcomes, cfg, opts)
            (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
            progress.update(f"subtask SR {metrics['subtask_sr']:.2f}")
    return metrics


def _metrics(outcomes, cfg: EdgeConfig, opts: RunOptions) -> dict:
    m = aggregate(outcomes)
    m["run"] = {
        "perception": (
            f"ORACLE (instance masks; miss {opts.oracle.miss_rate:.2f}, "
            f"false positive {opts.oracle.false_positive_rate:.2f})"
        ),
        "vlm": "none (UCB only)",
        "policy": cfg.decision.policy,
        "agents": opts.agents,
        "success_rule": opts.rule,
        "max_steps": opts.max_steps or cfg.nav.max_steps,
        "seed": opts.seed,
        "memory": cfg.memory.enabled,
    }
    return m
