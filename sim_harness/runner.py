"""Run GOAT-Bench episodes: the runtime's agents drive a simulator backend; measure and write results.

A subtask ends at the first accepted STOP of any agent (in the fixed agent order) or when the
step budget is spent; success is judged where the stopping agent stands. The measured agent is
the one the rule designates: the stopper, or agent 0 when the budget ran out (never the agent
that happens to be closest, which would flatter teams). Its own start distance, path and DTG
are reported; ``team_path_m`` sums every agent's path. A failed STOP records whether another
agent met the success rule at that moment (``peer_at_goal``) and what the stopper stood by.

Results are written as they are produced: one ``subtasks.csv`` row per finished subtask (flushed),
``metrics.json`` after every episode (atomically). An exception inside an episode ends only that
episode: it is recorded as failed with the error's one-line message (full traceback in
``errors.log``) and the run goes on. ``resume=True`` keeps the complete episodes of an earlier
run in the same directory (same options) and runs the rest.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import sys
import time
import traceback
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from edge.config.schema import EdgeConfig
from edge.decision.actions import Action
from edge.decision.agent import Observation, StepResult
from edge.decision.goals import Goal
from sim_harness.backend import Backend
from sim_harness.decision_log import LOG_FILES
from sim_harness.episodes import Episode, Subtask
from sim_harness.metrics import (
    CSV_FIELDS,
    SubtaskOutcome,
    aggregate,
    json_safe,
    outcome_from_row,
    subtask_row,
)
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
        for i in range(self.opts.agents):
            fr = self.backend.render(i)
            true_pose = self.backend.pose(i)
            depth = fr.depth if self.noise is None else self.noise.depth(fr.depth)
            out = self.perception.perceive(
                SimFrame(fr.rgb, depth, self.stamp, fr.instance, pose=true_pose), self._goal, detect
            )
            obs.append(
                Observation(
                    depth=depth,
                    pose=true_pose if self.noise is None else self.noise.estimates[i],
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

    def _succeeds(self, i: int) -> bool:
        """Whether agent ``i`` stopping where it stands meets the success rule."""
        b, p = self.backend, self.backend.pose(i)
        if self.opts.rule == "paper":
            return (
                min(b.distance_to_instance(p.x, p.y, g) for g in self._subtask.instances)
                <= self.cfg.nav.success_distance_m
            )
        return self._dtg(i) < GOAT_CODE_SUCCESS_M

    def _false_stop_kind(self, i: int) -> str:
        """What a failed STOP stood by: a look-alike of the goal's category, the goal itself but too
        far (within twice the success radius), another object, or nothing."""
        b, p, r = self.backend, self.backend.pose(i), self.cfg.nav.success_distance_m
        near = b.objects_near(p.x, p.y, r)
        valid = {g.object_id for g in self._subtask.instances}
        category = self._subtask.category.strip().lower()
        if any(oid not in valid and cat.strip().lower() == category for oid, cat in near):
            return "wrong_instance"
        if min(b.distance_to_instance(p.x, p.y, g) for g in self._subtask.instances) <= 2 * r:
            return "near_miss"
        return "other_object" if any(oid not in valid for oid, _ in near) else "no_object"

    def end(self) -> SubtaskOutcome:
        subtask, stopper = self._subtask, self._stopper
        who = 0 if stopper is None else stopper
        success = stopper is not None and self._succeeds(stopper)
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
            emit(sim.end())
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


class Progress:
    """A one-line progress bar on stderr (no dependency)."""

    def __init__(self, total: int, stream=sys.stderr):
        self.total, self.stream, self.t0, self.done = total, stream, time.perf_counter(), 0
        self.skipped = 0

    def update(self, note: str, skipped: bool = False) -> None:
        self.done += 1
        self.skipped += skipped
        ran = self.done - self.skipped
        frac = self.done / max(self.total, 1)
        el = time.perf_counter() - self.t0
        left = self.total - self.done
        eta = el / ran * left if ran > 0 else 0.0
        bar = "#" * int(24 * frac) + "." * (24 - int(24 * frac))
        self.stream.write(f"\r[{bar}] {self.done}/{self.total} episodes  {note}  eta {eta:5.0f}s ")
        self.stream.flush()
        if self.done == self.total:
            self.stream.write("\n")


def _write_json(path: Path, doc: dict) -> None:
    """Atomically: a crash mid-write leaves the previous file, never half of one."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(json_safe(doc), indent=2, allow_nan=False) + "\n")
    os.replace(tmp, path)


