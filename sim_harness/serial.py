"""A run of GOAT-Bench episodes, one after another (or on ``parallel``'s workers): write the results.

Results are written as they are produced: one ``subtasks.csv`` row per finished subtask (flushed),
``metrics.json`` after every episode (atomically). An exception inside an episode ends only that
episode: it is recorded as failed with the error's one-line message (full traceback in
``errors.log``) and the run goes on. ``resume=True`` keeps the complete episodes of an earlier
run in the same directory (same options) and runs the rest. One episode is ``runner.py``'s.
"""

from __future__ import annotations

import csv
import json
import os
import sys
import time
from collections import Counter
from pathlib import Path

from edge.config.schema import EdgeConfig
from sim_harness.backend import Backend
from sim_harness.decision_log import LOG_FILES
from sim_harness.episodes import Episode
from sim_harness.metrics import (
    CSV_FIELDS,
    SubtaskOutcome,
    aggregate,
    json_safe,
    outcome_from_row,
    subtask_row,
)
from sim_harness.recording import Recorder
from sim_harness.runner import RunOptions, episode_picture_for, run_episode


class Progress:
    """A one-line progress bar on stderr (no dependency): the ``sys.stderr`` of when the run starts,
    not of when this module was first imported (which a test's captured, since closed, stream may be)."""

    def __init__(self, total: int, stream=None):
        self.stream = sys.stderr if stream is None else stream
        self.total, self.t0, self.done = total, time.perf_counter(), 0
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
    worker processes; their results are written as they arrive and put in episode order at the
    end, as a serial run writes them (with ``record_first``, the recorded first episode runs here
    meanwhile). The pool is closed on return."""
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
    if resume or pool is not None:  # the files of a serial, straight run: in episode order
        outcomes = _in_episode_order(out_dir, episodes, outcomes, errors)
        metrics = _metrics(outcomes, run_doc, errors, runlog)
        _write_json(out_dir / "metrics.json", metrics)
    return metrics


def _run_pooled(pool, todo, here, out_dir, short, pictures, finished, results, runlog) -> None:
    """The episodes in ``todo`` on the pool's workers (longest first), each written as it arrives, so a
    crash or Ctrl-C loses nothing finished; ``run`` then puts the files in episode order (a serial
    run's). ``here``: the first episode runs in this process (it is recorded). The judge's waits are
    put back in episode order too, so their summary is a serial run's to the last bit."""
    from sim_harness.parallel import absorb, outcomes_of

    local = todo[:1] if here is not None and todo and todo[0][0] == 0 else []
    remote = [ep for _, ep in todo[len(local) :]]
    waits: dict[tuple[str, str], list[float]] = {}

    def write(ep: Episode, rec: dict) -> None:
        new = outcomes_of(rec)
        for o in new:
            results.append(o)
        absorb(runlog, rec)
        waits[(ep.scene_id, ep.episode_id)] = [float(v) for v in rec.get("waits", [])]
        finished(ep, new, rec.get("error", ""), rec.get("trace", ""), rec.get("vlm_counts") or {})

    pool.start(remote, out_dir, short, pictures)
    before = list(runlog.waits)
    try:
        for k, ep in local:
            here(k, ep)
        before = list(runlog.waits)  # the kept episodes' (on resume) and the local one's
        for ep, rec in pool.completed():
            write(ep, rec)
    finally:
        for ep, rec in pool.finished_now():
            write(ep, rec)
        # as they arrived until now; in episode order from here on
        runlog.waits = before + [w for ep in remote for w in waits.get((ep.scene_id, ep.episode_id), [])]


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
