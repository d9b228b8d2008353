"""Frontiers, Eq. 2-3 scoring with the is-worth gate, and Eq. 4 allocation with hysteresis, by hand."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from edge.config.schema import AllocatorConfig, BVMConfig, ScoringConfig
from edge.decision.allocator import allocate, reidentify, separation_factors
from edge.decision.frontiers import Frontier, extract_frontiers, frontier_mask
from edge.decision.judge import JudgeAnswer
from edge.decision.scoring import minmax, score_frontiers

ALLOC = AllocatorConfig()


def _half_explored(h=100, w=100, split=50):
    free = np.zeros((h, w), bool)
    free[:, :split] = True
    unknown = ~free
    reach = np.where(free, 1.0, np.inf)
    mu = np.full((h, w), 0.5, np.float32)
    var = np.full((h, w), 0.5, np.float32)
    return free, unknown, reach, mu, var


def test_frontier_cells_are_free_cells_touching_unknown():
    free, unknown, *_ = _half_explored(10, 10, 5)
    fm = frontier_mask(free, unknown)
    assert fm[:, 4].all() and not fm[:, :4].any() and not fm[:, 5:].any()


def test_long_frontier_is_cut_into_spaced_reachable_anchors():
    free, unknown, reach, mu, var = _half_explored()
    fr = extract_frontiers(free, unknown, reach, mu, var, min_cells=5, spacing_cells=30, stat_radius_cells=3)
    assert len(fr) == 3  # a 100-cell frontier in pieces at least 30 cells long
    anchors = np.array([f.anchor for f in fr])
    assert np.all(anchors[:, 1] == 49)
    d = np.hypot(*(anchors[:, None, :] - anchors[None, :, :]).transpose(2, 0, 1))
    assert d[~np.eye(len(fr), dtype=bool)].min() >= 30
    assert [f.anchor for f in fr] == sorted(f.anchor for f in fr)  # deterministic order


def test_tiny_groups_are_dropped_and_unreachable_anchors_skipped():
    free = np.zeros((40, 40), bool)
    free[5:35, 5:35] = True
    unknown = ~free
    unknown[5:35, 5:35] = False
    unknown[20, 20] = True  # a one-cell hole: its ring of 8 frontier cells is below min_cells 10
    free[20, 20] = False
    reach = np.where(free, 1.0, np.inf)
    mu = var = np.full((40, 40), 0.5, np.float32)
    fr = extract_frontiers(
        free, unknown, reach, mu, var, min_cells=10, spacing_cells=100, stat_radius_cells=2
    )
    assert len(fr) == 1 and fr[0].size > 100  # only the outer boundary
    none = extract_frontiers(free, unknown, np.full((40, 40), np.inf), mu, var, 10, 100, 2)
    assert none == []


def test_frontier_statistics_are_the_disk_mean():
    free, unknown, reach, mu, var = _half_explored(21, 21, 11)
    var[:, :8] = 0.1  # seen often on the far side
    fr = extract_frontiers(free, unknown, reach, mu, var, min_cells=5, spacing_cells=100, stat_radius_cells=0)
    (f,) = fr
    assert f.var == pytest.approx(0.5) and f.mu == pytest.approx(0.5)
    fr = extract_frontiers(free, unknown, reach, mu, var, min_cells=5, spacing_cells=100, stat_radius_cells=3)
    # Disk of radius 3 centred on column 10: columns 7 (1 cell of the disk) have var 0.1.
    disk = [(dr, dc) for dr in range(-3, 4) for dc in range(-3, 4) if dr * dr + dc * dc <= 9]
    expected = np.mean([0.1 if 10 + dc < 8 else 0.5 for _, dc in disk])
    assert fr[0].var == pytest.approx(expected)


def _frontiers(stats):
    return [Frontier((10 * i, 0), 10, mu, var, 5.0) for i, (mu, var) in enumerate(stats)]


def test_ucb_blend_by_hand():
    fr = _frontiers([(0.5, 0.25), (0.9, 0.04), (0.2, 0.49)])
    # UCB = mu + 1.7 sqrt(var): 1.35, 1.24, 1.39 -> min-max: (1.35-1.24)/0.15, 0, 1.
    ans = JudgeAnswer(7, (0.1, 0.7, 0.2), gate=0.9)
    sc = score_frontiers(fr, ans, BVMConfig(), ScoringConfig())
    np.testing.assert_allclose(sc.ucb, [1.35, 1.24, 1.39])
    np.testing.assert_allclose(sc.ucb_norm, [0.11 / 0.15, 0.0, 1.0])
    np.testing.assert_allclose(sc.s, [0.5 * 0.1 + 0.5 * 0.11 / 0.15, 0.5 * 0.7, 0.5 * 0.2 + 0.5])
    assert sc.source == "vlm" and sc.gate_open


def test_gate_below_threshold_zeroes_the_vlm():
    fr = _frontiers([(0.5, 0.25), (0.9, 0.04)])
    ans = JudgeAnswer(1, (0.0, 1.0), gate=0.49)
    sc = score_frontiers(fr, ans, BVMConfig(), ScoringConfig())  # threshold 0.50
    assert not sc.gate_open and sc.source == "vlm_gate_closed"
    np.testing.assert_allclose(sc.p_vlm, [0.0, 0.0])
    np.testing.assert_allclose(sc.s, [0.5, 0.0])
    at = score_frontiers(fr, JudgeAnswer(1, (0.0, 1.0), gate=0.50), BVMConfig(), ScoringConfig())
    assert at.gate_open  # Perception_PR >= threshold passes


def test_no_answer_scores_on_ucb_alone_and_says_so():
    fr = _frontiers([(0.5, 0.25), (0.9, 0.04)])
    sc = score_frontiers(fr, None, BVMConfig(), ScoringConfig(), "late")
    np.testing.assert_allclose(sc.s, sc.ucb_norm)
    assert sc.source == "ucb_only:late"


def test_minmax_ties_are_all_ones():
    np.testing.assert_array_equal(minmax(np.array([0.3, 0.3])), [1.0, 1.0])


def test_answer_for_the_wrong_number_of_frontiers_is_an_error():
    with pytest.raises(ValueError, match="judge answered for 1 frontiers, the decision had 2"):
        score_frontiers(
            _frontiers([(0.5, 0.2), (0.4, 0.1)]), JudgeAnswer(1, (1.0,), None), BVMConfig(), ScoringConfig()
        )


@pytest.mark.parametrize(("p", "gate"), [((1.2,), None), ((0.5,), 1.5), ((-0.1,), 0.5)])
def test_judge_answer_validates(p, gate):
    with pytest.raises(ValueError, match=r"must be in \[0, 1\]"):
        JudgeAnswer(1, p, gate)


def test_separation_penalty_exactly():
    anchors = np.array([[0.0, 0.0], [0.0, 99.0], [0.0, 100.0], [0.0, 300.0]])
    np.testing.assert_allclose(separation_factors(anchors, [(0, 0)], ALLOC), [0.6, 0.6, 1.0, 1.0])
    np.testing.assert_allclose(separation_factors(anchors, [(0, 0), (0, 50)], ALLOC), [0.36, 0.36, 0.6, 1.0])


def test_sequential_greedy_spreads_two_agents():
    anchors = np.array([[0.0, 0.0], [0.0, 40.0], [0.0, 200.0]])
    s = np.array([1.0, 0.9, 0.7])
    a0 = allocate(s, anchors, [], None, ALLOC)
    assert a0.index == 0
    a1 = allocate(s, anchors, [tuple(anchors[a0.index].astype(int))], None, ALLOC)
    # 0.6 * 1.0 and 0.6 * 0.9 lose to the far frontier's 0.7.
    assert a1.index == 2
    np.testing.assert_allclose(a1.adjusted, [0.6, 0.54, 0.7])


def test_hysteresis_holds_below_and_switches_at_one_and_a_half():
    anchors = np.array([[0.0, 0.0], [0.0, 200.0]])
    prev = (0, 10)  # re-identified as frontier 0 (within 30 px)
    hold = allocate(np.array([0.5, 0.749]), anchors, [], prev, ALLOC)
    assert (hold.index, hold.held) == (0, True) and hold.reason.startswith("held")
    switch = allocate(np.array([0.5, 0.75]), anchors, [], prev, ALLOC)
    assert (switch.index, switch.held) == (1, False) and switch.reason.startswith("switched")


def test_previous_target_reidentified_within_30_px_only():
    anchors = np.array([[0.0, 0.0], [100.0, 100.0]])
    assert reidentify(anchors, (0, 30), 30) == 0
    assert reidentify(anchors, (0, 31), 30) is None
    gone = allocate(np.array([0.1, 0.2]), anchors, [], (0, 31), ALLOC)
    assert gone.index == 1 and gone.reason == "previous target vanished"


@given(st.lists(st.floats(0.0, 1.0), min_size=1, max_size=12))
def test_single_agent_allocation_is_the_argmax(scores):
    s = np.array(scores)
    anchors = np.stack([np.zeros(len(s)), np.arange(len(s)) * 50.0], axis=1)
    assert allocate(s, anchors, [], None, ALLOC).index == int(np.argmax(s))
