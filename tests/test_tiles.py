"""The tiled map: storage, growth without shifting, the hard limit, checkpoints, team deltas and
fusion of agents whose maps have different extents."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from helpers import level_cfg, make_cfg, shoot, wall_ahead
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from edge.decision.memory import ObjectMemory
from edge.decision.shared_map import SharedMap
from edge.demo.boxworld import Box, room_walls
from edge.geometry.transforms import Pose2D
from edge.mapping.goal_projector import GoalDetection
from edge.mapping.mapper import SHARED_LAYERS, Mapper
from edge.mapping.peer import PeerMap
from edge.mapping.tiles import Layer, TileStore
from edge.mapping.value_map import fuse_posteriors

LAYERS = {"a": Layer(np.float32, 0.5), "b": Layer(np.bool_, False)}
BIG = (-10_000, 10_000, -10_000, 10_000)

rects = st.tuples(st.integers(-200, 200), st.integers(1, 90), st.integers(-200, 200), st.integers(1, 90)).map(
    lambda t: (t[0], t[0] + t[1], t[2], t[2] + t[3])
)


@settings(max_examples=60, deadline=None)
@given(rect=rects, tile=st.sampled_from([8, 16, 64]), seed=st.integers(0, 2**31 - 1))
def test_write_then_read_is_exact_and_allocates_only_changed_tiles(rect, tile, seed):
    rng = np.random.default_rng(seed)
    store = TileStore(tile, LAYERS, BIG)
    h, w = rect[1] - rect[0], rect[3] - rect[2]
    changed = rng.random((h, w)) < 0.05
    a = np.where(changed, rng.random((h, w)), 0.5).astype(np.float32)
    store.write(rect, {"a": a, "b": changed}, changed)
    back = store.read(rect)
    assert np.array_equal(back["a"], a) and np.array_equal(back["b"], changed)
    # A tile exists exactly where a changed cell is, and every tile has one.
    for key, t in store.tiles.items():
        assert t["b"].any(), key
    rows, cols = np.nonzero(changed)
    expect = {
        ((r + rect[0]) // tile, (c + rect[2]) // tile)
        for r, c in zip(rows.tolist(), cols.tolist(), strict=True)
    }
    assert set(store.tiles) == expect
    # Around the rect nothing was written: the prior.
    ring = store.read((rect[0] - 5, rect[1] + 5, rect[2] - 5, rect[3] + 5))
    assert np.all(ring["a"][:5] == 0.5) and not ring["b"][:5].any()


@settings(max_examples=40, deadline=None)
@given(first=rects, later=st.lists(rects, min_size=1, max_size=4), seed=st.integers(0, 2**31 - 1))
def test_cells_written_before_an_extension_read_back_unchanged(first, later, seed):
    """Growth never moves a cell: after writes anywhere else (new tiles, new extents), every cell
    of the first write that no later write touched reads back exactly."""
    rng = np.random.default_rng(seed)
    store = TileStore(16, LAYERS, BIG)
    h, w = first[1] - first[0], first[3] - first[2]
    a0 = rng.random((h, w)).astype(np.float32)
    store.write(first, {"a": a0, "b": np.ones((h, w), bool)})
    untouched = np.ones((h, w), dtype=bool)
    for rect in later:
        rh, rw = rect[1] - rect[0], rect[3] - rect[2]
        store.write(rect, {"a": rng.random((rh, rw)).astype(np.float32), "b": np.ones((rh, rw), bool)})
        r0, r1 = max(rect[0], first[0]), min(rect[1], first[1])
        c0, c1 = max(rect[2], first[2]), min(rect[3], first[3])
        if r0 < r1 and c0 < c1:
            untouched[r0 - first[0] : r1 - first[0], c0 - first[2] : c1 - first[2]] = False
    back = store.read(first)["a"]
    assert np.array_equal(back[untouched], a0[untouched])


def test_versions_say_which_tiles_changed_since():
    store = TileStore(16, LAYERS, BIG)
    ones = np.ones((4, 4), bool)
    store.write((0, 4, 0, 4), {"a": np.zeros((4, 4), np.float32), "b": ones})
    v1 = store.version
    store.write((40, 44, 0, 4), {"a": np.zeros((4, 4), np.float32), "b": ones})
    assert store.changed_since(v1) == [(2, 0)]
    assert store.changed_since(0) == [(0, 0), (2, 0)]
    # Writing without a changed cell stamps nothing.
    store.write((0, 4, 0, 4), store.read((0, 4, 0, 4)), np.zeros((4, 4), bool))
    assert store.changed_since(v1) == [(2, 0)]


def test_the_hard_limit_stores_nothing_beyond_it():
    store = TileStore(16, LAYERS, (-20, 20, -20, 20))
    vals = {"a": np.zeros((10, 40), np.float32), "b": np.ones((10, 40), bool)}
    store.write((0, 10, 0, 40), vals)
    back = store.read((0, 10, 0, 40))
    assert back["b"][:, :20].all() and not back["b"][:, 20:].any()
    assert all(k[1] * 16 < 20 for k in store.tiles)


def test_mapper_beyond_the_limit_maps_nothing_and_says_so():
    cfg = level_cfg(**{"map.max_extent_m": 4.0})  # +-2 m around the origin
    m = Mapper(cfg)
    depth, _ = shoot(cfg, [wall_ahead(3.02)])
    report = m.update(depth, Pose2D(0.0, 0.0, 0.0))
    assert m.bounds[3] * 0.05 <= 2.0 + 1e-9 and report.visible_cells > 0  # cut at the limit, no crash
    far = Mapper(cfg)
    far.update(depth, Pose2D(10.0, 10.0, 0.0))  # standing beyond the limit: nothing is stored
    assert far.n_tiles == 0 and far.bounds is None


def _explore(cfg, poses, boxes, goal_id: int | None = None):
    """A mapper fed frames at ``poses``; with ``goal_id`` the oracle detects that box (confidence 0.7)."""
    m = Mapper(cfg)
    for p in poses:
        depth, ids = shoot(cfg, boxes, p)
        dets = None if goal_id is None else [GoalDetection(ids == goal_id, 0.7)]
        m.update(depth, p, 0.8, dets)
    return m


ROOM = [*room_walls(-4.0, -4.0, 8.0, 4.0), Box(2.0, -1.0, 0.0, 2.5, -0.5, 0.9, id=7, label="chair")]


def test_export_import_round_trip_is_exact_and_plain(tmp_path):
    cfg = level_cfg()
    m = _explore(cfg, [Pose2D(0.0, 0.0, 0.0), Pose2D(1.0, 0.5, 1.2), Pose2D(3.0, -1.0, -2.5)], ROOM)
    meta, arrays = m.export_state()
    json.dumps(meta)  # JSON-able
    assert all(isinstance(a, np.ndarray) and a.dtype != object for a in arrays.values())
    path = tmp_path / "map.npz"
    np.savez(path, **arrays)
    with np.load(path, allow_pickle=False) as z:
        loaded = {k: z[k] for k in z.files}
    fresh = Mapper(cfg)
    fresh.import_state(json.loads(json.dumps(meta)), loaded)
    meta2, arrays2 = fresh.export_state()
    assert meta2 == meta and set(arrays2) == set(arrays)
    for k in arrays:
        assert np.array_equal(arrays[k], arrays2[k]), k
    assert fresh.bounds == m.bounds
    # The restored map keeps mapping exactly as the original does.
    depth, _ = shoot(cfg, ROOM, Pose2D(-2.0, 2.0, -0.7))
    for mm in (m, fresh):
        mm.update(depth, Pose2D(-2.0, 2.0, -0.7), 0.3)
    a, b = m.export_state()[1], fresh.export_state()[1]
    assert all(np.array_equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda meta, arr: meta.update(format="other/9"), "format 'other/9'"),
        (lambda meta, arr: meta.update(tile_cells=32), r"map.tile_cells = 32, this config has 64"),
        (lambda meta, arr: meta.update(resolution_m=0.1), r"map.resolution_m = 0.1"),
        (lambda meta, arr: arr.pop("value_map.var"), "array 'value_map.var' is missing"),
        (lambda meta, arr: arr["value_map.mu"].__setitem__((0, 0, 0), np.nan), "NaN or infinite"),
        (
            lambda meta, arr: arr.__setitem__("occupancy.logodds", arr["occupancy.logodds"][:, :8]),
            "has shape",
        ),
        (
            lambda meta, arr: arr.__setitem__("occupancy.keys", arr["occupancy.keys"] + 10_000),
            "beyond the map's hard limit",
        ),
    ],
)
def test_a_bad_checkpoint_is_refused_whole(change, message):
    cfg = level_cfg()
    m = _explore(cfg, [Pose2D(0.0, 0.0, 0.0)], ROOM)
    meta, arrays = m.export_state()
    arrays = {k: v.copy() for k, v in arrays.items()}
    change(meta, arrays)
    target = _explore(cfg, [Pose2D(1.0, 1.0, 2.0)], ROOM)
    before = target.export_state()[1]
    with pytest.raises(ValueError, match=message):
        target.import_state(meta, arrays)
    after = target.export_state()[1]
    assert all(np.array_equal(before[k], after[k]) for k in before)  # nothing half-applied


def test_object_memory_round_trip_and_bad_input():
    mem = ObjectMemory(make_cfg("go1").memory)
    mem.remember("chair", 1.0, 2.0, 0.9, 3, np.arange(4, dtype=np.float32))
    mem.remember("sofa", -40.0, 15.5, 0.7, 8)
    mem.remember("chair", 1.2, 2.1, 0.8, 9, np.ones(4, dtype=np.float32))  # merged sighting
    meta, arrays = mem.export_state()
    json.dumps(meta)
    back = ObjectMemory(make_cfg("go1").memory)
    back.import_state(meta, arrays)
    assert [(e.label, e.x, e.y, e.confidence, e.step, e.sightings) for e in back.entries] == [
        (e.label, e.x, e.y, e.confidence, e.step, e.sightings) for e in mem.entries
    ]
    assert np.array_equal(back.entries[0].embedding, mem.entries[0].embedding)
    assert back.entries[1].embedding is None
    bad = json.loads(json.dumps(meta))
    bad["entries"][1]["confidence"] = 3.0
    with pytest.raises(ValueError, match="entry 1 \\('sofa'\\) has an out-of-range value"):
        back.import_state(bad, arrays)
    with pytest.raises(ValueError, match="names embedding row 0 of 0"):
        back.import_state(meta, {"embeddings": np.zeros((0, 0))})


def test_ros_export_covers_the_explored_bounding_box():
    cfg = level_cfg()
    m = _explore(cfg, [Pose2D(0.0, 0.0, 0.0), Pose2D(0.0, 0.0, math.pi)], ROOM)
    ros = m.to_ros_occupancy()
    r0, r1, c0, c1 = m.bounds
    assert (ros.height, ros.width) == (r1 - r0, c1 - c0)
    assert (ros.origin_x, ros.origin_y) == pytest.approx((c0 * 0.05, r0 * 0.05))
    grid = m.geometry.window(m.bounds)
    expect = m.occupancy.window(m.bounds)
    data = ros.data.reshape(ros.height, ros.width)
    assert np.array_equal(data == -1, ~expect.explored)
    assert np.all(data[expect.obstacle_mask() & (expect.logodds >= 1.5)] == 100)
    assert grid.shape == data.shape


# --- team deltas and fusion -------------------------------------------------------------------


def _delta_round_trip(m: Mapper, peer: PeerMap, since: int, evidence: bool = False) -> int:
    keys = m.changed_tiles(since, evidence)
    karr, layers = m.export_tiles(keys, evidence)
    peer.apply_tiles(karr, layers)
    return m.version


def test_peer_tiles_rebuild_the_peers_map_and_apply_idempotently():
    cfg = level_cfg()
    m = Mapper(cfg)
    peer = PeerMap(cfg, "robot1")
    since = 0
    for p in (Pose2D(0.0, 0.0, 0.0), Pose2D(2.0, 1.0, 1.0), Pose2D(5.0, -2.0, -0.5)):
        depth, _ = shoot(cfg, ROOM, p)
        m.update(depth, p, 0.6)
        changed = m.changed_tiles(since)
        assert changed and set(changed) <= set(m.stores["occupancy"].tiles) | set(m.stores["value_map"].tiles)
        since = _delta_round_trip(m, peer, since)
    assert m.changed_tiles(since) == []  # nothing new: an empty delta
    rect = m.bounds
    a, b = m.window(rect), peer.window(rect)
    for name in SHARED_LAYERS:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    karr, layers = m.export_tiles(m.changed_tiles(0))
    peer.apply_tiles(karr, layers)  # the same delta again: no change
    b2 = peer.window(rect)
    assert all(np.array_equal(getattr(b, n), getattr(b2, n)) for n in SHARED_LAYERS)
    assert peer.bounds == m.bounds


@pytest.mark.parametrize(
    ("mangle", "message"),
    [
        (lambda k, lay: lay["var"].__setitem__((0, 0, 0), 0.0), "variance that is not positive"),
        (lambda k, lay: lay["mu"].__setitem__((0, 0, 0), np.nan), "NaN or infinite"),
        (lambda k, lay: lay.pop("visited"), "layers"),
        (lambda k, lay: lay.__setitem__("logodds", lay["logodds"].astype(np.float64)), "dtype float64"),
        (lambda k, lay: k.__setitem__(slice(None), 99_999), "beyond the map's hard limit"),
    ],
)
def test_untrusted_peer_tiles_are_refused_without_touching_the_map(mangle, message):
    cfg = level_cfg()
    m = _explore(cfg, [Pose2D(0.0, 0.0, 0.0)], ROOM)
    peer = PeerMap(cfg)
    karr, layers = m.export_tiles(m.changed_tiles(0))
    peer.apply_tiles(karr, layers)
    before = peer.window(m.bounds)
    karr, layers = m.export_tiles(m.changed_tiles(0))
    layers = {k: v.copy() for k, v in layers.items()}
    karr = karr.copy()
    mangle(karr, layers)
    with pytest.raises(ValueError, match=message):
        peer.apply_tiles(karr, layers)
    after = peer.window(m.bounds)
    assert all(np.array_equal(getattr(before, n), getattr(after, n)) for n in SHARED_LAYERS)


def _reference_fusion(mappers: list[Mapper], rect, cfg):
    """The paper's merge written out on one large fixed dense grid per agent."""
    wins = [m.window(rect) for m in mappers]
    explored = np.logical_or.reduce([w.explored for w in wins])
    lo = np.full(explored.shape, -np.inf)
    for w in wins:
        lo = np.where(w.explored, np.maximum(lo, w.logodds), lo)
    lo = np.where(explored, lo, 0.0)
    mu, var = fuse_posteriors([(w.mu, w.var) for w in wins], cfg.bvm.mu0, cfg.bvm.var0)
    return explored, lo, mu, var, np.max([w.evidence for w in wins], axis=0)


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    starts=st.lists(
        st.tuples(st.floats(-15, 15), st.floats(-15, 15), st.floats(-math.pi, math.pi)),
        min_size=2,
        max_size=3,
    ),
    frames=st.integers(1, 4),
    tile=st.sampled_from([16, 64]),
)
@example(starts=[(-5.0, 0.5, 0.0), (5.0, -0.5, math.pi), (0.0, -12.0, 1.2)], frames=2, tile=16)
def test_fusion_across_extents_equals_fusion_on_one_large_grid(starts, frames, tile):
    """Agents that explored different, partly overlapping areas (different tiles and extents),
    fused through their mappers and through tiles received from them, equal the merge computed on
    one 40 x 40 m fixed grid."""
    cfg = level_cfg(**{"map.tile_cells": tile})
    boxes = [*room_walls(-18.0, -18.0, 18.0, 18.0), Box(-2.0, -2.0, 0.0, 2.0, 2.0, 1.0, id=7)]
    mappers = []
    for x, y, yaw in starts:
        poses = [
            Pose2D(x + 0.4 * k * math.cos(yaw), y + 0.4 * k * math.sin(yaw), yaw + 0.7 * k)
            for k in range(frames)
        ]
        mappers.append(_explore(cfg, poses, boxes, goal_id=7))
    big = (-400, 400, -400, 400)  # 40 x 40 m
    explored, lo, mu, var, ev = _reference_fusion(mappers, big, cfg)
    peers = []
    for i, m in enumerate(mappers[1:]):
        p = PeerMap(cfg, f"robot{i + 1}")
        _delta_round_trip(m, p, 0, evidence=True)
        peers.append(p)
    for shared in (SharedMap.from_mappers(mappers), SharedMap([mappers[0], *peers], cfg)):
        w = shared.window(big)
        assert np.array_equal(w.explored, explored)
        assert np.array_equal(w.logodds, lo.astype(np.float32))
        np.testing.assert_allclose(w.mu, mu, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(w.var, var, rtol=1e-6, atol=1e-7)
        crop = shared.crop(big)
        assert np.array_equal(crop.obstacle, explored & (lo >= cfg.occupancy.occupied_threshold))
        assert np.array_equal(w.evidence, ev)
        if starts[0] == (-5.0, 0.5, 0.0):
            assert ev.max() > 0.5  # the worked example: two agents see the goal box
        cand = shared.goal_candidate_cells()
        rows, cols = np.nonzero(ev >= cfg.projector.map_threshold)
        assert np.array_equal(cand[0], rows + big[0]) and np.array_equal(cand[1], cols + big[2])


def test_memory_grows_with_the_explored_area_not_the_trajectory_box():
    """Two views 40 m apart: the tiles are those two views, not the 40 m box between them."""
    cfg = level_cfg()
    dx, dy = 12 * 3.2, 10 * 3.2  # whole tiles apart, so both views cover the same tile pattern

    def wall(x, y):
        return Box(x + 3.02, y - 6.0, 0.0, x + 3.12, y + 6.0, 2.5)

    one = _explore(cfg, [Pose2D(0.0, 0.0, 0.0)], [wall(0.0, 0.0)])
    two = _explore(cfg, [Pose2D(0.0, 0.0, 0.0), Pose2D(dx, dy, 0.0)], [wall(0.0, 0.0), wall(dx, dy)])
    assert two.n_tiles == 2 * one.n_tiles
    assert two.resident_bytes == 2 * one.resident_bytes
    r0, r1, c0, c1 = two.bounds
    box_cells = (r1 - r0) * (c1 - c0)
    assert two.resident_bytes < 0.1 * box_cells * 18  # the dense box would hold ~18 bytes per cell


def test_a_mappers_cells_read_back_unchanged_after_the_map_extends_far_away():
    """Map a room, then keep mapping 30 m away (new tiles, a much larger extent): every layer over
    the first room reads back exactly as before; nothing shifted."""
    cfg = level_cfg()
    m = _explore(cfg, [Pose2D(0.0, 0.0, 0.0), Pose2D(1.0, 0.5, 1.2)], ROOM, goal_id=7)
    rect = m.bounds
    before = m.window(rect)
    tiles_before = m.n_tiles
    far = [*room_walls(26.0, 26.0, 36.0, 34.0)]
    for k in range(4):
        p = Pose2D(30.0 + k, 30.0, 0.8 * k)
        depth, _ = shoot(cfg, far, p)
        m.update(depth, p, 0.2, [])  # the detector ran there and saw nothing
    after = m.window(rect)
    assert m.n_tiles > tiles_before and m.bounds != rect
    for name in ("logodds", "explored", "visited", "mu", "var", "evidence"):
        assert np.array_equal(getattr(before, name), getattr(after, name)), name
