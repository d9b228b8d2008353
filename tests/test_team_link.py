"""One robot's end of the team (edge/team/link.py, member.py) over the in-memory bus: deltas fuse as
the in-process team fuses, merging is idempotent and order independent, lost deltas are repaired
by the rolling refresh, silent peers are dropped and come back, and untrusted input never gets in."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from helpers import level_cfg, shoot
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_tiles import ROOM

from edge.decision.actions import Action
from edge.decision.agent import StepResult
from edge.decision.shared_map import SharedMap
from edge.geometry.transforms import Pose2D
from edge.mapping.goal_projector import GoalDetection
from edge.mapping.mapper import SHARED_LAYERS, Mapper
from edge.team.link import TeamLink
from edge.team.member import TeamMember, to_world
from edge.team.protocol import Claim, Envelope, GoalEvent, Heartbeat, MapDelta, decode, encode
from edge.team.transport import FaultInjector, MemoryBus

POSES = (Pose2D(0.0, 0.0, 0.0), Pose2D(2.0, 1.0, 1.0), Pose2D(5.0, -2.0, -0.5), Pose2D(-2.0, 2.0, 2.5))
LOGODDS_TOL = 0.0128  # half a quantisation step of the go1 range (test_team_protocol)


class Wall:
    def __init__(self):
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _cfg(**team):
    cfg = level_cfg()
    return dataclasses.replace(cfg, team=dataclasses.replace(cfg.team, **team))


def _pair(cfg=None, faults=None):
    cfg = cfg or _cfg()
    bus, wall = MemoryBus(faults), Wall()
    a = TeamLink(cfg, bus.endpoint(), "robot0", session="a", wall=wall)
    b = TeamLink(cfg, bus.endpoint(), "robot1", session="b", wall=wall)
    return cfg, a, b, wall


def _map(cfg, poses=POSES, detect=True):
    m = Mapper(cfg)
    for p in poses:
        depth, ids = shoot(cfg, ROOM, p)
        m.update(depth, p, 0.6, [GoalDetection(ids == 7, 0.7)] if detect else None)
        yield m


def _close(own, peer, rect, logodds_tol=LOGODDS_TOL):
    """The peer's copy equals the sender's map within the quantisation bounds."""
    a, b = own.window(rect), peer.window(rect)
    assert np.array_equal(a.explored, b.explored) and np.array_equal(a.visited, b.visited)
    assert np.abs(a.logodds - b.logodds).max() <= logodds_tol
    assert np.allclose(a.var, b.var, rtol=2**-11, atol=0)
    assert np.allclose(a.mu, b.mu, rtol=2**-10 + 1e-5, atol=1e-6)
    assert np.abs(a.evidence - b.evidence).max() <= 2**-12


def test_deltas_rebuild_the_peers_map_and_fuse_as_the_in_process_team():
    cfg, a, b, _ = _pair()
    own = Mapper(cfg)
    depth, _ = shoot(cfg, ROOM, Pose2D(-1.0, -1.0, 0.5))
    own.update(depth, Pose2D(-1.0, -1.0, 0.5), 0.3)
    for t, m in enumerate(_map(cfg)):
        assert a.publish_map(m, t * 0.5) > 0
        b.poll()
    assert b.drops == {} and b.received["MapDelta"] >= len(POSES)
    peer = b.peer_maps()[0]
    rect = m.bounds
    _close(m, peer, rect)
    # Fused exactly as in process (BVM prior once, occupancy max), up to the quantisation.
    wire, local = SharedMap([own, peer], cfg).window(rect), SharedMap.from_mappers([own, m]).window(rect)
    assert np.array_equal(wire.explored, local.explored)
    assert np.abs(wire.logodds - local.logodds).max() <= LOGODDS_TOL
    assert np.allclose(wire.var, local.var, rtol=2e-3) and np.allclose(
        wire.mu, local.mu, rtol=2e-3, atol=1e-5
    )
    unobserved = ~local.explored & (local.var == np.float32(cfg.bvm.var0))
    assert unobserved.any() and np.all(wire.var[unobserved] == np.float32(cfg.bvm.var0))  # prior once


def _messages(cfg):
    """Every map message robot0 sent over a short exploration, as bytes."""
    bus = MemoryBus()
    sender = TeamLink(cfg, bus.endpoint(), "robot0", session="a")
    sink = bus.endpoint()
    for t, m in enumerate(_map(cfg)):
        sender.publish_map(m, t * 0.5)
    return [d for ch, d in sink.poll() if ch == "map"], m


CFG = _cfg()
MSGS, SENDER = _messages(CFG)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.permutations(range(len(MSGS))), st.lists(st.integers(0, len(MSGS) - 1), max_size=6))
def test_merging_is_idempotent_and_order_independent(order, repeats):
    ref = TeamLink(CFG, MemoryBus().endpoint(), "robot1")
    for d in MSGS:
        ref.receive("map", d)
    shuffled = TeamLink(CFG, MemoryBus().endpoint(), "robot1")
    for i in [*order, *repeats]:  # any order, any message again
        shuffled.receive("map", MSGS[i])
    rect = SENDER.bounds
    w1, w2 = ref.peer_maps()[0].window(rect), shuffled.peer_maps()[0].window(rect)
    for name in (*SHARED_LAYERS, "evidence"):
        assert np.array_equal(getattr(w1, name), getattr(w2, name)), name
    _close(SENDER, shuffled.peer_maps()[0], rect)


def test_lost_deltas_converge_after_one_refresh_period():
    cfg = _cfg(refresh_period_s=3.0)
    faults = FaultInjector(drop=0.6, channels=("map",), seed=3)
    cfg, a, b, _ = _pair(cfg, faults)
    t = 0.0
    for m in _map(cfg):
        a.publish_map(m, t)
        b.poll()
        t += 0.5
    assert faults.dropped > 0
    peer = b.peer_maps()[0] if b.peers else None
    rect = m.bounds
    assert peer is None or not np.array_equal(peer.window(rect).explored, m.window(rect).explored)
    faults.drop = 0.0  # the link recovers; nothing changes on the map: only the refresh repairs it
    for _ in range(int(cfg.team.refresh_period_s * cfg.map.update_hz)):
        a.publish_map(m, t)
        b.poll()
        t += 0.5
    _close(m, b.peer_maps()[0], rect)
    assert a.traffic.bytes["refresh"] > 0 and a.traffic.bytes["delta"] > 0


def test_a_silent_peer_is_dropped_its_claim_expires_and_a_restart_resynchronises():
    cfg, a, b, wall = _pair(_cfg(heartbeat_timeout_s=3.0, refresh_period_s=2.0))
    maps = list(_map(cfg))
    m = maps[-1]
    a.publish_map(m, 0.0)
    a.publish_claim(0, "ep/0", (40, 12), 0.9)
    a.heartbeat(0, m.version, 1, force=True)
    b.poll()
    assert b.alive() == ["robot0"] and b.peer_targets(0) == [(40, 12)]
    tiles_before = dict(b.peers["robot0"].tile_versions)
    wall.t = 2.9
    b.poll()
    assert b.peer_targets(0) == [(40, 12)]
    wall.t = 3.1  # silent for longer than T
    b.poll()
    assert b.alive() == [] and b.peer_targets(0) == []
    assert b.peers["robot0"].tile_versions == tiles_before and b.peer_maps()[0].n_tiles > 0  # tiles stay
    # The robot restarts (a new session, an empty map): it is back, and b restarts its refresh.
    a2 = TeamLink(cfg, a.transport, "robot0", session="a2", wall=wall)
    b._cursor = 5
    a2.heartbeat(0, 0, 0, force=True)
    b.poll()
    assert b.alive() == ["robot0"] and b._cursor == 0 and b.peers["robot0"].tile_versions == {}
    # b's own map reaches the newcomer within one refresh period.
    own = maps[1]
    for k in range(int(cfg.team.refresh_period_s * cfg.map.update_hz)):
        b.publish_map(own, 10.0 + k * 0.5)
        a2.poll()
    _close(own, a2.peer_maps()[0], own.bounds)
    # A late message of the old run is refused.
    a.heartbeat(0, m.version, 2, force=True)
    b.poll()
    assert b.drops["stale_session"] == 1


def test_claims_of_predecessors_only_for_the_same_goal():
    cfg = _cfg()
    bus = MemoryBus()
    links = {r: TeamLink(cfg, bus.endpoint(), r, session=r) for r in ("robot0", "robot1", "robot2")}
    links["robot0"].publish_claim(1, "g1", (10, 10), 0.5)
    links["robot2"].publish_claim(1, "g1", (30, 30), 0.5)
    links["robot1"].poll()
    assert links["robot1"].peer_targets(1) == [(10, 10)]  # robot2 comes after robot1
    assert links["robot1"].peer_targets(2) == []  # a claim for another goal does not count
    links["robot2"].poll()
    assert links["robot2"].peer_targets(1) == [(10, 10)]
    links["robot0"].poll()
    assert links["robot0"].peer_targets(1) == []
    assert links["robot0"].order() == ["robot0", "robot2"]  # robot1 has not spoken yet


def _delta_bytes(cfg, change=None, robot="robot0", **kw) -> bytes:
    sink = MemoryBus()
    link = TeamLink(CFG, sink.endpoint(), robot, session="x")  # the sender: any id
    rx = sink.endpoint()
    link.publish_map(SENDER, 0.0)
    d = decode(rx.poll()[0][1])
    if change is not None:
        change(d.arrays)
    return encode(dataclasses.replace(d, **kw))


def _env(robot="robot0", seq=1):
    return Envelope(robot, "x", seq, 0.0)


@pytest.mark.parametrize(
    ("channel", "data", "reason"),
    [
        ("map", b"garbage", "truncated"),
        ("map", _delta_bytes(CFG, lambda a: a["keys"].__setitem__((0, 0), 99_999)), "out_of_range"),
        ("map", _delta_bytes(CFG, lambda a: a["precision"].__setitem__((0, 0, 0), np.nan)), "nan"),
        ("map", _delta_bytes(CFG, tile=32), "geometry_mismatch"),
        ("map", _delta_bytes(CFG, bvm_prior=(0.5, 1.0)), "prior_mismatch"),
        ("map", _delta_bytes(CFG, lambda a: a.__setitem__("keys", a["keys"][:1])), "bad_arrays"),
        ("map", _delta_bytes(CFG, robot="intruder"), "unknown_robot"),
        ("claims", encode(Claim(_env(), 0, "g", (10**7, 0), 1.0)), "out_of_range"),
        ("map", encode(Heartbeat(_env(), 0, 0)), "wrong_channel"),
        ("heartbeat", encode(Heartbeat(_env("robot1"), 0, 0)), "duplicate_id"),
    ],
)
def test_untrusted_messages_are_dropped_counted_and_leave_the_map_alone(channel, data, reason):
    cfg = _cfg(peers="robot0,robot2")
    rx = TeamLink(cfg, MemoryBus().endpoint(), "robot1", session="mine")
    good = _delta_bytes(cfg)
    assert rx.receive("map", good) is not None
    before = rx.peer_maps()[0].window(SENDER.bounds)
    assert rx.receive(channel, data) is None  # never raises
    assert rx.drops[reason] == 1, rx.drops
    after = rx.peer_maps()[0].window(SENDER.bounds)
    for name in (*SHARED_LAYERS, "evidence"):
        assert np.array_equal(getattr(before, name), getattr(after, name)), name


def test_a_flood_is_cut_at_the_configured_rate_and_stale_messages_are_dropped():
    _, a, b, wall = _pair(_cfg(max_messages_per_s=10))
    for k in range(50):
        a.heartbeat(0, 0, k, force=True)
    b.poll()
    assert b.received["Heartbeat"] == 10 and b.drops["flood"] == 40
    wall.t = 1.0  # the bucket refills at the rate
    a.heartbeat(0, 0, 99, force=True)
    b.poll()
    assert b.received["Heartbeat"] == 11
    old = encode(Heartbeat(Envelope("robot0", "a", 3, 0.0), 0, 0, 0))
    assert b.receive("heartbeat", old) is None and b.drops["stale"] == 1


def test_goal_events_end_the_goal_for_the_team_once():
    cfg = _cfg()
    bus = MemoryBus()
    m0 = TeamMember(cfg, bus.endpoint(), robot_id="robot0")
    m1 = TeamMember(cfg, bus.endpoint(), robot_id="robot1")
    m0.start_goal("ep/0")
    m1.start_goal("ep/0")
    assert m1.before_decide() is None
    m0.link.publish_goal_event("stop", 0, "ep/0", (1.0, 2.0))
    m0.link.publish_goal_event("stop", 0, "ep/0", (1.0, 2.0))  # repeated on purpose
    assert m1.before_decide() == "robot0"
    assert m1.link.received["GoalEvent"] == 2  # switch + one stop; the repeat is not an event
    m1.start_goal("ep/1")
    assert m1.before_decide() is None and m1.goal_index == 1
    # A STOP for a goal this robot has not started yet still ends it when it does.
    m0.link.publish_goal_event("stop", 2, "ep/2")
    m1.before_decide()
    m1.start_goal("ep/2")
    assert m1.before_decide() == "robot0"
    # A robot that drives to a goal candidate announces it once per goal.
    m0.start_goal("ep/2")
    go = StepResult(Action.FORWARD, "running", (3, 4), None)
    for found in (False, True, True):
        m0.after_step(Mapper(cfg), go, 0.0, (1.5, 2.5), 0.5, found=found)
    m1.before_decide()
    assert m1.found_by_peer == {"ep/2": [("robot0", (1.5, 2.5))]}
    m1.start_goal("ep/2")  # the same goal again (a resubmission) is not a new one
    assert m1.goal_index == 2
    for k in (3, 4):  # goals without an id are named by their index in the stream
        m1.start_goal("")
        assert (m1.goal_id, m1.goal_index) == (f"#{k}", k) and m1.before_decide() is None


def test_initial_pose_frame_composes_the_odometry_origin():
    p = to_world(Pose2D(1.0, 0.0, 0.0), (2.0, 3.0, np.pi / 2))
    assert (p.x, p.y, p.yaw) == pytest.approx((2.0, 4.0, np.pi / 2))
    cfg = _cfg(frame="initial_pose", initial_pose=(2.0, 3.0, np.pi / 2))
    m = TeamMember(cfg, MemoryBus().endpoint())
    w = m.world_pose(Pose2D(0.0, 1.0, np.pi))
    assert (w.x, w.y, w.yaw) == pytest.approx((1.0, 3.0, -np.pi / 2))
    assert TeamMember(_cfg(), MemoryBus().endpoint()).world_pose(Pose2D(0.0, 1.0, 0.5)) == Pose2D(
        0.0, 1.0, 0.5
    )


def test_bad_team_config_is_named():
    with pytest.raises(ValueError, match=r"team\.robot_id"):
        TeamLink(_cfg(robot_id="robot 0"), MemoryBus().endpoint())
    with pytest.raises(ValueError, match=r"team\.peers"):
        TeamLink(_cfg(peers="robot1,bad id"), MemoryBus().endpoint())
    with pytest.raises(ValueError, match="own id"):
        TeamLink(_cfg(peers="robot0"), MemoryBus().endpoint())


def test_messages_of_every_kind_are_sent_and_counted():
    _, a, b, _ = _pair()
    a.publish_claim(0, "g", None, float("nan"))
    a.publish_goal_event("found", 0, "g", (0.5, 0.5))
    a.heartbeat(0, 0, force=True)
    b.poll()
    assert b.received == {"Claim": 1, "GoalEvent": 1, "Heartbeat": 1}
    assert isinstance(b.take_events()[0], GoalEvent) and b.peers["robot0"].claim.score == 0.0
    assert not isinstance(decode(encode(Heartbeat(_env(), 0, 0))), MapDelta)
    assert set(a.traffic.bytes) == {"claims", "goals", "heartbeat"}


def test_goal_evidence_counts_only_for_the_goal_this_robot_works_on():
    """Evidence is per goal: a peer's evidence of the previous goal must not make this robot STOP at
    the previous goal's object (it did before deltas named their goal)."""
    cfg, a, b, _ = _pair()
    m = list(_map(cfg))[-1]
    a.start_goal(0)
    b.start_goal(0)
    a.publish_map(m, 0.0)
    b.poll()
    peer = b.peers["robot0"].map
    assert peer.candidates.cells()[0].size > 0  # the goal object, seen by robot0, for goal 0
    b.start_goal(1)  # robot1 moves on first: robot0's evidence of goal 0 goes, its map stays
    assert peer.candidates.cells()[0].size == 0 and peer.n_tiles > 0
    a.publish_map(m, 1.0, force=True)  # robot0, still on goal 0, refreshes everything
    a.send_tiles(m, sorted(m.stores["goals"].tiles), m.version, refresh=True)
    b.poll()
    assert peer.candidates.cells()[0].size == 0  # occupancy and value map taken, evidence not
    a.start_goal(1)
    a.send_tiles(m, sorted(m.stores["goals"].tiles), m.version, refresh=True)
    b.poll()
    assert peer.candidates.cells()[0].size > 0  # the same goal now: the evidence counts
