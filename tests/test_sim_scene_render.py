"""Scene bundles, the ray-cast renderer against analytic geometry, motion and frames."""

from __future__ import annotations

import gzip
import json
import math

import numpy as np
import pytest

from edge.decision.actions import Action
from edge.geometry.intrinsics import Intrinsics
from edge.geometry.transforms import CameraMount, Pose2D
from sim_harness.frames import hab_pose, hab_to_map_xy, map_to_hab_xz, quat_to_yaw, yaw_to_quat
from sim_harness.renderer import Renderer
from sim_harness.scene import SceneError, find_scene, id_color, load_scene, scene_from_dict

GOAT = Intrinsics.from_hfov(360, 640, 42.0)


def box_room(objects=(), ceiling=2.6, extra=None):
    """Habitat x in [-3, 3], z in [-4, 4]: map x in [-4, 4], y in [-3, 3]."""
    doc = {
        "format": "anygoal-scene/1",
        "name": "box",
        "floor_y": 0.0,
        "ceiling_y": ceiling,
        "rooms": [{"name": "living room", "polygon": [[-3, -4], [3, -4], [3, 4], [-3, 4]]}],
        "walls": [
            {"a": [-3, -4], "b": [3, -4], "thickness": 0.1, "height": 2.6},
            {"a": [-3, 4], "b": [3, 4], "thickness": 0.1, "height": 2.6},
            {"a": [-3, -4], "b": [-3, 4], "thickness": 0.1, "height": 2.6},
            {"a": [3, -4], "b": [3, 4], "thickness": 0.1, "height": 2.6},
        ],
        "objects": list(objects),
    }
    doc.update(extra or {})
    return doc


def test_frames_round_trip_and_yaw():
    assert hab_to_map_xy(1.0, -2.0) == (2.0, -1.0)
    assert map_to_hab_xz(*hab_to_map_xy(0.3, 0.7)) == (0.3, 0.7)
    for yaw in (0.0, 0.5, -2.0, math.pi / 2):
        assert quat_to_yaw(yaw_to_quat(yaw)) == pytest.approx(yaw)
    # Identity rotation: Habitat's agent faces -z, which is map +x.
    p = hab_pose([0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])
    assert p.yaw == pytest.approx(0.0)


def test_wall_depth_is_metric():
    r = Renderer(scene_from_dict(box_room()))
    f = r.render(GOAT, CameraMount(1.31), Pose2D(0.0, 0.0, 0.0))
    # Map +x wall at x = 4 (hab z = -4), 0.1 thick: inner face at 3.95; level optical axis.
    assert f.depth[319:321, 179:181] == pytest.approx(np.full((2, 2), 3.95))
    # Optical z is constant across a fronto-parallel wall.
    assert f.depth[320, 100] == pytest.approx(3.95)


def test_floor_and_ceiling_depth_are_metric():
    r = Renderer(scene_from_dict(box_room()))
    f = r.render(GOAT, CameraMount(1.31), Pose2D(0.0, 0.0, 0.0))
    v = 600  # a floor pixel: z = h fy / (v - cy)
    assert f.depth[v, 180] == pytest.approx(1.31 * GOAT.fy / (v - GOAT.cy), rel=1e-6)
    v = 10  # a ceiling pixel: z = (2.6 - h) fy / (cy - v)
    assert f.depth[v, 180] == pytest.approx((2.6 - 1.31) * GOAT.fy / (GOAT.cy - v), rel=1e-6)
    assert f.instance[v, 180] == 0 and f.instance[600, 180] == 0


def test_object_box_depth_and_instance():
    # A 1 m cube centred 2 m ahead (hab z = -2): front face at map x = 1.5.
    obj = {
        "id": 5,
        "category": "box",
        "center": [0, 0.5, -2],
        "size": [1, 1, 1],
        "yaw": 0.0,
        "color": [200, 10, 10],
    }
    r = Renderer(scene_from_dict(box_room([obj])))
    f = r.render(GOAT, CameraMount(1.31), Pose2D(0.0, 0.0, 0.0))
    rows = np.nonzero(f.instance[:, 180] == 5)[0]
    # The camera (1.31 m) looks down on the 1 m top face: its far edge at z = 2.5 bounds the box
    # from above at row cy + fy (1.31 - 1) / 2.5; its front edge (z = 1.5) splits top from front.
    assert rows.min() == pytest.approx(GOAT.cy + GOAT.fy * 0.31 / 2.5, abs=1.0)
    edge = GOAT.cy + GOAT.fy * 0.31 / 1.5
    assert f.depth[int(edge) + 3, 180] == pytest.approx(1.5, abs=1e-6)
    assert f.depth[int(edge) - 3, 180] > 1.5
    front = f.depth[rows.max() - 5, 180]
    assert front == pytest.approx(1.5, abs=1e-6)
    top = f.depth[rows.min() + 2, 180]
    assert 1.5 <= top <= 2.5  # seen over the front edge: the top face
    assert tuple(f.rgb[rows.max() - 5, 180]) != (0, 0, 0)