def write_rows(path: Path, outcomes: list[SubtaskOutcome]) -> None:
    """``subtasks.csv`` with these rows, atomically."""
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_FIELDS)
        w.writeheader()
        for o in outcomes:
            w.writerow(subtask_row(o))
    os.replace(tmp, path)


def _in_episode_order(out_dir: Path, episodes: list[Episode], outcomes: list, errors: list[dict]) -> list:
    """A resumed run's files put in episode order, as a straight run writes them: the kept
    episodes come first in them, those run again after (a stable sort: subtasks keep their order)."""
    pos = {(e.scene_id, e.episode_id): k for k, e in enumerate(episodes)}

    def rank(scene, episode) -> int:
        return pos.get((scene, episode), len(pos))

    errors.sort(key=lambda e: rank(e["scene_id"], e["episode_id"]))
    ordered = sorted(outcomes, key=lambda o: rank(o.scene_id, o.episode_id))
    if any(a is not b for a, b in zip(ordered, outcomes, strict=True)):
        write_rows(out_dir / "subtasks.csv", ordered)
    for name in LOG_FILES:
        path = out_dir / name
        if not path.is_file():
            continue
        lines = path.read_text(encoding="utf-8").splitlines(keepends=True)
        ranks = [rank(r.get("scene"), r.get("episode")) for r in map(json.loads, lines)]
        if ranks != sorted(ranks):
            by_rank = sorted(zip(ranks, lines, strict=True), key=lambda t: t[0])
            tmp = path.with_name(name + ".tmp")
            tmp.write_text("".join(line for _, line in by_rank), encoding="utf-8")
            os.replace(tmp, path)
    return ordered


class _VLMCounts:
    """The simulated VLM's counts per episode, in ``sim_vlm_counts.jsonl``: a resumed run adds those
    of the episodes it keeps to its server's, so the summary counts every episode once."""

    def __init__(self, path: Path, vlm, keep: set | None):
        from sim_harness.decision_log import _read_jsonl

        self.model, self.path = getattr(vlm, "model", None), path
        if self.model is None:
            return
        kept = [r for r in _read_jsonl(path) if (r["scene"], r["episode"]) in keep] if keep else []
        with path.open("w", encoding="utf-8") as f:
            for rec in kept:
                self.model.stats.update(rec["counts"])
                f.write(json.dumps(rec) + "\n")
        self._mark = Counter(self.model.stats)

    def episode(self, ep: Episode, counts: dict | None) -> None:
        """After an episode: ``counts`` a worker's (added to the server's); None: this process's
        server's since the last episode."""
        if self.model is None:
            return
        if counts is None:
            counts = dict(self.model.stats - self._mark)
        else:
            self.model.stats.update(counts)
        self._mark = Counter(self.model.stats)
        with self.path.open("a", encoding="utf-8") as f:
            rec = {"scene": ep.scene_id, "episode": ep.episode_id, "counts": dict(sorted(counts.items()))}
            f.write(json.dumps(rec) + "\n")


