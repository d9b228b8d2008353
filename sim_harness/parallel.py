"""``sim_harness run --workers K``: episodes in a pool of K spawned processes.

Each worker rebuilds the run from the run's command-line arguments (plain values: strings, numbers,
lists) with the same ``run_setup.setup_run`` the serial run uses: its own config, backend, perception and,
for ``--vlm sim``, its own simulated VLM server (the simulated model answers as a pure function of
the prompt, so every server answers alike). A job names an episode by (scene id, episode id); the
worker runs it with ``runner.run_episode`` exactly as the serial loop does, draws the episode's
picture itself, and hands back one JSON text: the subtask outcomes, the error if any, the episode's
decision-log lines (``decisions``, ``detections``, ``confirms``) as written text, and the counts
behind the run's decision summary. Nothing else crosses the process boundary, in either direction:
no objects, no pickled state. ``serial.run`` puts the records back in episode order, so the files
are those of a serial run.

Workers ignore SIGINT: Ctrl-C reaches the parent, which keeps every finished episode and ends the
workers. A worker that dies (killed, out of memory) breaks the pool: its episode and those not yet
finished are recorded as failed with one line each (``worker failed: BrokenProcessPool: ...``), the
run writes its results and exits non-zero, and ``--resume`` runs those episodes again.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import dataclasses
import io
import json
import math
import multiprocessing
import signal
import tempfile
import traceback
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

from sim_harness.decision_log import LOGS, RunLog
from sim_harness.episodes import Episode
from sim_harness.metrics import SubtaskOutcome

_WORKER: dict = {}  # the worker process's run: built on its first job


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


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _build(args: dict) -> dict:
    from sim_harness.run_setup import select_episodes, setup_run

    ns = argparse.Namespace(**args)
    cfg, opts, backend, perception, vlm = setup_run(ns)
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
    """One episode in this worker: ``{"scene_id", "episode_id", "short"}`` in, the record out (JSON)."""
    from sim_harness.runner import episode_picture_for, run_episode

    spec = json.loads(job)
    key = (spec["scene_id"], spec["episode_id"])
    try:
        if not _WORKER:
            _WORKER.update(_build(spec["args"]))
        w = _WORKER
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
    """K spawned worker processes that run episodes from the run's plain arguments."""

    def __init__(self, args: dict, workers: int):
        self.args, self.workers = dict(args), workers
        self._executor: cf.ProcessPoolExecutor | None = None
        self._futures: dict[cf.Future, Episode] = {}

    def start(self, episodes: list[Episode], out_dir: Path, short: str, pictures: bool) -> None:
        if not episodes:
            return
        args = {**self.args, "out": str(out_dir), "pictures": pictures, "resume": None}
        self._executor = cf.ProcessPoolExecutor(
            min(self.workers, len(episodes)),  # no idle processes to start
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_ignore_sigint,
        )
        for ep in episodes:
            job = json.dumps(
                {"args": args, "scene_id": ep.scene_id, "episode_id": ep.episode_id, "short": short}
            )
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
