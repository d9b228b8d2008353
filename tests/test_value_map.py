"""Gaussian BVM: Eq. 1 by hand, the UCB term, cone confidence, and the update's invariants (hypothesis)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import level_cfg, shoot, wall_ahead
from hypothesis import given
from hypothesis import strategies as st

from edge.geometry.grid import GridSpec
from edge.geometry.transforms import Pose2D
from edge.mapping.frame import MapGeometry, cone_confidence
from edge.mapping.mapper import Mapper
from edge.mapping.value_map import (
    ValueMap,
    fuse,
    fuse_posteriors,
    fuse_value_maps,
    observation_variance,
    ucb,
)

means = st.floats(0.0, 1.0, allow_nan=False)
variances = st.floats(1e-3, 1.0, allow_nan=False)


def test_eq1_hand_worked_prior_and_sharp_observation():
    # Prior (0.5, 0.5), observation (1.0, 0.25): mu = (0.25*0.5 + 0.5*1.0) / 0.75, var = 0.125 / 0.75.
    mu, var = fuse(0.5, 0.5, 1.0, 0.25)
    assert mu == pytest.approx(5.0 / 6.0)
    assert var == pytest.approx(1.0 / 6.0)


def test_eq1_hand_worked_general():
    # (0.2, 0.1) with (0.8, 0.3): mu = (0.3*0.2 + 0.1*0.8) / 0.4 = 0.35, var = 0.03 / 0.4 = 0.075.
    mu, var = fuse(np.array([0.2]), np.array([0.1]), np.array([0.8]), np.array([0.3]))
    np.testing.assert_allclose(mu, [0.35])
    np.testing.assert_allclose(var, [0.075])


def test_eq1_equal_variances_average():
    mu, var = fuse(0.2, 0.4, 0.6, 0.4)
    assert (mu, var) == (pytest.approx(0.4), pytest.approx(0.2))


def test_ucb_hand_values():
    np.testing.assert_allclose(ucb([0.5, 0.2], [0.25, 0.0], 1.7), [0.5 + 1.7 * 0.5, 0.2])
    assert ucb(0.5, 0.5, 0.0) == pytest.approx(0.5)


def test_cone_confidence_falloff():
    half = math.radians(43.5)
    conf = cone_confidence(np.array([0.0, half / 2, -half / 2, half, 1.2 * half]), half)
    np.testing.assert_allclose(conf, [1.0, 0.5, 0.5, 0.0, 0.0], atol=1e-12)


def test_observation_variance_floor_and_ceiling():
    np.testing.assert_allclose(observation_variance([1.0, 0.9, 0.5, 0.0], 0.25), [0.25, 0.25, 0.5, 1.0])


@given(means, variances, means, variances)
def test_variance_never_grows(mu_p, var_p, mu_o, var_o):
    _, var = fuse(mu_p, var_p, mu_o, var_o)
    assert var <= min(var_p, var_o) + 1e-12


@given(means, variances, means, variances)
def test_mean_stays_between_prior_and_observation(mu_p, var_p, mu_o, var_o):
    mu, _ = fuse(mu_p, var_p, mu_o, var_o)
    assert min(mu_p, mu_o) - 1e-12 <= mu <= max(mu_p, mu_o) + 1e-12


@given(means, variances, means, variances)
def test_fusion_is_commutative(mu_a, var_a, mu_b, var_b):
    ab = fuse(mu_a, var_a, mu_b, var_b)
    ba = fuse(mu_b, var_b, mu_a, var_a)
    assert ab[0] == pytest.approx(ba[0], abs=1e-12) and ab[1] == pytest.approx(ba[1], abs=1e-12)


@given(means, variances, means, variances, means, variances)
def test_fusion_is_associative(mu_a, var_a, mu_b, var_b, mu_c, var_c):
    left = fuse(*fuse(mu_a, var_a, mu_b, var_b), mu_c, var_c)
    right = fuse(mu_a, var_a, *fuse(mu_b, var_b, mu_c, var_c))
    assert left[0] == pytest.approx(right[0], abs=1e-9) and left[1] == pytest.approx(right[1], rel=1e-9)


@given(
    wrong=st.floats(0.0, 0.3),
    truth=st.floats(0.7, 1.0),
    n_wrong=st.integers(1, 30),
    conf_low=st.floats(0.0, 0.25),
)
def test_low_confidence_wrong_observations_decay_rather_than_lock_in(wrong, truth, n_wrong, conf_low):
    """Many low-confidence sightings of a wrong value are overturned by a few sharp true ones."""
    var_low = float(observation_variance(conf_low, 0.25))  # >= 0.75
    var_sharp = float(observation_variance(1.0, 0.25))  # the floor, 0.25
    mu, var = 0.5, 0.5
    for _ in range(n_wrong):
        mu, var = fuse(mu, var, wrong, var_low)
    # Precision-weighted: n_wrong / 0.75 of wrong evidence needs n_wrong / 3 + 1 sharp looks.
    for _ in range(math.ceil(n_wrong * var_sharp / var_low) + 1):
        mu, var = fuse(mu, var, truth, var_sharp)
    assert abs(mu - truth) < abs(mu - wrong)


@given(means, means)
def test_one_observation_never_moves_more_than_two_thirds(mu_prior, mu_obs):
    """With the 0.25 floor, no single frame can copy its value into the map (no lock-in)."""
    mu, var = fuse(mu_prior, 0.5, mu_obs, float(observation_variance(1.0, 0.25)))
    assert abs(mu - mu_prior) <= (2.0 / 3.0) * abs(mu_obs - mu_prior) + 1e-12
    assert var == pytest.approx(1.0 / 6.0)


def test_fuse_posteriors_counts_the_prior_once():
    shape = (3,)
    unobserved = (np.full(shape, 0.5), np.full(shape, 0.5))
    prior = (np.full(shape, 0.5), np.full(shape, 0.5))
    observed = fuse(*prior, np.array([0.9, 0.1, 0.5]), np.array([0.25, 0.5, 1.0]))
    mu, var = fuse_posteriors([observed, unobserved], 0.5, 0.5)
    np.testing.assert_allclose(mu, observed[0])
    np.testing.assert_allclose(var, observed[1])
    # The naive product would pretend the unobserved map was an observation.
    _, naive_var = fuse(*observed, *unobserved)
    assert not np.allclose(naive_var, observed[1])


@given(means, variances, means, variances)
def test_fuse_posteriors_equals_eq1_on_both_observations(mu_a, var_a, mu_b, var_b):
    """Agent A saw (mu_a, var_a) and agent B saw (mu_b, var_b), both from the prior."""
    post_a = fuse(0.5, 0.5, mu_a, var_a)
    post_b = fuse(0.5, 0.5, mu_b, var_b)
    mu, var = fuse_posteriors([post_a, post_b], 0.5, 0.5)
    seq_mu, seq_var = fuse(*fuse(0.5, 0.5, mu_a, var_a), mu_b, var_b)
    assert mu == pytest.approx(float(seq_mu), abs=1e-9) and var == pytest.approx(float(seq_var), rel=1e-9)
    # Commutative in the agents.
    mu2, var2 = fuse_posteriors([post_b, post_a], 0.5, 0.5)
    assert mu2 == pytest.approx(float(mu), abs=1e-12) and var2 == pytest.approx(float(var), rel=1e-12)


def test_observe_touches_only_masked_cells():
    cfg = level_cfg()
    vm = ValueMap(MapGeometry.from_config(cfg.map), cfg.bvm)
    mask = np.array([[True, False], [False, True]])
    vm.observe((1, 3, 1, 3), mask, 1.0, np.array([[0.25, 0.5], [0.5, 1.0]], dtype=np.float32))
    mu, var = vm.window((0, 4, 0, 4))
    assert mu[1, 1] == pytest.approx(5.0 / 6.0) and var[1, 1] == pytest.approx(1.0 / 6.0)
    assert mu[2, 2] == pytest.approx((1.0 * 0.5 + 0.5 * 1.0) / 1.5)
    untouched = np.ones((4, 4), dtype=bool)
    untouched[1, 1] = untouched[2, 2] = False
    assert np.all(mu[untouched] == 0.5) and np.all(var[untouched] == 0.5)


def test_view_update_is_limited_to_the_visible_cone():
    cfg = level_cfg()
    mapper = Mapper(cfg)
    depth, _ = shoot(cfg, [wall_ahead(2.02)])
    mapper.update(depth, Pose2D(0.0, 0.0, 0.0), relevance=1.0)
    g = GridSpec.from_config(cfg.map)
    on_axis = tuple(int(v) for v in g.world_to_cell(1.0, 0.0))
    near_edge = tuple(int(v) for v in g.world_to_cell(1.0, 0.85))  # ~40 deg of 43.5
    behind_wall = tuple(int(v) for v in g.world_to_cell(3.0, 0.0))
    mu, var = mapper.value_map.dense(g)
    assert var[on_axis] == pytest.approx(1.0 / 6.0, abs=1e-3)  # var_obs at the 0.25 floor
    assert mu[on_axis] == pytest.approx(5.0 / 6.0, abs=1e-3)
    assert 1.0 / 6.0 < var[near_edge] < 0.5  # weak update near the FOV edge
    assert mu[near_edge] < mu[on_axis]
    assert (mu[behind_wall], var[behind_wall]) == (0.5, 0.5)


def test_no_relevance_records_coverage_but_keeps_the_mean():
    cfg = level_cfg()
    mapper = Mapper(cfg)
    depth, _ = shoot(cfg, [wall_ahead(2.02)])
    mapper.update(depth, Pose2D(0.0, 0.0, 0.0), relevance=None)
    mu, var = mapper.value_map.dense(GridSpec.from_config(cfg.map))
    assert (var < 0.5).sum() > 500
    assert np.all(mu == np.float32(0.5))


def test_value_map_survives_goal_switch():
    cfg = level_cfg()
    mapper = Mapper(cfg)
    depth, _ = shoot(cfg, [wall_ahead(2.02)])
    mapper.update(depth, Pose2D(0.0, 0.0, 0.0), relevance=0.9)
    g = GridSpec.from_config(cfg.map)
    mu, var = mapper.value_map.dense(g)
    mapper.start_goal()
    mu2, var2 = mapper.value_map.dense(g)
    assert np.array_equal(mu2, mu) and np.array_equal(var2, var)


def test_fuse_value_maps_of_two_agents():
    cfg = level_cfg()
    a, b = Mapper(cfg), Mapper(cfg)
    depth, _ = shoot(cfg, [wall_ahead(2.02)])
    a.update(depth, Pose2D(0.0, 0.0, 0.0), relevance=0.9)
    rect = GridSpec.from_config(cfg.map).bounds
    fused_mu, fused_var = fuse_value_maps([a.value_map, b.value_map], rect)
    mu, var = a.value_map.window(rect)
    np.testing.assert_allclose(fused_mu, mu, atol=1e-6)
    np.testing.assert_allclose(fused_var, var, rtol=1e-5)
    geo = MapGeometry.from_config(cfg.map)
    coarse = ValueMap(MapGeometry(GridSpec.lattice(0.1), geo.tile, geo.limit), cfg.bvm)
    with pytest.raises(ValueError, match="different geometry"):
        fuse_value_maps([a.value_map, coarse], rect)
