"""bench/sim_targets.py: SR per seed, false stops over all subtasks and near-start exhaustions, counted
by hand on tiny cells written the way the harness writes them."""

from __future__ import annotations

from pathlib import Path

from bench import sim_targets
from sim_harness.metrics import SubtaskOutcome
from sim_harness.serial import write_rows


def _sub(k: int, outcome: str, start_m: float) -> SubtaskOutcome:
    """The outcome the metrics derive: stopped and succeeded, stopped and failed, or never stopped."""
    stopped, ok = outcome != "budget_exhausted", outcome == "success"
    return SubtaskOutcome("0", "scene_a", k, "object", "chair", stopped, ok, start_m, 4.0, 0.5, 500, 0)


def _cell(root: Path, name: str, outcomes: list[tuple[str, float]]) -> None:
    out = root / "ho" / name
    out.mkdir(parents=True)
    write_rows(out / "subtasks.csv", [_sub(k, o, d) for k, (o, d) in enumerate(outcomes)])


def test_counts_by_hand(tmp_path, capsys):
    # seed 0: 2 of 4 succeed, 1 false stop, 1 exhausted 2.9 m from the goal (near)
    seed0 = [("success", 1), ("success", 5), ("false_stop", 2), ("budget_exhausted", 2.9)]
    _cell(tmp_path, "ucb_n1_s0", seed0)
    # seed 1: 1 of 2, the exhaustion 3.0 m away is not near (< 3 m); seed 2 has not run
    _cell(tmp_path, "ucb_n1_s1", [("success", 1), ("budget_exhausted", 3.0)])
    assert sim_targets.main(["--matrix", str(tmp_path), "--sets", "ho", "--policies", "ucb,nf"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[2] == "| ho | ucb | 0.500 / 0.500 / - | 1/6 = 16.7 % | 1 |"
    assert len(lines) == 3  # nf never ran: no row


def test_a_missing_matrix_exits_2_naming_it(tmp_path, capsys):
    assert sim_targets.main(["--matrix", str(tmp_path / "nowhere")]) == 2
    assert "nowhere: no such matrix directory" in capsys.readouterr().err
