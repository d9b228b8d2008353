"""DistGate (paper Appendix): every branch, with the exact decision and reason, and the boundaries."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from edge.config.schema import StopGateConfig
from edge.decision.stop_gate import GateDecision, check_stop

PATCHED = StopGateConfig()  # 3.0 m, a projection required
UNPATCHED = StopGateConfig(require_projection=False)


@pytest.mark.parametrize(
    ("distance", "cfg", "expected"),
    [
        (None, PATCHED, GateDecision(False, "no_projection")),
        (None, UNPATCHED, GateDecision(True, "no_projection_allowed")),
        (0.0, PATCHED, GateDecision(True, "ok")),
        (2.99, PATCHED, GateDecision(True, "ok")),
        (3.0, PATCHED, GateDecision(True, "ok")),  # at the limit: allowed
        (3.0001, PATCHED, GateDecision(False, "too_far")),
        (3.5, UNPATCHED, GateDecision(False, "too_far")),  # the unpatched gate still checks distance
        (0.4, UNPATCHED, GateDecision(True, "ok")),
        (1.5, StopGateConfig(max_stop_distance_m=1.0), GateDecision(False, "too_far")),
    ],
)
def test_each_branch(distance, cfg, expected):
    got = check_stop(distance, cfg)
    assert got == expected
    assert got.allowed is expected.allowed  # a real bool, not merely falsy


@given(st.floats(0.0, 50.0), st.floats(0.0, 100.0))
def test_a_projection_is_allowed_exactly_within_the_limit(distance, limit):
    got = check_stop(distance, StopGateConfig(max_stop_distance_m=limit))
    assert got.allowed == (distance <= limit)
    assert got.reason == ("ok" if distance <= limit else "too_far")


@pytest.mark.parametrize(
    ("distance", "match", "min_match", "expected"),
    [
        (1.0, 0.39, 0.4, GateDecision(False, "low_match")),
        (1.0, 0.4, 0.4, GateDecision(True, "ok")),  # at the threshold: allowed
        (None, 0.1, 0.4, GateDecision(False, "low_match")),  # the match is checked first
        (9.0, 0.1, 0.4, GateDecision(False, "low_match")),
        (9.0, 0.9, 0.4, GateDecision(False, "too_far")),
        (1.0, None, 0.9, GateDecision(True, "ok")),  # no matcher: no match check
    ],
)
def test_the_match_score_of_the_backing_detections(distance, match, min_match, expected):
    got = check_stop(distance, PATCHED, match_score=match, min_match=min_match)
    assert got == expected
    assert got.allowed is expected.allowed


def test_by_default_any_match_score_is_enough():
    assert check_stop(1.0, PATCHED, match_score=0.0) == GateDecision(True, "ok")
    assert check_stop(1.0, PATCHED, match_score=0.3) == GateDecision(True, "ok")
