"""``sim_harness run --workers K``: episodes in a pool of K persistent spawned processes.

Each worker starts once and rebuilds the run once, from the run's command-line arguments (plain
values: strings, numbers, lists, sent as one JSON text when it starts) with the same
``run_setup.setup_run`` the serial run uses: its own config, backend, perception and, for ``--vlm
sim``, its own simulated VLM server (the simulated model answers as a pure function of the prompt, so
every server answers alike). It is then handed episodes one at a time, longest first (the step counts
of an earlier run's ``subtasks.csv`` where given, else the subtask count), so that no worker is left
with a long episode at the end while the other idles. A job names an episode by (scene id, episode
id); the worker runs it with ``runner.run_episode`` exactly as the serial loop does, draws the
episode's picture itself, and hands back one JSON text: the subtask outcomes, the error if any, the
episode's decision-log lines (``decisions``, ``detections``, ``confirms``) as written text, and the
counts behind the run's decision summary. Nothing else crosses the process boundary, in either
direction: no objects, no pickled state. ``serial.run`` writes each record as it arrives (so a crash
loses nothing finished) and puts the files in episode order at the end: they are those of a serial run.

Workers are single-threaded (BLAS/OpenMP, OpenCV and onnxruntime's intra-op pool at one thread): K
workers on K cores would otherwise run K x cores threads that preempt each other. Workers ignore
SIGINT: Ctrl-C reaches the parent, which keeps every finished episode and ends the workers. A worker
that dies (killed, out of memory) breaks the pool: its episode and those not yet finished are
recorded as failed with one line each (``worker failed: BrokenProcessPool: ...``), the run writes
its results and exits non-zero, and ``--resume`` runs those episodes again.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import contextlib
import csv
import dataclasses
import io
import json
import math
import multiprocessing
import os
import signal
import tempfile
import traceback
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

from sim_harness.decision_log import LOGS, RunLog
from sim_harness.episodes import Episode
from sim_harness.metrics import SubtaskOutcome

# Read by the BLAS / OpenMP runtimes when numpy, scipy and onnxruntime load: a spawned worker imports
# them before any of our code runs, so the pool sets these for the children when it starts them.
THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")

_WORKER: dict = {}  # this worker process's run: its arguments at start, the run built on its first job


class _BufferedRunLog(RunLog):
    """A ``RunLog`` that writes its lines to memory: a worker hands them back per episode."""

    def __init__(self, cfg, vlm):
        with tempfile.TemporaryDirectory() as d:
            super().__init__(Path(d), cfg, vlm)
            self.close()
        self.files = {name: io.StringIO() for name in LOGS}

    def take(self) -> tuple[dict[str, str], dict, list[float]]:
        out = ({n: f.getvalue() for n, f in self.files.items()}, dict(self.counts), self.waits)
        self.files = {name: io.StringIO() for name in LOGS}
        self.counts, self.waits = Counter(), []
        return out


def _start_worker(args: str) -> None:
    """A worker's start: ignore SIGINT (the parent handles Ctrl-C) and keep the run's arguments."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _WORKER.clear()
    _WORKER["args"] = json.loads(args)


@contextlib.contextmanager
def single_threaded_children() -> Iterator[None]:
    """Processes started inside inherit one-thread BLAS/OpenMP settings (unless the user set them)."""
    added = [k for k in THREAD_ENV if k not in os.environ]
    os.environ.update({k: "1" for k in added})
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


def _build(args: dict) -> dict:
    import cv2

    from sim_harness.run_setup import select_episodes, setup_run

    cv2.setNumThreads(1)  # OpenCV's own pool: one thread per worker, the workers are the parallelism
    ns = argparse.Namespace(**args)
    cfg, opts, backend, perception, vlm = setup_run(ns, intra_op_threads=1)
    episodes = {(e.scene_id, e.episode_id): e for e in select_episodes(ns)}
    return {
        "cfg": cfg,
        "opts": opts,
        "backend": backend,
        "perception": perception,
        "vlm": vlm,
        "episodes": episodes,
        "runlog": _BufferedRunLog(cfg, vlm),
        "out": Path(args["out"]),
        "pictures": args.get("pictures", True),
    }


def run_job(job: str) -> str:
    """One episode in this worker: ``{"scene_id", "episode_id", "short"}`` in, the record out (JSON).
    The run is built on the first job, from the arguments the worker started with (or the job's own
    ``args``), and kept for every later one."""
    from sim_harness.runner import episode_picture_for, run_episode

    spec = json.loads(job)
    key = (spec["scene_id"], spec["episode_id"])
    try:
        if "run" not in _WORKER:
            _WORKER["run"] = _build(spec.get("args") or _WORKER["args"])
        w = _WORKER["run"]
        ep = w["episodes"][key]
    except Exception as exc:  # the worker could not rebuild the run: this episode fails, the run goes on
        return json.dumps({"error": f"worker setup failed: {exc}", "trace": traceback.format_exc()})
    vlm_model = getattr(w["vlm"], "model", None)
    if vlm_model is not None:
        vlm_model.stats = Counter()
    log = run_episode(
        ep, w["backend"], w["cfg"], w["opts"], None, w["perception"], observer=w["runlog"], record_errors=True
    )
    logs, counts, waits = w["runlog"].take()
    if w["pictures"]:
        episode_picture_for(w["backend"], log, w["out"], spec["short"])
    return json.dumps(
        {
            "error": log.error,
            "trace": log.trace,
            "outcomes": [dataclasses.asdict(o) for o in log.outcomes],
            "logs": logs,
            "counts": counts,
            "waits": waits,
            "vlm_counts": {} if vlm_model is None else dict(vlm_model.stats),
        }
    )


