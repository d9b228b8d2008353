"""Metric branches on hand-worked numbers: 0 < d <= 1 m (not the d <= 0 branch), the empty and
single-subtask aggregates, a team of fully successful episodes, the step statistics and their
histogram edges, strict-JSON output and reading back rows that lack optional columns."""

from __future__ import annotations

import math

import pytest
from test_sim_metrics import _o

from sim_harness.metrics import (
    SPL,
    SoftSPL,
    aggregate,
    json_safe,
    outcome_from_row,
    subtask_row,
)


def test_a_start_distance_under_one_metre_is_an_ordinary_ratio():
    # d = 0.5 m is positive: SPL = d / max(d, p), not the d <= 0 rule.
    assert SPL.value(_o(True, True, 0.5, 0.5, 0.1)) == pytest.approx(1.0)
    assert SPL.value(_o(True, True, 0.5, 2.0, 0.1)) == pytest.approx(0.25)
    assert SPL.value(_o(True, True, 0.5, 0.0, 0.1)) == pytest.approx(1.0)
    # SoftSPL = (1 - 0.1 / 0.5) * 0.5 / 2.0 = 0.2, not SPL's 0.25.
    assert SoftSPL.value(_o(True, True, 0.5, 2.0, 0.1)) == pytest.approx(0.2)
    assert SoftSPL.value(_o(False, True, 0.8, 0.8, 0.2)) == pytest.approx(0.75)


def test_empty_and_single_subtask_aggregates():
    assert aggregate([]) == {"n_subtasks": 0, "n_episodes": 0, "n_measured": 0}
    m = aggregate([_o(True, True, 4.0, 5.0, 0.5, steps=42)])
    assert (m["n_subtasks"], m["n_measured"], m["n_episodes"]) == (1, 1, 1)
    assert (m["subtask_sr"], m["episode_sr"]) == (1.0, 1.0)
    assert m["spl"] == pytest.approx(0.8)
    assert m["steps"]["mean"] == 42.0 and m["steps"]["p50"] == 42.0


def test_episode_success_rate_counts_fully_successful_episodes():
    outs = [
        _o(True, True, 2.0, 2.0, 0.1, episode_id="a"),
        _o(True, True, 3.0, 3.0, 0.2, episode_id="a", index=1),
        _o(True, True, 2.0, 2.0, 0.1, episode_id="b"),
        _o(False, False, 2.0, 2.0, 1.5, episode_id="b", index=1),
    ]
    m = aggregate(outs)
    assert m["episode_sr"] == pytest.approx(0.5) and m["subtask_sr"] == pytest.approx(0.75)
    every = aggregate(outs[:3])
    assert every["episode_sr"] == 1.0
    # No failure at all: every failure share is 0, not a division by zero.
    assert every["false_stop_share"] == every["budget_exhausted_share"] == every["error_share"] == 0.0


def test_step_statistics_and_histogram_edges_by_hand():
    steps = [0, 100, 200, 300, 400, 500, 30]
    m = aggregate([_o(True, True, 1.0, 1.0, 0.1, index=i, steps=s) for i, s in enumerate(steps)])
    st = m["steps"]
    assert st["mean"] == pytest.approx(1530 / 7)
    # Linear percentiles of the sorted [0, 30, 100, 200, 300, 400, 500]: position q * 6.
    assert st["p10"] == pytest.approx(18.0)
    assert st["p50"] == pytest.approx(200.0)
    assert st["p90"] == pytest.approx(440.0)
    # Bins [0, 100) [100, 200) ... [400, 500) [500, 1e9]: each edge opens its own bin.
    assert st["histogram_100"] == [2, 1, 1, 1, 1, 1]


def test_nothing_measured_still_counts_in_every_rate_and_the_step_statistics():
    m = aggregate([_o(False, False, math.nan, 0.0, math.nan, error="RuntimeError: boom", steps=7)])
    assert (m["n_measured"], m["n_unmeasured"]) == (0, 1)
    assert m["subtask_sr"] == 0.0 and m["spl"] == 0.0 and m["error_share"] == 1.0
    seven = {"mean": 7.0, "p10": 7.0, "p50": 7.0, "p90": 7.0}
    assert m["steps"] == {**seven, "histogram_100": [1, 0, 0, 0, 0, 0]}


def test_unmeasured_when_either_end_is_unknown():
    outs = [
        _o(False, False, math.nan, 0.0, 2.0),
        _o(False, False, 2.0, 0.0, math.nan, index=1),
        _o(False, False, math.inf, 0.0, 2.0, index=2),
    ]
    m = aggregate(outs)
    assert (m["n_measured"], m["n_unmeasured"], m["n_unreachable"]) == (0, 2, 1)


def test_json_safe_nulls_every_non_finite_float_at_any_depth():
    got = json_safe({"a": [1.5, math.inf, (math.nan, 2)], "b": -math.inf, "c": "x", "d": 3, "e": None})
    assert got == {"a": [1.5, None, [None, 2]], "b": None, "c": "x", "d": 3, "e": None}


def test_rows_lacking_optional_columns_read_back_with_defaults():
    row = {k: str(v) for k, v in subtask_row(_o(True, True, 4.0, 5.0, 0.5)).items()}
    assert row["outcome"] == "success"
    for optional in ("error", "false_stop_kind", "peer_at_goal"):
        del row[optional]
    row["end_distance_m"] = ""  # an empty float cell reads as NaN (unmeasured)
    back = outcome_from_row(row)
    assert back.error == "" and back.false_stop_kind == "" and back.peer_at_goal is False
    assert math.isnan(back.end_distance_m) and back.start_distance_m == 4.0