def test_rotated_object_face_distance():
    # A 1 m cube at 2 m, yawed 45 degrees: the nearest point is its corner at 2 - sqrt(0.5).
    obj = {"id": 6, "category": "box", "center": [0, 0.5, -2], "size": [1, 1, 1], "yaw": math.pi / 4}
    r = Renderer(scene_from_dict(box_room([obj])))
    f = r.render(GOAT, CameraMount(1.31), Pose2D(0.0, 0.0, 0.0))
    col = f.depth[500, 178:182]
    assert col.min() == pytest.approx(2.0 - math.sqrt(0.5), abs=0.01)


def test_pitched_camera_general_path_hits_the_floor_analytically():
    r = Renderer(scene_from_dict(box_room()))
    mount = CameraMount(1.31, pitch_deg=30.0)
    f = r.render(GOAT, mount, Pose2D(0.0, 0.0, 0.0))
    # The optical axis meets the floor after 1.31 / sin(30 deg) metres along itself.
    assert f.depth[int(GOAT.cy), int(GOAT.cx)] == pytest.approx(1.31 / math.sin(math.radians(30)), rel=2e-3)


def test_general_path_equals_level_path():
    obj = {"id": 5, "category": "box", "center": [0.5, 0.4, -2], "size": [0.8, 0.8, 0.6], "yaw": 0.3}
    r = Renderer(scene_from_dict(box_room([obj])))
    intr = Intrinsics.from_hfov(64, 96, 42.0)
    pose = Pose2D(0.3, -0.2, 0.4)
    a_depth, a_code, _ = r._render_level(intr, CameraMount(1.31), pose, 1)
    b_depth, b_code, _ = r._render_general(intr, CameraMount(1.31), pose, 1)
    np.testing.assert_allclose(a_depth, b_depth, atol=1e-9)
    ids = r._luts()[1]
    assert np.array_equal(ids[a_code], ids[b_code])


def test_no_floor_outside_the_rooms():
    doc = box_room()
    doc["walls"] = doc["walls"][:1]  # open the room: rays leave the floor polygon
    r = Renderer(scene_from_dict(doc), max_range=30.0)
    f = r.render(GOAT, CameraMount(1.31), Pose2D(0.0, 0.0, math.pi))  # facing map -x, no wall there
    far_floor_row = int(GOAT.cy + GOAT.fy * 1.31 / 6.0)  # floor 6 m away, beyond the 4 m room edge
    assert f.depth[far_floor_row, 180] == 0.0


def _scene_file(tmp_path, doc, gz=True):
    path = tmp_path / ("s.scene.json.gz" if gz else "s.scene.json")
    raw = json.dumps(doc).encode()
    path.write_bytes(gzip.compress(raw) if gz else raw)
    return path