def episode_costs(episodes: list[Episode], previous: Path | None = None) -> dict[tuple[str, str], float]:
    """How long each episode is expected to take, to hand out the longest first: its rendered steps in
    an earlier run's ``subtasks.csv`` (``previous``, a result directory) where that ran it, else its
    subtask count times that run's mean steps per subtask (1 without one)."""
    steps: dict[tuple[str, str], int] = {}
    subtasks = 0
    path = None if previous is None else Path(previous) / "subtasks.csv"
    if path is not None and path.is_file():
        with path.open(newline="") as f:
            for row in csv.DictReader(f):
                key = (row["scene_id"], row["episode_id"])
                steps[key] = steps.get(key, 0) + int(row["steps"]) + 1
                subtasks += 1
    per_subtask = sum(steps.values()) / subtasks if subtasks else 1.0
    keys = {(e.scene_id, e.episode_id): len(e.subtasks) for e in episodes}
    return {key: float(steps.get(key, n * per_subtask)) for key, n in keys.items()}


def longest_first(episodes: list[Episode], costs: dict[tuple[str, str], float]) -> list[Episode]:
    """The order the pool hands episodes out in: by expected cost, longest first (ties in run order)."""
    return sorted(episodes, key=lambda e: -costs.get((e.scene_id, e.episode_id), 0.0))


def outcomes_of(record: dict) -> list[SubtaskOutcome]:
    return [SubtaskOutcome(**o) for o in record.get("outcomes", [])]


def failed_record(ep: Episode, message: str, trace: str = "") -> dict:
    """The record of an episode whose worker gave no answer: every subtask an error."""
    from sim_harness.runner import error_outcome

    outs = [error_outcome(ep, s, message, math.nan, math.nan) for s in ep.subtasks]
    return {"error": message, "trace": trace, "outcomes": [dataclasses.asdict(o) for o in outs]}


def absorb(runlog: RunLog, record: dict) -> None:
    """A worker's decision-log lines and counts into the run's own log (in episode order)."""
    for name, text in record.get("logs", {}).items():
        if text:
            runlog.files[name].write(text)
            runlog.files[name].flush()
    runlog.counts.update(record.get("counts", {}))
    runlog.waits.extend(float(v) for v in record.get("waits", []))


class EpisodePool:
    """K persistent spawned worker processes that run episodes from the run's plain arguments.
    ``costs``: each episode's expected cost (``episode_costs``); the longest are handed out first."""

    def __init__(self, args: dict, workers: int, costs: dict[tuple[str, str], float] | None = None):
        self.args, self.workers, self.costs = dict(args), workers, costs
        self._executor: cf.ProcessPoolExecutor | None = None
        self._futures: dict[cf.Future, Episode] = {}

    def start(self, episodes: list[Episode], out_dir: Path, short: str, pictures: bool) -> None:
        if not episodes:
            return
        args = {**self.args, "out": str(out_dir), "pictures": pictures, "resume": None}
        costs = self.costs if self.costs is not None else episode_costs(episodes)
        with single_threaded_children():  # the executor starts its processes in submit()
            self._executor = cf.ProcessPoolExecutor(
                min(self.workers, len(episodes)),  # no idle processes to start
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_start_worker,
                initargs=(json.dumps(args),),
            )
            # Handed out one at a time in submission order, to whichever worker is free.
            for ep in longest_first(episodes, costs):
                job = json.dumps({"scene_id": ep.scene_id, "episode_id": ep.episode_id, "short": short})
                self._futures[self._executor.submit(run_job, job)] = ep

    def completed(self) -> Iterator[tuple[Episode, dict]]:
        """(episode, record) as the workers finish them, in any order."""
        for fut in cf.as_completed(list(self._futures)):
            yield self._answer(fut)

    def finished_now(self) -> Iterator[tuple[Episode, dict]]:
        """The episodes already finished, without waiting (after Ctrl-C: what is kept)."""
        for fut in [f for f in self._futures if f.done() and not f.cancelled()]:
            yield self._answer(fut)

    def _answer(self, fut: cf.Future) -> tuple[Episode, dict]:
        ep = self._futures.pop(fut)
        try:
            return ep, json.loads(fut.result())
        except Exception as exc:  # the worker died (BrokenProcessPool) or answered nonsense
            from sim_harness.runner import one_line

            return ep, failed_record(ep, f"worker failed: {one_line(exc)}", traceback.format_exc())

    def close(self) -> None:
        """Cancel what has not started and end the workers (also those mid-episode, after Ctrl-C)."""
        ex, self._executor = self._executor, None
        if ex is None:
            return
        if not self._futures:  # every job answered: the workers are idle and exit
            ex.shutdown(wait=True)
            return
        # Mid-run (Ctrl-C, an error here): the workers ignore SIGINT and would finish their episode
        # first. concurrent.futures has no public way to stop a running job before Python 3.14.
        procs = list((getattr(ex, "_processes", None) or {}).values())
        ex.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            if p.is_alive():
                p.terminate()
        for p in procs:
            p.join(timeout=5)
        self._futures.clear()