class _Results:
    """``subtasks.csv``, appended and flushed per subtask. On resume, rows of complete episodes
    are kept (and returned), rows of an episode cut short are dropped: it runs again whole."""

    def __init__(self, path: Path, episodes: list[Episode], resume: bool):
        self.path = path
        self.kept: list[SubtaskOutcome] = []
        if resume and path.is_file():
            with path.open(newline="") as f:
                rows = [outcome_from_row(r) for r in csv.DictReader(f)]
            size = {(e.scene_id, e.episode_id): len(e.subtasks) for e in episodes}
            by_ep: dict[tuple[str, str], list[SubtaskOutcome]] = {}
            for o in rows:
                by_ep.setdefault((o.scene_id, o.episode_id), []).append(o)
            for key, outs in by_ep.items():
                if key in size and len(outs) == size[key] and not any(o.error for o in outs):
                    self.kept += outs
        self.done = {(o.scene_id, o.episode_id) for o in self.kept}
        write_rows(path, self.kept)
        self._file = path.open("a", newline="")
        self._writer = csv.DictWriter(self._file, fieldnames=CSV_FIELDS)

    def append(self, o: SubtaskOutcome) -> None:
        self._writer.writerow(subtask_row(o))
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def run(
    episodes: list[Episode],
    backend: Backend,
    cfg: EdgeConfig,
    opts: RunOptions,
    out_dir: Path,
    record_first: bool = False,
    pictures: bool = True,
    resume: bool = False,
    info: dict | None = None,
    perception=None,
    vlm=None,
    episode_runner=None,
    pool=None,
) -> dict:
    """Run, writing ``subtasks.csv`` as results arrive, ``metrics.json`` after every episode, and
    one top-down PNG per episode under ``episodes/``; ``decisions.jsonl`` and ``detections.jsonl``
    for calibration (``decision_log``). ``info`` (episode and scene paths, profile...) joins the
    run description in ``run.json``; a resumed run must match it. ``perception``: one Perception
    for every episode instead of the preset's (e.g. the real ONNX models); its ``describe()`` is
    what the reports then name. ``vlm``: the endpoint ``cfg`` points at (``sim_vlm``).
    ``episode_runner`` replaces ``run_episode`` (``edge run --source sim`` passes the robot
    runtime's, with the same arguments). ``pool`` (``parallel.EpisodePool``) runs the episodes in
    worker processes; their results are written in episode order, as a serial run writes them
    (with ``record_first``, the recorded first episode runs here meanwhile). The pool is closed
    on return."""
    from sim_harness.decision_log import RunLog

    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "episodes").mkdir(exist_ok=True)
    run_doc = _run_description(cfg, opts, info or {}, perception, vlm)
    _check_resume(out_dir / "run.json", run_doc, resume)
    _write_json(out_dir / "run.json", run_doc)
    results = _Results(out_dir / "subtasks.csv", episodes, resume)
    outcomes = list(results.kept)
    errors: list[dict] = []
    progress = Progress(len(episodes))
    runlog = RunLog(out_dir, cfg, vlm, keep=set(results.done) if resume else None)
    vlm_counts = _VLMCounts(out_dir / "sim_vlm_counts.jsonl", vlm, set(results.done) if resume else None)
    metrics = _metrics(outcomes, run_doc, errors, runlog)
    short = run_doc["perception"]["short"]

    def finished(ep: Episode, new: list[SubtaskOutcome], error: str, trace: str, counts=None) -> None:
        nonlocal metrics
        outcomes.extend(new)
        vlm_counts.episode(ep, counts)
        if error:
            errors.append({"scene_id": ep.scene_id, "episode_id": ep.episode_id, "error": error})
            with (out_dir / "errors.log").open("a") as f:
                f.write(f"{ep.scene_id} episode {ep.episode_id}: {error}\n{trace}\n")
            sys.stderr.write(f"\nepisode {ep.episode_id} ({ep.scene_id}) failed: {error}\n")
        metrics = _metrics(outcomes, run_doc, errors, runlog)
        _write_json(out_dir / "metrics.json", metrics)
        progress.update(f"subtask SR {metrics['subtask_sr']:.2f}")

    def here(k: int, ep: Episode) -> None:
        """Run one episode in this process."""
        recorder = Recorder(out_dir / "recording", cfg, opts.agents) if record_first and k == 0 else None
        try:
            log = (episode_runner or run_episode)(
                ep,
                backend,
                cfg,
                opts,
                recorder,
                perception,
                observer=runlog,
                on_subtask=results.append,
                record_errors=True,
            )
        finally:
            if recorder:
                recorder.close()
        if pictures:
            episode_picture_for(backend, log, out_dir, short)
        finished(ep, log.outcomes, log.error, log.trace)

    todo = []
    for k, ep in enumerate(episodes):
        if (ep.scene_id, ep.episode_id) in results.done:
            progress.update("done earlier", skipped=True)
        else:
            todo.append((k, ep))
    try:
        if pool is None:
            for k, ep in todo:
                here(k, ep)
        else:
            _run_pooled(
                pool,
                todo,
                here if record_first else None,
                out_dir,
                short,
                pictures,
                finished,
                results,
                runlog,
            )
    finally:
        if pool is not None:
            pool.close()
        results.close()
        runlog.close()
        _write_json(out_dir / "metrics.json", _metrics(outcomes, run_doc, errors, runlog))
    if resume:
        outcomes = _in_episode_order(out_dir, episodes, outcomes, errors)
        metrics = _metrics(outcomes, run_doc, errors, runlog)
        _write_json(out_dir / "metrics.json", metrics)
    return metrics