def test_bundle_loads_gz_and_plain_and_ignores_unknown_keys(tmp_path):
    doc = box_room(extra={"lighting": "warm"})
    doc["objects"] = [{"id": 3, "category": "plant", "center": [1, 0.5, 1], "size": [0.4, 1, 0.4], "mood": 1}]
    for gz in (True, False):
        sc = load_scene(_scene_file(tmp_path, doc, gz))
        assert sc.by_id[3].category == "plant" and len(sc.walls) == 4
    assert sc.by_id[3].prism.color == id_color(3)  # no colour given: deterministic from the id


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda d: d.pop("rooms"), "rooms: missing required key"),
        (lambda d: d.__setitem__("format", "other/2"), "format: expected 'anygoal-scene/1'"),
        (lambda d: d["walls"][1].pop("thickness"), r"walls\[1\]\.thickness: missing required key"),
        (
            lambda d: d["objects"].append({"id": 0, "category": "x", "center": [0, 0, 0], "size": [1, 1, 1]}),
            r"objects\[0\]\.id: expected an integer > 0",
        ),
        (
            lambda d: d["objects"].extend(
                [{"id": 2, "category": "x", "center": [0, 0, 0], "size": [1, 1, 1]}] * 2
            ),
            r"objects\[1\]\.id: duplicate instance id 2",
        ),
        (
            lambda d: d["objects"].append({"id": 2, "category": "x", "center": [0, 0], "size": [1, 1, 1]}),
            r"objects\[0\]\.center: expected a list of 3 numbers",
        ),
        (
            lambda d: d["rooms"][0].__setitem__("polygon", [[0, 0], [1, 1]]),
            r"rooms\[0\]\.polygon: expected a list of at least 3",
        ),
        (
            lambda d: d["walls"][0].__setitem__("color", [0, 0, 300]),
            r"walls\[0\]\.color: colour components must be 0-255",
        ),
    ],
)
def test_bad_bundle_names_file_and_key(tmp_path, mutate, message):
    doc = box_room()
    mutate(doc)
    path = _scene_file(tmp_path, doc)
    with pytest.raises(SceneError, match=message) as exc:
        load_scene(path)
    assert str(path) in str(exc.value)


def test_broken_json_and_missing_file(tmp_path):
    bad = tmp_path / "b.scene.json"
    bad.write_text('{"format": ')
    with pytest.raises(SceneError, match="invalid JSON at line 1"):
        load_scene(bad)
    with pytest.raises(SceneError, match="file not found"):
        load_scene(tmp_path / "none.scene.json")
    with pytest.raises(SceneError, match=r"no scene bundle for scene_id 'hm3d/val/abc\.basis\.glb'"):
        find_scene(tmp_path, "hm3d/val/abc.basis.glb")
    _scene_file(tmp_path, box_room())
    assert find_scene(tmp_path, "s.scene.json.gz").name == "s.scene.json.gz"
    assert find_scene(tmp_path, "some/prefix/s.glb").name == "s.scene.json.gz"


def test_motion_is_blocked_without_sliding_and_objects_above_do_not_block():
    from edge.config.loader import load_profile
    from sim_harness.backend import BuiltinBackend
    from sim_harness.episodes import Episode

    cfg = load_profile("sim_goat")
    low = {"id": 4, "category": "table", "center": [0, 0.4, -1.0], "size": [2, 0.8, 0.4], "yaw": 0.0}
    high = {"id": 8, "category": "lamp", "center": [0, 2.0, 1.0], "size": [2, 0.2, 0.4], "yaw": 0.0}
    be = BuiltinBackend(cfg, ".")
    be._scenes["x"] = scene_from_dict(box_room([low, high]))
    ep = Episode("0", "x", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), ())
    be.load(ep, 1)
    # The table's near edge is at map x = 0.8; radius 0.17: the agent stops short of it.
    poses = [be.act(0, Action.FORWARD) for _ in range(4)]
    assert poses[1].x == pytest.approx(0.5) and poses[2] == poses[1] and poses[3] == poses[1]
    turned = be.act(0, Action.TURN_LEFT)
    assert turned.yaw == pytest.approx(math.radians(30))
    # Facing map -x, the lamp hangs at 1.9-2.1 m over the path (agent is 1.41 m): no block.
    be._poses[0] = Pose2D(0.0, 0.0, math.pi)
    for _ in range(4):
        be.act(0, Action.FORWARD)
    assert be.pose(0).x == pytest.approx(-1.0)


def _cluttered_room():
    """A partition wall with objects on both sides, one hanging above the camera, one taller than
    the walls (the occlusion shortcut must leave it alone) and a box standing on a table."""
    doc = box_room(
        [
            {"id": 11, "category": "table", "center": [0.0, 0.4, -2.5], "size": [1.0, 0.8, 0.6]},
            {"id": 12, "category": "vase", "center": [0.1, 0.95, -2.5], "size": [0.2, 0.3, 0.2]},
            {"id": 13, "category": "lamp", "center": [-1.5, 2.2, 2.5], "size": [0.4, 0.2, 0.4]},
            {"id": 14, "category": "pillar", "center": [1.5, 1.6, 2.8], "size": [0.3, 3.2, 0.3], "yaw": 0.4},
            {"id": 15, "category": "chair", "center": [-1.0, 0.45, 1.0], "size": [0.5, 0.9, 0.5]},
        ]
    )
    doc["walls"].append({"a": [-3, 2], "b": [1.0, 2], "thickness": 0.1, "height": 2.6})
    return scene_from_dict(doc)


