"""The ``--workers`` pool's scheduling: episodes handed out longest first (by an earlier run's steps,
else subtask count), workers started single-threaded, and records written the moment they arrive
(a crash loses nothing finished) then put in episode order at the end."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from sim_harness.cli import build_parser, worker_args
from sim_harness.episodes import load_episodes
from sim_harness.parallel import (
    THREAD_ENV,
    EpisodePool,
    episode_costs,
    longest_first,
    single_threaded_children,
)
from sim_harness.paths import BUNDLED_EPISODES
from sim_harness.runner import RunOptions, error_outcome
from sim_harness.serial import run
from tests.sim_helpers import small_cfg, small_profile


@pytest.fixture(scope="module")
def episodes():
    return load_episodes(BUNDLED_EPISODES)[:3]


def _key(ep) -> tuple[str, str]:
    return ep.scene_id, ep.episode_id


def test_costs_are_an_earlier_runs_steps_else_subtasks_times_its_mean(episodes, tmp_path):
    a, b, c = episodes
    assert [len(e.subtasks) for e in episodes] == [5, 6, 7]
    assert episode_costs(episodes) == {_key(a): 5.0, _key(b): 6.0, _key(c): 7.0}
    with (tmp_path / "subtasks.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["scene_id", "episode_id", "steps"])
        w.writerows([[a.scene_id, a.episode_id, 9], [a.scene_id, a.episode_id, 19]])
        w.writerow([b.scene_id, b.episode_id, 39])
    costs = episode_costs(episodes, tmp_path)  # 70 rendered steps over 3 subtasks
    assert costs[_key(a)] == 30.0 and costs[_key(b)] == 40.0
    assert costs[_key(c)] == pytest.approx(7 * 70 / 3)
    assert longest_first(episodes, costs) == [c, b, a]
    assert longest_first(episodes, {_key(a): 2.0, _key(b): 2.0, _key(c): 1.0}) == [a, b, c]  # ties: run order
    assert episode_costs(episodes, tmp_path / "nothing here") == episode_costs(episodes)


def test_one_worker_answers_in_the_order_it_was_handed_the_episodes(episodes, tmp_path):
    args = build_parser().parse_args(
        ["run", "--limit", "3", "--max-steps", "2", "--profile", str(small_profile(tmp_path))]
    )
    a, b, c = episodes
    pool = EpisodePool(worker_args(args), 1, costs={_key(a): 1.0, _key(b): 3.0, _key(c): 2.0})
    try:
        pool.start(episodes, tmp_path, "x", pictures=False)
        answers = list(pool.completed())
    finally:
        pool.close()
    assert [ep for ep, _ in answers] == [b, c, a]
    for ep, rec in answers:
        assert rec["error"] == "" and len(rec["outcomes"]) == len(ep.subtasks)
        assert all(o["steps"] <= 2 for o in rec["outcomes"])


def test_children_start_single_threaded_and_the_parent_keeps_its_settings(monkeypatch):
    for k in THREAD_ENV:
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("MKL_NUM_THREADS", "3")  # the user's own choice stays
    show = f"import os, json; print(json.dumps([os.environ.get(k) for k in {THREAD_ENV!r}]))"
    with single_threaded_children():
        seen = json.loads(subprocess.run([sys.executable, "-c", show], capture_output=True).stdout)
    assert dict(zip(THREAD_ENV, seen, strict=True)) == {
        "OMP_NUM_THREADS": "1",
        "OPENBLAS_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "3",
        "NUMEXPR_NUM_THREADS": "1",
    }
    assert [os.environ.get(k) for k in THREAD_ENV] == [None, None, "3", None]


class _ReversePool:
    """A pool whose episodes come back last first; ``check(k)`` runs before the k-th answer is asked
    for, ``stop_after`` answers end in Ctrl-C."""

    def __init__(self, check, stop_after: int | None = None, waits: list[list[float]] | None = None):
        self.check, self.stop_after, self.order, self.waits = check, stop_after, [], waits

    def start(self, order, out_dir, short, pictures) -> None:
        self.order = list(order)

    def completed(self):
        for k, ep in enumerate(reversed(self.order)):
            self.check(k)
            if k == self.stop_after:
                raise KeyboardInterrupt
            outs = [
                dataclasses.replace(error_outcome(ep, s, "", 1.0, 0.5), steps=3, path_length_m=0.75)
                for s in ep.subtasks
            ]
            waits = [] if self.waits is None else self.waits[self.order.index(ep)]
            yield ep, {"error": "", "outcomes": [dataclasses.asdict(o) for o in outs], "waits": waits}

    def finished_now(self):
        return iter(())

    def close(self) -> None:
        pass


def _rows(out: Path) -> list[tuple[str, str]]:
    with (out / "subtasks.csv").open(newline="") as f:
        return [(r["episode_id"], r["index"]) for r in csv.DictReader(f)]


def _pooled(episodes, out: Path, pool) -> dict:
    return run(episodes, None, small_cfg(), RunOptions(max_steps=2), out, pictures=False, pool=pool)


def test_each_record_is_written_when_it_arrives_and_the_run_ends_in_episode_order(episodes, tmp_path):
    out = tmp_path / "run"
    seen: list[list[str]] = []
    # The judge's waits: their mean is 0 summed in episode order, 1/3 in the order they arrive.
    waits = [[1.0], [1e16], [-1e16]]
    m = _pooled(episodes, out, _ReversePool(lambda k: seen.append([e for e, _ in _rows(out)]), waits=waits))
    b, c = episodes[1].episode_id, episodes[2].episode_id
    assert seen == [[], [c] * 7, [c] * 7 + [b] * 6]  # on disk before the next answer is waited for
    assert _rows(out) == [(e.episode_id, str(s.index)) for e in episodes for s in e.subtasks]
    assert m["n_episodes"] == 3 and m["n_subtasks"] == 18
    assert m["vlm_decisions"]["wait_s"]["mean"] == 0.0 and m["vlm_decisions"]["wait_s"]["n"] == 3
    assert json.loads((out / "metrics.json").read_text())["n_subtasks"] == 18


def test_ctrl_c_keeps_the_records_that_arrived(episodes, tmp_path):
    out = tmp_path / "cut"
    with pytest.raises(KeyboardInterrupt):
        _pooled(episodes, out, _ReversePool(lambda k: None, stop_after=2))
    c, b = episodes[2].episode_id, episodes[1].episode_id
    assert [e for e, _ in _rows(out)] == [c] * 7 + [b] * 6
    m = json.loads((out / "metrics.json").read_text())
    assert m["n_episodes"] == 2 and m["n_subtasks"] == 13


def test_schedule_from_hands_the_pool_an_earlier_runs_steps(episodes, tmp_path, monkeypatch):
    import sim_harness.parallel as parallel
    import sim_harness.serial as serial
    from sim_harness.cli import main

    pools: list[dict | None] = []

    class Pool:
        def __init__(self, args, workers, costs=None):
            pools.append(costs)

    def fake_run(*args, **kwargs) -> dict:
        return {"run": {"perception": {"short": "x"}, "vlm": ""}, "errors": []}

    monkeypatch.setattr(parallel, "EpisodePool", Pool)
    monkeypatch.setattr(serial, "run", fake_run)
    a = episodes[0]
    with (tmp_path / "subtasks.csv").open("w", newline="") as f:
        csv.writer(f).writerows([["scene_id", "episode_id", "steps"], [a.scene_id, a.episode_id, 99]])
    base = ["run", "--limit", "3", "--workers", "2", "--out", str(tmp_path / "out")]
    assert main([*base, "--schedule-from", str(tmp_path)]) == 0
    assert main(base) == 0
    assert pools[0] == {_key(a): 100.0, _key(episodes[1]): 600.0, _key(episodes[2]): 700.0}
    assert pools[1] is None  # the pool falls back on subtask counts
