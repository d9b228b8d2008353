"""Harness robustness: an exception ends one episode, not the run; results are on disk as they are
produced; Ctrl-C loses nothing finished; ``--resume`` skips what is done and ends as a straight
run would."""

from __future__ import annotations

import csv
import json

import pytest

import sim_harness.runner as runner
import sim_harness.serial as serial
from sim_harness.cli import main
from tests.sim_helpers import small_profile

ORIG_OBSERVE = runner.EpisodeSim.observe


def _faults(interrupt: bool):
    """Episode 1 raises at its second subtask; with ``interrupt``, Ctrl-C hits episode 2 there."""

    def observe(self):
        if self._subtask.index == 1 and self._t == 1:
            if self.episode.episode_id == "1":
                raise RuntimeError("the renderer fell over\nand a second line")
            if self.episode.episode_id == "2" and interrupt:
                raise KeyboardInterrupt
        return ORIG_OBSERVE(self)

    return observe


def _rows(out):
    with (out / "subtasks.csv").open(newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A straight run and an interrupted-then-resumed one, with the same fault in episode 1."""
    tmp = tmp_path_factory.mktemp("robust")
    args = ["run", "--limit", "3", "--max-steps", "2", "--profile", str(small_profile(tmp))]
    mp = pytest.MonkeyPatch()
    try:
        mp.setattr(runner.EpisodeSim, "observe", _faults(interrupt=False))
        straight = tmp / "straight"
        rc_straight = main([*args, "--out", str(straight)])

        mp.setattr(runner.EpisodeSim, "observe", _faults(interrupt=True))
        cut = tmp / "cut"
        rc_cut = main([*args, "--out", str(cut)])
        rows_cut = _rows(cut)
        metrics_cut = json.loads((cut / "metrics.json").read_text())

        mp.setattr(runner.EpisodeSim, "observe", _faults(interrupt=False))
        ran = []
        real = runner.run_episode

        def counting(ep, *a, **kw):
            ran.append(ep.episode_id)
            return real(ep, *a, **kw)

        mp.setattr(serial, "run_episode", counting)
        rc_resume = main([*args, "--resume", str(cut)])
    finally:
        mp.undo()
    return {
        "args": args,
        "straight": straight,
        "cut": cut,
        "rc": (rc_straight, rc_cut, rc_resume),
        "rows_cut": rows_cut,
        "metrics_cut": metrics_cut,
        "ran_on_resume": ran,
    }


def test_an_episode_error_is_recorded_and_the_run_goes_on(runs):
    out = runs["straight"]
    assert runs["rc"][0] == 1  # non-zero at the end, after every episode ran
    m = json.loads((out / "metrics.json").read_text())
    assert m["n_episodes"] == 3 and m["n_errored_episodes"] == 1
    assert m["errors"] == [
        {
            "scene_id": "apt_0000.scene.json.gz",
            "episode_id": "1",
            "error": "RuntimeError: the renderer fell over",
        }
    ]
    rows = _rows(out)
    by_ep = {e: [r for r in rows if r["episode_id"] == e] for e in "012"}
    assert [r["outcome"] for r in by_ep["1"]][1:] == ["error"] * (len(by_ep["1"]) - 1)
    assert (
        by_ep["1"][0]["outcome"] != "error"
        and by_ep["1"][1]["error"] == "RuntimeError: the renderer fell over"
    )
    assert all(r["outcome"] != "error" for e in "02" for r in by_ep[e]) and by_ep["2"]  # it went on
    assert all(r["start_distance_m"] not in ("nan", "inf") for r in by_ep["1"])  # errors stay measured
    assert m["error_share"] > 0 and m["n_measured"] == len(rows)
    assert "Traceback" in (out / "errors.log").read_text()


def test_ctrl_c_loses_nothing_finished(runs):
    assert runs["rc"][1] == 130
    rows = runs["rows_cut"]
    eps = [r["episode_id"] for r in rows]
    # Episode 0 whole, episode 1 (errored) whole, episode 2's first subtask: each row on disk as it ended.
    assert eps.count("2") == 1 and eps.count("0") >= 5 and set(eps) == {"0", "1", "2"}
    assert runs["metrics_cut"]["n_episodes"] == 2 and runs["metrics_cut"]["n_errored_episodes"] == 1


def test_resume_skips_finished_episodes_and_matches_a_straight_run(runs):
    assert runs["rc"][2] == 1  # episode 1 still fails (errored episodes are retried on resume)
    assert runs["ran_on_resume"] == ["1", "2"]
    assert (runs["cut"] / "subtasks.csv").read_text() == (runs["straight"] / "subtasks.csv").read_text()
    straight = json.loads((runs["straight"] / "metrics.json").read_text())
    resumed = json.loads((runs["cut"] / "metrics.json").read_text())
    assert {k: v for k, v in resumed.items() if k != "run"} == {
        k: v for k, v in straight.items() if k != "run"
    }


def test_resume_refuses_other_options(runs, capsys):
    args = [a if a != "2" else "3" for a in runs["args"]]  # --max-steps 3
    assert main([*args, "--resume", str(runs["cut"])]) == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith("sim_harness: ") and "cannot resume" in last and "max_steps" in last
