"""Dense view points (sim_harness/view_points.py): hand-worked counts on a synthetic room, the
construction's guarantees (navigable, within 1 m, in sight, >= 0.25 m apart, no gaps), and the
generator's episode files and the backend's recomputation agreeing on them."""

from __future__ import annotations

import dataclasses
import gzip
import itertools
import json
import math

import cv2
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from sim_helpers import box, room_scene

from edge.config.loader import load_profile
from sim_harness.backend import BuiltinBackend, footprint_distance, view_points_for
from sim_harness.episodes import parse_file
from sim_harness.frames import hab_to_map_xy
from sim_harness.generator import generate_episodes, generate_scene
from sim_harness.runner import GOAT_CODE_SUCCESS_M
from sim_harness.scene import scene_from_dict
from sim_harness.view_points import dense_view_points, segments_cross, visible_from

R, H = 0.17, 1.41  # the sim_goat body


def _open_room(*extra: dict):
    """A 6 x 6 m room (map -3..3, so the nav grid's 0.25 m lattice passes through 0) with a
    1 x 1 m, 0.8 m tall box at its centre."""
    return scene_from_dict(room_scene([("office", (-3, -3, 3, 3))], [box(1, "box", 0, 0, 1, 1, 0.8), *extra]))


def _fd(scene, oid, xs, ys):
    p = scene.by_id[oid].prism
    return footprint_distance(np.asarray(xs), np.asarray(ys), p.cx, p.cy, p.hx, p.hy, p.yaw)


def test_a_1m_box_in_open_floor_has_112_view_points():
    """Hand-worked: the 0.25 m lattice points with 0.17 m (the radius) < d <= 1 m from the box.
    Side bands (|x| <= 0.5, 5 columns; |y| in {0.75, 1, 1.25, 1.5}, 4 rows a side): 5 x 8 = 40,
    twice (the x and y bands): 80. Corners, offsets (dx, dy) in {0.25, 0.5, 0.75, 1}^2 with
    hypot <= 1: (.25, .25) (.25, .5) (.25, .75) (.5, .25) (.5, .5) (.5, .75) (.75, .25) (.75, .5)
    = 8, four corners: 32. Every off-lattice candidate is < 0.25 m from one, so none is added."""
    sc = _open_room()
    vps = dense_view_points(sc, 1, R, H)
    assert len(vps) == 112
    xs, ys = np.array(vps).T
    assert np.allclose(xs * 4, np.round(xs * 4)) and np.allclose(ys * 4, np.round(ys * 4))
    assert sorted({round(float(x), 4) for x in xs}) == [k / 4 for k in range(-6, 7)]


def test_a_tall_blocker_hides_the_far_side_and_a_low_one_does_not():
    """A 0.2 x 3 m panel at x 1.0-1.2 beside the box. Navigation loses x 1.0 and 1.25 (within
    0.17 m of it) either way: of the right band's 4 x 5 points only x = 0.75 stays navigable
    besides x = 1.5; of each right corner's 8 only the 3 with dx = 0.25. 2 m tall: the x = 1.5
    column (5) is hidden too, 112 - 15 - 10 = 87. 0.5 m tall (lower than the 0.8 m box): it
    does not hide, the column is back (+5), and the corner arcs beyond the panel (x 1.37-1.5,
    0.5 < |y| < 0.94) are over 0.25 m from every lattice point, so the fill adds the first
    uncovered cell of each in row order, (1.4, -0.9) and (1.4, 0.75): 94."""
    tall = dense_view_points(_open_room(box(2, "wardrobe", 1.1, 0, 0.2, 3.0, 2.0)), 1, R, H)
    low = dense_view_points(_open_room(box(2, "bench", 1.1, 0, 0.2, 3.0, 0.5)), 1, R, H)
    assert (len(tall), len(low)) == (87, 94)
    assert max(x for x, _ in tall) == pytest.approx(0.75) and max(x for x, _ in low) == pytest.approx(1.5)
    assert np.allclose(low[-2:], [(1.4, -0.9), (1.4, 0.75)])


