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
from edge.decision.scoring import minmax, rank_scale, score_frontiers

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
    sc = score_frontiers(fr, ans, BVMConfig(), ScoringConfig(), resolution_m=0.05)
    np.testing.assert_allclose(sc.ucb, [1.35, 1.24, 1.39])
    np.testing.assert_allclose(sc.ucb_norm, [0.11 / 0.15, 0.0, 1.0])
    np.testing.assert_allclose(sc.s, [0.5 * 0.1 + 0.5 * 0.11 / 0.15, 0.5 * 0.7, 0.5 * 0.2 + 0.5])
    assert sc.source == "vlm" and sc.gate_open


def test_gate_below_threshold_zeroes_the_vlm():
    fr = _frontiers([(0.5, 0.25), (0.9, 0.04)])
    ans = JudgeAnswer(1, (0.0, 1.0), gate=0.49)
    sc = score_frontiers(fr, ans, BVMConfig(), ScoringConfig(), resolution_m=0.05)  # threshold 0.50
    assert not sc.gate_open and sc.source == "vlm_gate_closed"
    np.testing.assert_allclose(sc.p_vlm, [0.0, 0.0])
    np.testing.assert_allclose(sc.s, [0.5, 0.0])
    at = score_frontiers(
        fr, JudgeAnswer(1, (0.0, 1.0), gate=0.50), BVMConfig(), ScoringConfig(), resolution_m=0.05
    )
    assert at.gate_open  # Perception_PR >= threshold passes


def test_no_answer_scores_on_ucb_alone_and_says_so():
    fr = _frontiers([(0.5, 0.25), (0.9, 0.04)])
    sc = score_frontiers(fr, None, BVMConfig(), ScoringConfig(), "late", resolution_m=0.05)
    np.testing.assert_allclose(sc.s, sc.ucb_norm)
    assert sc.source == "ucb_only:late"


def test_minmax_ties_are_all_ones():
    np.testing.assert_array_equal(minmax(np.array([0.3, 0.3])), [1.0, 1.0])