def test_occlusion_shortcut_and_row_windows_change_no_pixel(monkeypatch):
    from sim_harness import renderer as rmod

    r = Renderer(_cluttered_room())
    intr = Intrinsics.from_hfov(90, 160, 42.0)
    rng = np.random.default_rng(0)
    poses = [
        Pose2D(rng.uniform(-3.5, 3.5), rng.uniform(-2.5, 2.5), rng.uniform(-math.pi, math.pi))
        for _ in range(40)
    ]
    fast = [r._render_level(intr, CameraMount(1.31), p, 1) for p in poses]
    assert sum(r._arrays.occluded(*_slabs(r, intr, p)).sum() for p in poses) > 0  # it does cull
    monkeypatch.setattr(rmod._Prisms, "occluded", lambda self, t, *a: np.zeros(t.shape, dtype=bool))
    monkeypatch.setattr(rmod, "_row_window", lambda yo, *a: (0, yo.size))
    for p, (d, c, far) in zip(poses, fast, strict=True):
        d0, c0, far0 = r._render_level(intr, CameraMount(1.31), p, 1)
        assert np.array_equal(d, d0) and np.array_equal(c, c0) and np.array_equal(far, far0)


def _slabs(r, intr, pose):
    from edge.geometry.transforms import camera_world_pose

    cam_x, cam_y, yaw = camera_world_pose(pose, CameraMount(1.31))
    xo = (np.arange(intr.width) - intr.cx) / intr.fx
    dx, dy = math.cos(yaw) + math.sin(yaw) * xo, math.sin(yaw) - math.cos(yaw) * xo
    t_in, t_out, _ = r._arrays.slabs(cam_x, cam_y, dx, dy)
    return t_in, (t_out >= np.maximum(t_in, 0.0)) & (t_in < 10.0), 1.31


@pytest.mark.parametrize("pitch", [0.0, -15.0])
def test_strided_frames_are_the_full_render_sampled(pitch):
    r = Renderer(_cluttered_room())
    mount = CameraMount(1.31, pitch_deg=pitch)
    pose = Pose2D(-0.5, -1.0, 1.2)
    full = r.render(GOAT, mount, pose)
    assert full.stride == 1 and full.rgb.shape == (640, 360, 3)
    for s in (2, 4):
        f = r.render(GOAT, mount, pose, stride=s, rgb=False)
        assert (
            f.rgb is None and f.stride == s and f.depth.shape == (640, 360) and f.instance.shape == (640, 360)
        )
        assert np.array_equal(f.depth[::s, ::s], full.depth[::s, ::s])
        assert np.array_equal(f.instance[::s, ::s], full.instance[::s, ::s])
        # Held: every pixel of a block repeats its top-left ray.
        assert np.array_equal(f.depth[1::s, 1::s], f.depth[::s, ::s][: f.depth[1::s].shape[0]])
        with_rgb = r.render(GOAT, mount, pose, stride=s, rgb=True)
        assert np.array_equal(with_rgb.rgb, full.rgb) and np.array_equal(with_rgb.depth, f.depth)
    with pytest.raises(ValueError, match="stride must be >= 1"):
        r.render(GOAT, mount, pose, stride=0)


def test_backend_renders_at_the_depth_stride_and_colour_only_for_the_judge():
    from edge.config.loader import load_profile
    from sim_harness.backend import BuiltinBackend

    cfg = load_profile("sim_goat")
    be = BuiltinBackend(cfg, ".")
    assert (be.stride, be.rgb) == (cfg.camera.depth_downsample, False)
    import dataclasses

    on = dataclasses.replace(cfg, vlm=dataclasses.replace(cfg.vlm, enabled=True))
    assert BuiltinBackend(on, ".").rgb is True
    with pytest.raises(ValueError, match=r"render stride 3 must divide camera.depth_downsample \(4\)"):
        BuiltinBackend(cfg, ".", stride=3)