def test_a_wall_hides_what_is_behind_it():
    """A wall across the room at y = 1.0 (a doorway-free partition): the band beyond it goes."""
    doc = room_scene(
        [("office", (-3, -3, 3, 3))], [box(1, "box", 0, 0, 1, 1, 0.8)], walls=[((-3, 1.0), (3, 1.0))]
    )
    vps = dense_view_points(scene_from_dict(doc), 1, R, H)
    assert vps and max(y for _, y in vps) < 1.0 - R
    assert min(y for _, y in vps) == pytest.approx(-1.5)


def test_segments_cross_matches_hand_cases():
    p = _open_room().by_id[1].prism  # the unit box at the origin
    ax, ay = np.array([-2.0, -2.0, -2.0, 0.5, 0.6, -1.0]), np.array([0.0, 0.6, 0.5, 2.0, 2.0, -1.0])
    bx, by = np.array([2.0, 2.0, 2.0, 0.5, 0.6, -0.4]), np.array([0.0, 0.6, 0.5, -2.0, -2.0, -0.4])
    # through, passing above, grazing the top edge, grazing the side, beside, ending just inside
    assert segments_cross(ax, ay, bx, by, p).tolist() == [True, False, True, True, False, True]


@settings(max_examples=25, deadline=None)
@given(
    cx=st.floats(-0.8, 0.8),
    cy=st.floats(-0.8, 0.8),
    sx=st.floats(0.3, 2.0),
    sy=st.floats(0.3, 1.5),
    bx=st.floats(-2.0, 2.0),
    by=st.floats(-2.0, 2.0),
    bh=st.floats(0.3, 2.0),
)
# a subnormal offset makes a sight line's step overflow the Liang-Barsky divide (CI, stop 22)
@example(cx=1.1125369292536007e-308, cy=0.0, sx=1.0, sy=1.0, bx=0.0, by=0.0, bh=1.0)
# a blocker whose edge lies exactly R from a lattice point (CI-style seed 130)
@example(cx=0.0, cy=0.0, sx=1.0, sy=1.0, bx=0.0, by=1.97, bh=1.0)
def test_view_points_keep_their_guarantees(cx, cy, sx, sy, bx, by, bh):
    """Any box and a blocker of any height: every view point navigable, within 1 m, in sight;
    pairwise >= 0.25 m; and every candidate (navigable, within 1 m, in sight) < 0.25 m from one."""
    objs = [box(1, "box", cx, cy, sx, sy, 0.8)]
    if max(abs(bx - cx) - sx / 2 - 0.3, abs(by - cy) - sy / 2 - 0.3) > 0:  # never overlapping the box
        objs.append(box(2, "cabinet", bx, by, 0.4, 0.6, bh))
    sc = scene_from_dict(room_scene([("office", (-3, -3, 3, 3))], objs))
    vps = np.array(dense_view_points(sc, 1, R, H))
    assert len(vps) >= 8
    xs, ys = vps.T
    # navigable as the nav grid says, up to the last bit: a clearance of exactly R rounds either way
    assert sc.navigable(xs, ys, R - 1e-9, H).all()
    assert (_fd(sc, 1, xs, ys) <= 1.0 + 1e-9).all() and visible_from(sc, 1, xs, ys).all()
    gaps = np.hypot(*(vps[:, None, :] - vps[None, :, :]).transpose(2, 0, 1))
    assert gaps[~np.eye(len(vps), dtype=bool)].min() >= 0.25 - 1e-9
    nav, x0, y0, res = sc.nav_grid(R, H)
    rr, cc = np.nonzero(nav)
    gx, gy = x0 + cc * res, y0 + rr * res
    near = _fd(sc, 1, gx, gy) <= 1.0 + 1e-9
    gx, gy = gx[near], gy[near]
    seen = visible_from(sc, 1, gx, gy)
    gx, gy = gx[seen], gy[seen]
    to_vp = np.hypot(gx[:, None] - xs[None, :], gy[:, None] - ys[None, :]).min(axis=1)
    assert to_vp.max() < 0.25


