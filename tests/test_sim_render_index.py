"""Large floors at the speed of flats (issue 26, section 3): the spatial shortcuts answer exactly
what brute force answers. The ray caster's view culling (bounding circles against the view wedge)
and its in-place writes of column runs give bit-identical depth, instance ids and colour to the
plain caster (``Renderer(cull=False)``, the pre-index code path); the motion check's box index the same
navigability; the vectorised line of sight the wall-by-wall loop's answer. On a bundled flat and
on a 3 x 3 tiling of a generated one (about 30 x 25 m, 400+ prisms), where culling must drop most
prisms (or it would be no index at all)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from edge.config import load_profile
from edge.geometry.transforms import CameraMount, Pose2D, camera_world_pose
from edge.mapping.frame import intrinsics_from_config
from sim_harness import backend as bmod
from sim_harness.generator import generate_scene
from sim_harness.paths import BUNDLED_SCENES
from sim_harness.renderer import Renderer
from sim_harness.scene import Scene, load_scene, scene_from_dict
from sim_harness.tiling import tile_doc

CFG = load_profile("sim_goat")
INTR = intrinsics_from_config(CFG)
MOUNT = CameraMount.from_config(CFG.camera)
RADIUS, HEIGHT = CFG.nav.robot_radius_m, 1.41


@pytest.fixture(scope="module", params=["flat", "large"])
def scene(request) -> Scene:
    if request.param == "flat":
        return load_scene(BUNDLED_SCENES / "apt_0003.scene.json.gz")
    return scene_from_dict(tile_doc(generate_scene(5), 3, 3))


def _poses(scene: Scene, n: int, seed: int) -> list[Pose2D]:
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = scene.bounds
    out = []
    while len(out) < n:
        x, y = rng.uniform(x0, x1), rng.uniform(y0, y1)
        if scene.navigable(np.array([x]), np.array([y]), RADIUS, HEIGHT)[0]:
            out.append(Pose2D(x, y, rng.uniform(-math.pi, math.pi)))
    return out


def test_view_culling_changes_no_pixel_and_drops_most_prisms_of_a_large_floor(scene):
    fast = Renderer(scene, max_range=CFG.camera.max_depth_m + 5.0)
    brute = Renderer(scene, max_range=CFG.camera.max_depth_m + 5.0, cull=False)
    kept = []
    for k, pose in enumerate(_poses(scene, 24, seed=1)):
        stride, rgb = (1, True) if k % 4 == 0 else (4, False)
        a, b = fast.render(INTR, MOUNT, pose, stride, rgb), brute.render(INTR, MOUNT, pose, stride, rgb)
        assert np.array_equal(a.depth, b.depth) and np.array_equal(a.instance, b.instance)
        assert (a.rgb is None and b.rgb is None) or np.array_equal(a.rgb, b.rgb)
        assert (a.depth > 0).mean() > 0.3  # a real view, not an empty one
        xo = (np.arange(INTR.width) - INTR.cx) / INTR.fx
        cx, cy, yaw = camera_world_pose(pose, MOUNT)
        kept.append(
            fast._arrays.in_view(cx, cy, yaw, (-math.atan(xo[-1]), -math.atan(xo[0])), fast.max_range).size
        )
    share = np.mean(kept) / len(scene.prisms)
    if len(scene.prisms) > 300:
        assert share < 0.3, share
    assert min(kept) >= 1


def test_the_motion_checks_box_index_answers_what_every_footprint_answers(scene):
    rng = np.random.default_rng(2)
    x0, y0, x1, y1 = scene.bounds
    # Points near footprints' edges matter most: jitter around prism corners, and uniform ones.
    corners = np.array(
        [(p.cx + sx * p.hx, p.cy + sy * p.hy) for p in scene.prisms for sx in (-1, 1) for sy in (-1, 1)]
    )
    pts = np.concatenate(
        [
            corners[rng.integers(len(corners), size=600)] + rng.normal(0, 0.2, (600, 2)),
            np.c_[rng.uniform(x0, x1, 600), rng.uniform(y0, y1, 600)],
        ]
    )
    got = []
    for k in range(0, len(pts), 2):
        xs, ys = pts[k : k + 2, 0], pts[k : k + 2, 1]
        fast = scene.navigable(xs, ys, RADIUS, HEIGHT)
        brute = scene.on_floor(xs, ys) & (scene.clearance(xs, ys, HEIGHT) >= RADIUS)
        assert np.array_equal(fast, brute), (xs, ys)
        got += fast.tolist()
    assert 0.2 < np.mean(got) < 0.9  # both answers, many times
    assert scene.navigable(pts[:, 0], pts[:, 1], RADIUS, HEIGHT).tolist() == got  # all at once
    for c in corners[rng.integers(len(corners), size=20)]:  # neighbourhoods (an object's view points)
        g = np.meshgrid(np.arange(c[0] - 1, c[0] + 1, 0.1), np.arange(c[1] - 1, c[1] + 1, 0.1))
        gx, gy = g[0].ravel(), g[1].ravel()
        brute = scene.on_floor(gx, gy) & (scene.clearance(gx, gy, HEIGHT) >= RADIUS)
        assert np.array_equal(scene.navigable(gx, gy, RADIUS, HEIGHT), brute)


def _loop_line_of_sight(scene: Scene, x0, y0, x1, y1) -> bool:
    n = max(2, int(math.hypot(x1 - x0, y1 - y0) / 0.05))
    t = np.linspace(0.0, 1.0, n)
    xs, ys = x0 + t * (x1 - x0), y0 + t * (y1 - y0)
    for w in scene.walls:
        c, s = math.cos(w.yaw), math.sin(w.yaw)
        lx, ly = c * (xs - w.cx) + s * (ys - w.cy), -s * (xs - w.cx) + c * (ys - w.cy)
        if np.any((np.abs(lx) <= w.hx) & (np.abs(ly) <= w.hy)):
            return False
    return True


def test_the_vectorised_line_of_sight_is_the_wall_by_wall_loop(scene):
    rng = np.random.default_rng(3)
    x0, y0, x1, y1 = scene.bounds
    answers = []
    for _ in range(300):
        a = rng.uniform((x0, y0), (x1, y1))
        b = a + rng.normal(0, 2.0, 2)
        fast = bmod._line_of_sight(scene, *a, *b)
        assert fast == _loop_line_of_sight(scene, *a, *b)
        answers.append(fast)
    assert 0.1 < np.mean(answers) < 0.9