def _run_pooled(pool, todo, here, out_dir, short, pictures, finished, results, runlog) -> None:
    """The episodes in ``todo`` on the pool's workers, each written when every episode before it
    is (a serial run's order). ``here``: the first episode runs in this process (it is recorded).
    On Ctrl-C or any exception, the episodes finished out of order are written too (in order),
    so nothing finished is lost."""
    from sim_harness.parallel import absorb, outcomes_of

    local = todo[:1] if here is not None and todo and todo[0][0] == 0 else []
    remote = todo[len(local) :]
    order = [ep for _, ep in remote]
    ready: dict[tuple[str, str], dict] = {}

    def write(ep: Episode, rec: dict) -> None:
        new = outcomes_of(rec)
        for o in new:
            results.append(o)
        absorb(runlog, rec)
        finished(ep, new, rec.get("error", ""), rec.get("trace", ""), rec.get("vlm_counts") or {})

    def flush() -> None:
        while order and (order[0].scene_id, order[0].episode_id) in ready:
            ep = order.pop(0)
            write(ep, ready.pop((ep.scene_id, ep.episode_id)))

    pool.start(order, out_dir, short, pictures)
    try:
        for k, ep in local:
            here(k, ep)
        for ep, rec in pool.completed():
            ready[(ep.scene_id, ep.episode_id)] = rec
            flush()
    finally:
        for ep, rec in pool.finished_now():
            ready[(ep.scene_id, ep.episode_id)] = rec
        for ep in list(order):
            rec = ready.pop((ep.scene_id, ep.episode_id), None)
            if rec is not None:
                write(ep, rec)


def episode_picture_for(backend: Backend, log: EpisodeLog, out_dir: Path, short: str) -> None:
    """The episode's top-down PNG under ``out_dir/episodes`` (where the backend has a scene to draw)."""
    from sim_harness.viz import episode_picture

    if log.paths and getattr(backend, "scene", None) is not None:
        name = f"{Path(log.episode.scene_id).name.split('.')[0]}_ep{log.episode.episode_id}.png"
        episode_picture(backend, log, out_dir / "episodes" / name, short)


def _run_description(cfg: EdgeConfig, opts: RunOptions, info: dict, perception=None, vlm=None) -> dict:
    desc = dict(opts.perception.describe() if perception is None else perception.describe())
    desc.setdefault("short", desc.get("name", "unnamed perception"))
    if vlm is not None:  # the simulated VLM names its own qualities
        vlm_desc = vlm.describe()
        vlm_text, vlm_params = vlm_desc["summary"], vlm_desc["params"]
    elif cfg.vlm.enabled:
        vlm_text, vlm_params = f"remote VLM {cfg.vlm.model} at {cfg.vlm.base_url}", None
    else:
        vlm_text, vlm_params = "none (UCB only)", None
    return {
        "perception": desc,
        "vlm": vlm_text,
        "vlm_params": vlm_params,
        "gate_threshold": cfg.scoring.gate_threshold,
        "confirm_threshold": cfg.vlm.confirm_threshold if cfg.vlm.confirm_stops else None,
        "policy": cfg.decision.policy,
        "agents": opts.agents,
        "success_rule": opts.rule,
        "max_steps": opts.max_steps or cfg.nav.max_steps,
        "seed": opts.seed,
        "memory": cfg.memory.enabled,
        "distances": "geodesic to the goal's view points (GOAT-Bench VIEW_POINTS)",
        "measured_agent": "the agent that called STOP, else agent 0; p_k is its own path",
        **info,
    }


def _check_resume(path: Path, run_doc: dict, resume: bool) -> None:
    if not resume or not path.is_file():
        return
    before = json.loads(path.read_text())
    run_doc = json.loads(json.dumps(json_safe(run_doc)))  # tuples as lists, as they were stored
    differ = sorted(k for k in set(before) | set(run_doc) if before.get(k) != run_doc.get(k))
    if differ:
        raise ValueError(
            f"{path}: cannot resume, the run differs in {', '.join(differ)}; "
            "run again with the same options or choose another --out"
        )


def _metrics(outcomes: list[SubtaskOutcome], run_doc: dict, errors: list[dict], runlog=None) -> dict:
    m = aggregate(outcomes)
    m["run"] = run_doc
    m["errors"] = errors
    if runlog is not None:
        m["vlm_decisions"] = runlog.summary()
    return m