def test_goat_code_success_covers_where_the_object_is_in_view():
    """Dense view points make ``goat_code`` mean "stopped with the object in view": in the open
    room every in-view cell (2576) is a success, the farthest 0.214 m (half a lattice diagonal,
    0.177 m, plus the field's half cell, 0.025 m, plus its discretisation). The bundled set's
    sparse construction (13 of its 640 grid points here) covers under half of them."""
    sc = _open_room()
    nav, x0, y0, res = sc.nav_grid(R, H)
    rr, cc = np.nonzero(nav)
    gx, gy = x0 + cc * res, y0 + rr * res
    inview = (_fd(sc, 1, gx, gy) <= 1.0) & visible_from(sc, 1, gx, gy)
    assert inview.sum() == 2576

    def geodesics(points):
        field = sc.geodesic_field(points, R, H)
        return np.array([sc.sample_field(field, x, y) for x, y in zip(gx[inview], gy[inview], strict=True)])

    assert geodesics(dense_view_points(sc, 1, R, H)).max() == pytest.approx(0.214, abs=0.005)
    old = view_points_for(sc, 1, R, H)
    assert len(old[:: len(old) // 12]) == 13
    assert (geodesics(old[:: len(old) // 12]) < GOAT_CODE_SUCCESS_M).mean() < 0.5


@pytest.fixture(scope="module")
def generated():
    doc = generate_scene(5100, style="grid")
    return doc, generate_episodes(doc, 5100, 1)


def test_generated_view_points_are_dense_and_valid(generated):
    doc, content = generated
    sc = scene_from_dict(doc)
    nav, x0, y0, res = sc.nav_grid(R, H)
    _, labels = cv2.connectedComponents(nav.astype(np.uint8), connectivity=8)
    main = 1 + int(np.argmax(np.bincount(labels.ravel())[1:]))
    counts = []
    for insts in content["goals"].values():
        for g in insts:
            pts = np.array(
                [
                    hab_to_map_xy(v["agent_state"]["position"][0], v["agent_state"]["position"][2])
                    for v in g["view_points"]
                ]
            )
            xs, ys = pts.T
            counts.append(len(pts))
            r, c = np.round((ys - y0) / res).astype(int), np.round((xs - x0) / res).astype(int)
            assert (labels[r, c] == main).all()  # navigable and on the start's component
            assert (_fd(sc, g["object_id"], xs, ys) <= 1.0 + 1e-4).all()
            assert visible_from(sc, g["object_id"], xs, ys).all()
            for (ax, ay), (bx, by) in itertools.combinations(pts, 2):
                assert math.hypot(ax - bx, ay - by) >= 0.25 - 2e-4
    assert len(counts) == len(doc["objects"]) and min(counts) >= 8 and np.median(counts) >= 20


def test_backend_recomputes_the_same_view_points(generated, tmp_path):
    """An episode without view points gets exactly the generator's (a goal fully on the main
    component): the two geodesic fields are equal."""
    doc, content = generated
    (tmp_path / f"{doc['name']}.scene.json.gz").write_bytes(gzip.compress(json.dumps(doc).encode()))
    ep = parse_file(content, "generated")[0]
    be = BuiltinBackend(load_profile("sim_goat"), str(tmp_path))
    be.load(ep, 1)
    for sub in ep.subtasks[:3]:
        inst = sub.instances[0]
        a = be.view_point_field((inst,))[0]
        b = be.view_point_field((dataclasses.replace(inst, view_points=()),))[0]
        assert np.array_equal(a, b), inst.object_id