def test_answer_for_the_wrong_number_of_frontiers_is_an_error():
    with pytest.raises(ValueError, match="judge answered for 1 frontiers, the decision had 2"):
        score_frontiers(
            _frontiers([(0.5, 0.2), (0.4, 0.1)]),
            JudgeAnswer(1, (1.0,), None),
            BVMConfig(),
            ScoringConfig(),
            resolution_m=0.05,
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


def test_hysteresis_compares_against_the_penalised_previous_score():
    """The previous target sits by a peer's target: its penalised 0.6 is what a switch must beat
    by 1.5x (0.95 >= 0.9), although 0.95 < 1.5 x its raw 1.0."""
    anchors = np.array([[0.0, 0.0], [0.0, 300.0]])
    a = allocate(np.array([1.0, 0.95]), anchors, [(0, 50)], (0, 0), ALLOC)
    assert (a.index, a.held) == (1, False)
    assert a.reason == "switched: 0.9500 >= 1.5 x 0.6000"
    np.testing.assert_allclose(a.adjusted, [0.6, 0.95])


def test_hysteresis_holds_with_the_exact_reason_and_scores():
    anchors = np.array([[0.0, 0.0], [0.0, 200.0]])
    hold = allocate(np.array([0.5, 0.749]), anchors, [], (0, 10), ALLOC)
    assert (hold.index, hold.held, hold.reason) == (0, True, "held: 0.7490 < 1.5 x 0.5000")
    np.testing.assert_array_equal(hold.adjusted, [0.5, 0.749])


def test_still_the_best_is_reported_as_held():
    anchors = np.array([[0.0, 0.0], [0.0, 200.0]])
    a = allocate(np.array([0.9, 0.2]), anchors, [], (0, 5), ALLOC)
    assert (a.index, a.held, a.reason) == (0, True, "previous target is still the best")
    assert a.held is True
    np.testing.assert_array_equal(a.adjusted, [0.9, 0.2])


def test_first_pick_and_vanished_target_are_not_held():
    anchors = np.array([[0.0, 0.0], [0.0, 200.0]])
    first = allocate(np.array([0.2, 0.9]), anchors, [], None, ALLOC)
    assert (first.index, first.held, first.reason) == (1, False, "no previous target")
    assert first.held is False
    np.testing.assert_array_equal(first.adjusted, [0.2, 0.9])
    gone = allocate(np.array([0.9, 0.2]), anchors, [], (100, 100), ALLOC)
    assert (gone.index, gone.held, gone.reason) == (0, False, "previous target vanished")


def test_reidentify_measures_distance_in_both_axes():
    anchors = np.array([[50.0, 60.0], [200.0, 200.0]])
    assert reidentify(anchors, (80, 60), 30) == 0  # 30 px along rows
    assert reidentify(anchors, (50, 91), 30) is None  # 31 px along columns
    assert reidentify(anchors, (50, 30), 30) == 0
    assert reidentify(anchors, (190, 210), 30) == 1  # the nearest anchor, not the first
    assert reidentify(np.array([[7.0, 9.0]]), (7, 9), 0) == 0  # a single frontier, exactly there
    assert reidentify(np.zeros((0, 2)), (7, 9), 30) is None
    assert reidentify(anchors, None, 30) is None


def test_separation_penalty_measures_distance_in_both_axes():
    anchors = np.array([[100.0, 0.0], [100.0, 150.0], [250.0, 0.0]])
    np.testing.assert_allclose(separation_factors(anchors, [(100, 40)], ALLOC), [0.6, 1.0, 1.0])
    np.testing.assert_allclose(separation_factors(anchors, [(180, 0)], ALLOC), [0.6, 1.0, 0.6])
    np.testing.assert_allclose(separation_factors(anchors, [], ALLOC), [1.0, 1.0, 1.0])


def test_minmax_edge_cases():
    empty = minmax(np.array([], dtype=np.int64))
    assert empty.dtype == np.float64 and empty.shape == (0,)
    one = minmax(np.array([0.3]))
    np.testing.assert_array_equal(one, [1.0])
    tied = minmax(np.array([3, 3]))
    assert tied.dtype == np.float64 and tied.shape == (2,)
    np.testing.assert_array_equal(tied, [1.0, 1.0])
    np.testing.assert_array_equal(minmax(np.array([0.0, 1e-12])), [1.0, 1.0])  # a tie within 1e-12
    np.testing.assert_allclose(minmax(np.array([2.0, 4.0, 3.0])), [0.0, 1.0, 0.5])


def test_no_answer_scores_carry_ucb_and_no_vlm():
    fr = _frontiers([(0.5, 0.25), (0.9, 0.04)])
    sc = score_frontiers(fr, None, BVMConfig(), ScoringConfig(), resolution_m=0.05)
    assert sc.source == "ucb_only:no_judge"
    np.testing.assert_allclose(sc.ucb, [1.35, 1.24])
    np.testing.assert_array_equal(sc.p_vlm, [0.0, 0.0])
    assert sc.p_vlm.shape == (2,) and sc.gate is None and sc.gate_open is None
    np.testing.assert_allclose(sc.s, [1.0, 0.0])
    sc.s[0] = 7.0
    assert sc.ucb_norm[0] == 1.0  # s is its own array


def test_answer_without_a_gate_is_open_and_blended():
    fr = _frontiers([(0.5, 0.25), (0.9, 0.04)])
    sc = score_frontiers(
        fr, JudgeAnswer(1, (0, 1), None), BVMConfig(), ScoringConfig(w=0.25), resolution_m=0.05
    )
    assert sc.gate_open is True and sc.gate is None and sc.source == "vlm"
    assert sc.p_vlm.dtype == np.float64
    np.testing.assert_allclose(sc.s, [0.25 * 1.0, 0.75 * 1.0 + 0.25 * 0.0])


def test_open_gate_passes_its_value_through():
    fr = _frontiers([(0.5, 0.25), (0.9, 0.04)])
    sc = score_frontiers(
        fr, JudgeAnswer(1, (0.3, 0.7), 0.8), BVMConfig(beta=0.0), ScoringConfig(), resolution_m=0.05
    )
    assert sc.gate == 0.8 and sc.gate_open is True
    np.testing.assert_allclose(sc.ucb, [0.5, 0.9])  # beta 0: the mean alone
    np.testing.assert_allclose(sc.s, [0.5 * 0.3 + 0.0, 0.5 * 0.7 + 0.5])


def test_scores_are_float64_whatever_the_frontier_statistics_are():
    """Frontier statistics come out of float32 maps; the scores are computed in float64."""
    fr = [
        Frontier((0, 10 * i), 10, np.float32(m), np.float32(v), 5.0)
        for i, (m, v) in enumerate([(0.1, 0.2), (0.7, 0.3)])
    ]
    sc = score_frontiers(fr, None, BVMConfig(), ScoringConfig(), resolution_m=0.05)
    assert sc.ucb.dtype == np.float64
    expected = np.float64(np.float32(0.1)) + 1.7 * np.sqrt(np.float64(np.float32(0.2)))
    assert sc.ucb[0] == expected


def test_closed_gate_with_judged_veto_zeroes_only_the_frontier_in_view():
    fr = _frontiers([(0.5, 0.25), (0.9, 0.04), (0.2, 0.49)])  # ucb_norm 0.11/0.15, 0, 1 (above)
    ans = JudgeAnswer(3, (0.6, 0.3, 0.1), gate=0.2, judged=0)
    sc = score_frontiers(fr, ans, BVMConfig(), ScoringConfig(gate_veto="judged"), resolution_m=0.05)
    assert not sc.gate_open and sc.source == "vlm_judged_vetoed"
    np.testing.assert_allclose(sc.p_vlm, [0.0, 0.3, 0.1])
    np.testing.assert_allclose(sc.s, [0.5 * 0.11 / 0.15, 0.15, 0.05 + 0.5])
    # The paper's rule discards the whole choice; an open gate vetoes nothing.
    paper = score_frontiers(fr, ans, BVMConfig(), ScoringConfig(), resolution_m=0.05)
    np.testing.assert_allclose(paper.p_vlm, [0.0, 0.0, 0.0])
    assert paper.source == "vlm_gate_closed"
    opened = score_frontiers(
        fr,
        JudgeAnswer(3, (0.6, 0.3, 0.1), 0.7, judged=0),
        BVMConfig(),
        ScoringConfig(gate_veto="judged"),
        resolution_m=0.05,
    )
    np.testing.assert_allclose(opened.p_vlm, [0.6, 0.3, 0.1])
    # A judge that does not say which frontier its gate judged falls back to the paper's rule.
    unknown = score_frontiers(
        fr,
        JudgeAnswer(3, (0.6, 0.3, 0.1), 0.2),
        BVMConfig(),
        ScoringConfig(gate_veto="judged"),
        resolution_m=0.05,
    )
    np.testing.assert_allclose(unknown.p_vlm, [0.0, 0.0, 0.0])
    assert unknown.source == "vlm_gate_closed"


def test_minmax_p_vlm_puts_the_judges_ranking_on_the_ucb_scale():
    fr = _frontiers(
        [(0.5, 0.25), (0.9, 0.04), (0.2, 0.49), (0.5, 0.25)]
    )  # ucb_norm 0.11/0.15, 0, 1, 0.11/0.15
    ans = JudgeAnswer(3, (0.45, 0.35, 0.2, 0.0), gate=0.9, judged=1)  # frontier 3 unmarked
    cfg = ScoringConfig(p_vlm_scale="minmax")
    sc = score_frontiers(fr, ans, BVMConfig(), cfg, resolution_m=0.05)
    np.testing.assert_allclose(sc.p_vlm, [1.0, 0.6, 0.0, 0.0])  # (p - 0.2) / 0.25 over the ranked three
    u0 = 0.11 / 0.15
    np.testing.assert_allclose(sc.s, [0.5 + 0.5 * u0, 0.3, 0.5, 0.5 * u0])
    assert int(np.argmax(sc.s)) == 0
    # With the raw softmax the UCB term's spread decides: frontier 2 (p 0.2, ucb 1) wins.
    raw = score_frontiers(fr, ans, BVMConfig(), ScoringConfig(), resolution_m=0.05)
    np.testing.assert_allclose(raw.s, [0.225 + 0.5 * u0, 0.175, 0.6, 0.5 * u0])
    assert int(np.argmax(raw.s)) == 2
    # The gate vetoes before the scaling: the judged frontier is out of the ranking.
    closed = score_frontiers(
        fr,
        JudgeAnswer(3, ans.p_vlm, 0.1, judged=0),
        BVMConfig(),
        ScoringConfig(p_vlm_scale="minmax", gate_veto="judged"),
        resolution_m=0.05,
    )
    np.testing.assert_allclose(closed.p_vlm, [0.0, 1.0, 0.0, 0.0])
    # One ranked frontier, or ties, get 1; a closed gate under the paper's rule leaves zeros.
    np.testing.assert_allclose(rank_scale(np.array([0.0, 0.4])), [0.0, 1.0])
    np.testing.assert_allclose(rank_scale(np.array([0.5, 0.5, 0.0])), [1.0, 1.0, 0.0])
    paper = score_frontiers(fr, JudgeAnswer(3, ans.p_vlm, 0.1, judged=0), BVMConfig(), cfg, resolution_m=0.05)
    np.testing.assert_allclose(paper.p_vlm, [0.0, 0.0, 0.0, 0.0])


def test_distance_weight_scales_scores_by_path_distance():
    fr = [
        Frontier((0, 10 * i), 10, mu, var, d)
        for i, (mu, var, d) in enumerate([(0.5, 0.25, 20.0), (0.9, 0.04, 60.0), (0.2, 0.49, 120.0)])
    ]
    cfg = ScoringConfig(distance_weight=0.4)
    # distances min-max: 0, 0.4, 1 -> factors 1, 0.84, 0.6.
    sc = score_frontiers(fr, JudgeAnswer(1, (0.1, 0.7, 0.2), 0.9), BVMConfig(), cfg, resolution_m=0.05)
    np.testing.assert_allclose(sc.s, [0.05 + 0.5 * 0.11 / 0.15, 0.35 * 0.84, (0.1 + 0.5) * 0.6])
    alone = score_frontiers(fr, None, BVMConfig(), cfg, resolution_m=0.05)
    np.testing.assert_allclose(alone.s, [0.11 / 0.15, 0.0, 0.6])
    assert int(np.argmax(alone.s)) == 0  # the far frontier's better UCB no longer wins the walk
    assert int(np.argmax(score_frontiers(fr, None, BVMConfig(), ScoringConfig(), resolution_m=0.05).s)) == 2
    one = score_frontiers(fr[:1], None, BVMConfig(), cfg, resolution_m=0.05)
    np.testing.assert_allclose(one.s, [0.6])  # a lone frontier: a uniform factor, still chosen
    full = score_frontiers(fr, None, BVMConfig(), ScoringConfig(distance_weight=1.0), resolution_m=0.05)
    np.testing.assert_allclose(full.s, [0.11 / 0.15, 0.0, 0.0])  # lambda 1: the farthest scores nothing


def test_judge_answer_judged_must_index_a_frontier():
    assert JudgeAnswer(1, (0.5, 0.5), 0.4, judged=1).judged == 1
    for bad in (2, -1):
        with pytest.raises(
            ValueError, match=rf"JudgeAnswer.judged must index one of its 2 frontiers or be None, got {bad}"
        ):
            JudgeAnswer(1, (0.5, 0.5), 0.4, judged=bad)


def test_utility_per_metre_by_hand():
    # UCB (beta 0: the mean) 0.5 at 1 m and 0.4 at 5 m, d0 = 2 m: 1 x 2/3 against 0.8 x 2/7.
    fr = [Frontier((0, 0), 10, 0.5, 0.0, 20.0), Frontier((0, 50), 10, 0.4, 0.0, 100.0)]
    cfg = ScoringConfig(per_metre_m=2.0)
    sc = score_frontiers(fr, None, BVMConfig(beta=0.0), cfg, resolution_m=0.05)
    np.testing.assert_allclose(sc.ucb_norm, [1.0, 0.8])
    np.testing.assert_allclose(sc.s, [2 / 3, 0.8 * 2 / 7])
    # With a judge: the blend on UCB / max, then the same per-metre factor.
    sc = score_frontiers(fr, JudgeAnswer(1, (0.2, 0.8), None), BVMConfig(beta=0.0), cfg, resolution_m=0.05)
    np.testing.assert_allclose(sc.s, [(0.5 * 0.2 + 0.5 * 1.0) * 2 / 3, (0.5 * 0.8 + 0.5 * 0.8) * 2 / 7])


def test_per_metre_keeps_a_near_tie_a_tie_where_min_max_sends_the_robot_far():
    near, far = Frontier((0, 0), 10, 0.49, 0.0, 20.0), Frontier((0, 50), 10, 0.50, 0.0, 120.0)
    paper = score_frontiers([near, far], None, BVMConfig(beta=0.0), ScoringConfig(), resolution_m=0.05)
    assert int(np.argmax(paper.s)) == 1 and paper.s[0] == 0.0  # 0.01 of UCB decides: 6 m for nothing
    per = score_frontiers(
        [near, far], None, BVMConfig(beta=0.0), ScoringConfig(per_metre_m=2.0), resolution_m=0.05
    )
    assert int(np.argmax(per.s)) == 0  # 0.98 x 2/3 against 1 x 2/8
    # A frontier worth twice as much is still worth the walk when it is near enough.
    rich = Frontier((0, 50), 10, 1.0, 0.0, 40.0)  # 2 m
    per = score_frontiers(
        [near, rich], None, BVMConfig(beta=0.0), ScoringConfig(per_metre_m=2.0), resolution_m=0.05
    )
    np.testing.assert_allclose(per.s, [0.49 * 2 / 3, 0.5])
    assert int(np.argmax(per.s)) == 1
