"""bench/sim_table.py's intervals: episodes resampled with their subtasks, seeds within themselves, pairs
on the same draws; worked by hand on tiny runs written the way the harness writes them."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bench import sim_table
from bench._bootstrap import Episode, difference_intervals, draws, point, resampled, row_intervals
from sim_harness.metrics import SubtaskOutcome
from sim_harness.serial import write_rows


def _sub(ep: str, k: int, success: bool, d: float = 2.0, p: float = 4.0) -> SubtaskOutcome:
    """A subtask of episode ``ep``; a success at d = 2 m after 4 m has SPL 0.5."""
    return SubtaskOutcome(ep, "scene_a", k, "object", "chair", success, success, d, p, 0.5, 10, 0)


def _run(tmp_path: Path, name: str, episodes: dict[str, list[bool]], unreachable: str = "") -> Path:
    """A run directory whose subtasks.csv holds ``episodes`` (id -> successes), plus one unreachable
    (infinite start distance, a failure) subtask in episode ``unreachable``."""
    out = tmp_path / name
    out.mkdir()
    rows = [_sub(ep, k, ok) for ep, oks in episodes.items() for k, ok in enumerate(oks)]
    if unreachable:
        rows.append(_sub(unreachable, 9, False, d=math.inf))
    write_rows(out / "subtasks.csv", rows)
    return out


def test_all_successes_give_the_interval_1_1(tmp_path):
    seed = sim_table.read_seed(_run(tmp_path, "r", {"0": [True, True], "1": [True], "2": [True, True, True]}))
    ci = row_intervals([seed])
    assert (ci["sr"].point, ci["sr"].lo, ci["sr"].hi) == (1.0, 1.0, 1.0)
    assert (ci["spl"].point, ci["spl"].lo, ci["spl"].hi) == (0.5, 0.5, 0.5)  # every SPL is 2 / 4


def test_unreachable_and_unmeasured_subtasks_count_in_the_denominator(tmp_path):
    seed = sim_table.read_seed(_run(tmp_path, "r", {"0": [True], "1": [True]}, unreachable="1"))
    assert [(e.key[1], e.n, e.success, e.spl) for e in seed] == [("0", 1, 1.0, 0.5), ("1", 2, 1.0, 0.5)]
    assert point([seed]) == {"sr": pytest.approx(2 / 3), "spl": pytest.approx(1 / 3)}


def test_hand_worked_two_episodes():
    """E1: two successes (SPL 0.5 each), E2: one failure. Point SR = 2/3 (a ratio over subtasks, not the
    mean 1/2 of the episodes' rates). A resample of two episodes is {E1, E1}: 4/4 = 1 (p 1/4), {E1, E2}:
    2/3 (p 1/2), {E2, E2}: 0/2 = 0 (p 1/4); SPL 2/4, 1/3, 0 likewise."""
    row = [[Episode(("s", "1"), 2, 2.0, 1.0), Episode(("s", "2"), 1, 0.0, 0.0)]]
    assert point(row) == {"sr": pytest.approx(2 / 3), "spl": pytest.approx(1 / 3)}
    stats = resampled(row, draws(row, np.random.default_rng(0), 2000))
    values, counts = np.unique(np.round(stats["sr"], 9), return_counts=True)
    assert values.tolist() == [0.0, round(2 / 3, 9), 1.0]
    assert counts / 2000 == pytest.approx([0.25, 0.5, 0.25], abs=0.04)  # 4 sigma of 2000 draws
    assert set(np.round(stats["spl"], 9)) == {0.0, round(1 / 3, 9), 0.5}
    ci = row_intervals(row)
    assert (ci["sr"].lo, ci["sr"].hi) == (0.0, 1.0)
    assert (ci["spl"].lo, ci["spl"].hi) == (0.0, 0.5)
    # At 40 %: the 30th and 70th percentiles both fall on the middle atom (cdf 1/4 below it, 3/4 at it).
    narrow = row_intervals(row, level=0.4)["sr"]
    assert narrow.lo == pytest.approx(2 / 3) and narrow.hi == pytest.approx(2 / 3)


def test_seeds_are_resampled_within_themselves():
    """Seed A succeeds on both its episodes, seed B on neither: every resample draws two episodes from
    each, so pooled SR is 2/4 on every draw. Pooling the episodes first would give (0.25, 0.75) or wider."""
    a = [Episode(("s", "1"), 1, 1.0, 0.5), Episode(("s", "2"), 1, 1.0, 0.5)]
    b = [Episode(("s", "1"), 1, 0.0, 0.0), Episode(("s", "2"), 1, 0.0, 0.0)]
    ci = row_intervals([a, b])
    assert (ci["sr"].point, ci["sr"].lo, ci["sr"].hi) == (0.5, 0.5, 0.5)
    assert (ci["spl"].point, ci["spl"].lo, ci["spl"].hi) == (0.25, 0.25, 0.25)


def test_identical_rows_differ_by_0_0_and_are_paired(tmp_path):
    d = _run(tmp_path, "r", {"0": [True, False], "1": [False], "2": [True, True]})
    row = [sim_table.read_seed(d)]
    ci, paired = difference_intervals(row, row)
    assert paired
    assert all((ci[m].point, ci[m].lo, ci[m].hi) == (0.0, 0.0, 0.0) for m in ("sr", "spl"))


def test_pairing_needs_the_same_episodes():
    """A beats B on E3 only. Paired, the difference is (draws of E3) / 3, so never below 0; on other
    episodes (unpaired) the draws are independent and the interval reaches below 0."""
    oks_a, oks_b = (1.0, 0.0, 1.0), (1.0, 0.0, 0.0)
    a = [[Episode(("s", str(i)), 1, ok, ok / 2) for i, ok in enumerate(oks_a)]]
    b = [[Episode(("s", str(i)), 1, ok, ok / 2) for i, ok in enumerate(oks_b)]]
    b_elsewhere = [[Episode(("t", str(i)), 1, ok, ok / 2) for i, ok in enumerate(oks_b)]]
    ci, paired = difference_intervals(a, b)
    assert paired and ci["sr"].point == pytest.approx(1 / 3)
    # P(no draw of E3) = 8/27 > 2.5 %: lo 0; P(three) = 1/27 = 3.7 % > 2.5 %: hi 1, but < 5 %: hi 2/3 at 90 %.
    assert (ci["sr"].lo, ci["sr"].hi) == (0.0, 1.0)
    assert difference_intervals(a, b, level=0.9)[0]["sr"].hi == pytest.approx(2 / 3)
    ci_u, paired_u = difference_intervals(a, b_elsewhere)
    assert not paired_u and ci_u["sr"].point == pytest.approx(1 / 3)
    assert ci_u["sr"].lo < 0 < ci_u["sr"].hi


_episodes = st.lists(
    st.tuples(st.integers(1, 5), st.floats(0, 1)), min_size=1, max_size=8
)  # (subtasks, success share)


def _row(seeds: list[list[tuple[int, float]]]) -> list[list]:
    return [
        [Episode(("s", str(i)), n, float(round(n * q)), round(n * q) * 0.4) for i, (n, q) in enumerate(eps)]
        for eps in seeds
    ]


@settings(max_examples=60, derandomize=True)
@given(st.lists(_episodes, min_size=1, max_size=3), st.lists(_episodes, min_size=1, max_size=3))
def test_intervals_contain_the_point_estimate(seeds_a, seeds_b):
    a, b = _row(seeds_a), _row(seeds_b)
    for iv in [
        *row_intervals(a, resamples=300).values(),
        *difference_intervals(a, b, resamples=300)[0].values(),
    ]:
        assert iv.lo - 1e-12 <= iv.point <= iv.hi + 1e-12


def test_cli_rows_sets_seeds_and_a_difference(tmp_path, capsys):
    nf = [_run(tmp_path, f"nf{s}", {"0": [True, False], "1": [False, False]}) for s in (0, 1)]
    ag = [_run(tmp_path, f"ag{s}", {"0": [True, True], "1": [True, False]}) for s in (0, 1)]
    argv = ["--row", f"NF={nf[0]},{nf[1]}:held_out", "--row", f"AG={ag[0]},{ag[1]}:tuning", "--diff", "AG,NF"]
    assert sim_table.main(argv) == 0
    lines = capsys.readouterr().out.splitlines()
    cells = {
        ln.split("|")[1].strip(): [c.strip() for c in ln.strip("|").split("|")] for ln in lines if "|" in ln
    }
    assert cells["NF"][:5] == ["NF", "held out", "2", "4", "8"] and cells["NF"][5].startswith("0.250 [")
    assert cells["AG"][:5] == ["AG", "tuning", "2", "4", "8"] and cells["AG"][5].startswith("0.750 [")
    assert cells["AG − NF"][1] == "paired (same episodes)" and cells["AG − NF"][2].startswith("0.500 [")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--row", "A=out/x"], "expected NAME=DIR[,DIR...]:tuning or :held_out"),
        (["--row", "A=out/x:test"], "the set must be tuning or held_out, not 'test'"),
        (["--row", "A=out/x:tuning", "--diff", "A,B"], "--diff 'A,B': expected A,B, two --row names (A)"),
        (["--row", "A=nowhere:tuning"], "nowhere: no subtasks.csv"),
        ([], "give result directories or --row"),
    ],
)
def test_cli_mistakes_exit_2_with_one_line(argv, message, capsys):
    assert sim_table.main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_a_success_whose_start_was_unreachable_is_a_failure_as_the_metrics_count_it(tmp_path):
    from sim_harness.metrics import aggregate

    out = tmp_path / "r"
    out.mkdir()
    rows = [_sub("0", 0, True), _sub("0", 1, True, d=math.inf)]  # a STOP by the goal, infinite d_k
    write_rows(out / "subtasks.csv", rows)
    seed = sim_table.read_seed(out)
    assert [(e.n, e.success) for e in seed] == [(2, 1.0)]
    assert point([seed])["sr"] == aggregate(rows)["subtask_sr"] == 0.5
