"""The mapper's state and deltas by hand: the exact errors of a bad checkpoint or peer delta, what
an import restores (version, bounds, no stale tiles), the layout of an export (priors where a store
has no tile, dtypes of an empty one), the goal observation's radius and the other detections."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import level_cfg, shoot, wall_ahead

from edge.demo.boxworld import Box
from edge.geometry.transforms import Pose2D
from edge.mapping.goal_projector import GoalDetection
from edge.mapping.mapper import Mapper, union_bounds
from edge.mapping.peer import PeerMap

ORIGIN = Pose2D(0.0, 0.0, 0.0)
CHAIR = Box(2.0, -0.25, 0.0, 2.5, 0.25, 0.9, id=7, label="chair")
SOFA = Box(2.0, 0.8, 0.0, 2.6, 1.4, 0.8, id=8, label="sofa")
CFG = level_cfg()


def _mapped(cfg=CFG, detect=False) -> Mapper:
    m = Mapper(cfg)
    depth, ids = shoot(cfg, [wall_ahead(4.02), CHAIR, SOFA])
    m.update(depth, ORIGIN, 0.7, [GoalDetection(ids == CHAIR.id, 0.9)] if detect else None)
    return m


def _state():
    meta, arrays = _mapped().export_state()
    return meta, {k: v.copy() for k, v in arrays.items()}


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda meta, arr: ["not", "a", "dict"], r"^map state: format 'list' is not 'anygoal-map/1'$"),
        (lambda meta, arr: {k: v for k, v in meta.items() if k != "format"}, r"format None is not"),
        (
            lambda meta, arr: {k: v for k, v in meta.items() if k != "resolution_m"},
            r"^map state: written at map.resolution_m = None, this config has 0.05$",
        ),
        (
            lambda meta, arr: {k: v for k, v in meta.items() if k != "tile_cells"},
            r"^map state: written with map.tile_cells = None, this config has 64$",
        ),
        (lambda meta, arr: (arr.pop("goals.keys"), meta)[1], r"^map state: array 'goals.keys' is missing$"),
        (
            lambda meta, arr: (
                arr.__setitem__("goals.evidence", arr["goals.evidence"].astype(np.float64)) or meta
            ),
            r"^map state 'goals': layer 'evidence' has dtype float64, expected float32$",
        ),
    ],
)
def test_a_bad_checkpoint_is_named_exactly(change, message):
    meta, arrays = _state()
    meta = change(meta, arrays)
    target = _mapped()
    before = target.export_state()[1]
    with pytest.raises(ValueError, match=message):
        target.import_state(meta, arrays)
    after = target.export_state()[1]
    assert all(np.array_equal(before[k], after[k]) for k in before)


def test_an_import_restores_the_version_and_replaces_every_tile():
    meta, arrays = _state()
    assert meta["limit"] == [-2000, 2000, -2000, 2000]  # the 200 m extent at 5 cm, for a reader's checks
    assert meta["stores"]["occupancy"]["layers"] == ["explored", "logodds", "visited"]
    assert meta["stores"]["goals"] == {"tiles": 0, "layers": ["evidence"]}
    target = _mapped(detect=True)  # holds goal evidence the state does not
    assert target.goals.store.tiles
    target.import_state({**meta, "version": 500}, arrays)
    assert target.clock.now == 500 and target.version == 500 and target.last_frame is None
    assert not target.goals.store.tiles and target.bounds == _mapped().bounds
    fresh = Mapper(CFG)
    del meta["version"]  # an old checkpoint without one: the clock only moves on
    fresh.import_state(meta, arrays)
    assert fresh.clock.now == 5  # a tick per store cleared (3) and per non-empty import (2)
    empty = Mapper(CFG)
    meta0, arrays0 = Mapper(CFG).export_state()
    empty_target = _mapped()
    empty_target.import_state(meta0, arrays0)
    assert empty_target.n_tiles == 0 and empty_target.bounds is None and empty.n_tiles == 0


def test_an_export_of_tiles_carries_priors_and_keeps_dtypes():
    m = _mapped(detect=True)
    keys = sorted(m.stores["occupancy"].tiles)
    far = (30, 30)  # a tile no store has
    karr, layers = m.export_tiles([*keys, far], evidence=True)
    assert karr.dtype == np.int64 and karr.tolist()[-1] == [30, 30]
    assert set(layers) == {"logodds", "explored", "visited", "mu", "var", "evidence"}
    assert layers["mu"][-1].min() == layers["mu"][-1].max() == np.float32(0.5)
    assert layers["var"][-1].max() == np.float32(CFG.bvm.var0) and not layers["explored"][-1].any()
    assert layers["evidence"][-1].max() == 0.0 and layers["evidence"].max() == pytest.approx(0.9)
    k0, l0 = m.export_tiles([])
    assert k0.shape == (0, 2) and set(l0) == {"logodds", "explored", "visited", "mu", "var"}
    assert {n: a.dtype for n, a in l0.items()} == {
        "logodds": np.float32,
        "explored": np.bool_,
        "visited": np.bool_,
        "mu": np.float32,
        "var": np.float32,
    }
    assert all(a.shape == (0, 64, 64) for a in l0.values())
    assert m.export_tiles([], evidence=True)[1]["evidence"].dtype == np.float32


def test_goal_evidence_alone_is_a_change_only_when_asked_for():
    m = _mapped()
    v = m.version
    ev = m.goals.store
    ev.write((640, 641, 640, 641), {"evidence": np.ones((1, 1), np.float32)})
    assert m.version == v + 1 and m.changed_tiles(v) == [] and m.changed_tiles(v, evidence=True) == [(10, 10)]
    assert m.n_tiles == len(m.stores["occupancy"].tiles | m.stores["value_map"].tiles) + 1
    assert m.resident_bytes == sum(s.nbytes for s in m.stores.values())


@pytest.mark.parametrize("relevance", [0.0, 1.0])
def test_relevance_at_the_ends_is_valid(relevance):
    depth, _ = shoot(CFG, [wall_ahead(2.02)])
    assert Mapper(CFG).update(depth, ORIGIN, relevance).visible_cells > 0


def test_a_bad_relevance_is_named():
    depth, _ = shoot(CFG, [wall_ahead(2.02)])
    with pytest.raises(ValueError, match=r"^relevance must be in \[0, 1\] or None, got 1.5$"):
        Mapper(CFG).update(depth, ORIGIN, 1.5)


def test_a_numpy_relevance_maps_as_the_same_float():
    depth, _ = shoot(CFG, [wall_ahead(2.02)])
    a, b = Mapper(CFG), Mapper(CFG)
    a.update(depth, ORIGIN, 0.7)
    b.update(depth, ORIGIN, np.float64(0.7))
    wa, wb = a.window(a.bounds), b.window(b.bounds)
    assert np.array_equal(wa.mu, wb.mu) and np.array_equal(wa.var, wb.var) and wb.mu.dtype == np.float32


def test_the_goal_observation_covers_exactly_the_update_radius():
    cfg = level_cfg(**{"bvm.update_radius_px": 3})
    m = Mapper(cfg)
    depth, ids = shoot(cfg, [wall_ahead(4.02), CHAIR])
    report = m.update(depth, ORIGIN, None, [GoalDetection(ids == CHAIR.id, 0.9)])
    (p,) = report.projections
    # Without relevance the view is observed at mu0 and keeps mu = 0.5: only the goal raises it.
    rect = (int(p.rows.min()) - 5, int(p.rows.max()) + 6, int(p.cols.min()) - 5, int(p.cols.max()) + 6)
    mu = m.window(rect).mu
    rr, cc = np.mgrid[rect[0] : rect[1], rect[2] : rect[3]]
    d2 = np.min([(rr - r) ** 2 + (cc - c) ** 2 for r, c in zip(p.rows, p.cols, strict=True)], axis=0)
    assert np.array_equal(mu > 0.5, d2 <= 9)


def test_other_detections_are_located_even_in_a_frame_that_saw_nothing():
    m = Mapper(CFG)
    depth, ids = shoot(CFG, [wall_ahead(4.02), CHAIR, SOFA])
    sofa = GoalDetection(ids == SOFA.id, 0.8, "sofa")
    report = m.update(depth, ORIGIN, None, None, [sofa])
    ((det, verdict),) = report.others
    assert det is sofa and verdict.accepted and verdict.confidence == 0.8
    assert not m.goals.store.tiles  # located only: no goal evidence
    blind = np.zeros_like(depth)
    ((_, verdict),) = m.update(blind, ORIGIN, None, None, [sofa]).others
    assert verdict.reason == "no_depth"


def test_union_bounds():
    a, b = _mapped(), Mapper(CFG)
    assert union_bounds([]) is None and union_bounds([b]) is None
    assert union_bounds([a, b]) == a.bounds == union_bounds([b, a])


# --- a peer's delta --------------------------------------------------------------------------


def _delta(evidence=False):
    m = _mapped(detect=True)
    karr, layers = m.export_tiles(m.changed_tiles(0, evidence), evidence)
    return m, karr.copy(), {k: v.copy() for k, v in layers.items()}


@pytest.mark.parametrize(
    ("mangle", "message"),
    [
        (
            lambda lay: lay.pop("mu"),
            r"^tiles from robot1: layers \['evidence', 'explored', 'logodds', 'var', 'visited'\] are not "
            r"\['explored', 'logodds', 'mu', 'var', 'visited'\] \(and optionally evidence\)$",
        ),
        (
            lambda lay: lay["var"].__setitem__((0, 0, 0), -1.0),
            r"^tiles from robot1: layer 'var' holds a variance",
        ),
        (
            lambda lay: lay["evidence"].__setitem__((0, 0, 0), 1.5),
            r"^tiles from robot1: layer 'evidence' holds",
        ),
        (
            lambda lay: lay["evidence"].__setitem__((0, 0, 0), -0.1),
            r"'evidence' holds values outside \[0, 1\]$",
        ),
        (
            lambda lay: lay["var"].__setitem__((0, 0, 0), np.inf),
            r"^tiles from robot1: layer 'var' holds NaN or infinite values$",
        ),
    ],
)
def test_a_bad_delta_is_named_and_applies_nothing(mangle, message):
    _, karr, layers = _delta(evidence=True)
    mangle(layers)
    peer = PeerMap(CFG, "robot1")
    with pytest.raises(ValueError, match=message):
        peer.apply_tiles(karr, layers)
    assert all(not s.tiles for s in peer.stores.values()) and peer.bounds is None


def test_a_delta_with_evidence_gives_the_peers_candidates():
    m, karr, layers = _delta(evidence=True)
    layers["evidence"][layers["evidence"] > 0] = 1.0  # the ends of [0, 1] are valid
    peer = PeerMap(CFG)
    peer.apply_tiles(karr, layers)
    assert np.array_equal(np.stack(peer.candidate_cells()), np.stack(m.candidate_cells()))
    assert peer.bounds == m.bounds and peer.peer == "peer"
    assert peer.version == 3  # the three stores share one clock: a tick per store imported
    _, karr2, layers2 = _delta(evidence=False)
    quiet = PeerMap(CFG)
    quiet.apply_tiles(karr2, layers2)
    assert not quiet.stores["goals"].tiles and quiet.candidate_cells()[0].size == 0 and quiet.version == 2
    assert quiet.window(m.bounds).mu.tolist() == m.window(m.bounds).mu.tolist()


def test_an_update_marks_where_the_robot_stands_and_the_window_shows_it():
    m = Mapper(CFG)
    assert m.last_frame is None  # nothing seen yet
    pose = Pose2D(1.03, -0.52, 0.4)
    m.update(shoot(CFG, [wall_ahead(4.02)], pose)[0], pose)
    w = m.window((-40, 40, -40, 40))
    r, c = w.grid.world_to_cell(pose.x, pose.y)
    assert w.visited[int(r), int(c)]  # the footprint disk (robot radius 0.32 m)
    r2, c2 = w.grid.world_to_cell(pose.x - 1.0, pose.y)
    assert not w.visited[int(r2), int(c2)]
    assert int(w.visited.sum()) == pytest.approx(np.pi * (0.32 / 0.05) ** 2, rel=0.2)


def test_explicit_intrinsics_reach_the_projector():
    from edge.geometry.intrinsics import Intrinsics

    cam = CFG.camera
    intr = Intrinsics(cam.width, cam.height, 250.0, 250.0, cam.width / 2 - 20.0, cam.height / 2)
    m = Mapper(CFG, intr)
    assert m.projector.intr == intr.downsampled(cam.depth_downsample)
    assert Mapper(CFG).projector.intr != m.projector.intr
