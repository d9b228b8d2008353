"""Simulator backends: the built-in renderer of scene bundles, and (where installed) Habitat.

A backend owns the world: agent poses, motion with collisions (no sliding), sensor frames, and
the ground truth the metrics need (distances to goal instances, geodesics). The runtime never
sees it; the runner passes frames to the agents as observations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from edge.config.schema import EdgeConfig
from edge.decision.actions import Action
from edge.geometry.intrinsics import Intrinsics
from edge.geometry.transforms import CameraMount, Pose2D, camera_world_pose
from edge.mapping.frame import intrinsics_from_config
from sim_harness import sight
from sim_harness.episodes import Episode, GoalInstance, ImageGoalParams
from sim_harness.frames import hab_pose, hab_to_map_xy
from sim_harness.renderer import Frame, Renderer
from sim_harness.scene import Scene, find_scene, load_scene
from sim_harness.view_points import dense_view_points


@dataclass(frozen=True)
class Embodiment:
    radius_m: float
    height_m: float
    forward_m: float
    turn_rad: float

    @classmethod
    def from_config(cls, cfg: EdgeConfig, height_m: float = 1.41) -> Embodiment:
        return cls(cfg.nav.robot_radius_m, height_m, cfg.nav.forward_m, math.radians(cfg.nav.turn_deg))


class Backend(Protocol):
    def load(self, episode: Episode, n_agents: int) -> list[Pose2D]: ...
    def render(self, agent: int) -> Frame: ...
    def act(
        self, agent: int, action: Action, forward_m: float | None = None, turn_rad: float | None = None
    ) -> Pose2D: ...
    def pose(self, agent: int) -> Pose2D: ...
    def image_goal(self, params: ImageGoalParams) -> np.ndarray: ...
    def distance_to_instance(self, x: float, y: float, inst: GoalInstance) -> float: ...
    def sees_instance(self, agent: int, inst: GoalInstance) -> bool: ...
    def view_point_field(self, instances: tuple[GoalInstance, ...]): ...
    def geodesic(self, field, x: float, y: float) -> float: ...
    def objects_near(self, x: float, y: float, radius_m: float) -> list[tuple[int, str]]: ...


def footprint_distance(
    xs: np.ndarray, ys: np.ndarray, cx: float, cy: float, hx: float, hy: float, yaw: float
) -> np.ndarray:
    """Euclidean distance from points to an oriented rectangle (0 inside): the paper rule's
    "within 1 m of the goal instance", measured to the object's footprint, not its centre."""
    c, s = math.cos(yaw), math.sin(yaw)
    lx, ly = c * (xs - cx) + s * (ys - cy), -s * (xs - cx) + c * (ys - cy)
    return np.hypot(np.maximum(np.abs(lx) - hx, 0.0), np.maximum(np.abs(ly) - hy, 0.0))


class BuiltinBackend:
    """Scene bundles rendered by the exact ray caster; the default everywhere.

    Frames carry what the run consumes: one ray per ``stride`` x ``stride`` block (default the
    runtime's depth stride, ``camera.depth_downsample``) for depth and instance ids, and RGB only
    when ``rgb`` (default: when the VLM judge or the ONNX models are on, the consumers of colour).
    Where only the judge reads colour (no ONNX models, which read every frame), the RGB is lazy:
    cast at its first read, so only decision and confirmation steps pay for it. ``eager_rgb``
    casts it on every step as before (the reference the byte-identity test runs against).
    """

    eager_rgb: bool = False

    def __init__(
        self,
        cfg: EdgeConfig,
        scenes_dir: str,
        embodiment: Embodiment | None = None,
        stride: int | None = None,
        rgb: bool | None = None,
    ):
        self.cfg = cfg
        ds = cfg.camera.depth_downsample
        self.stride = ds if stride is None else stride
        if self.stride < 1 or ds % self.stride:
            raise ValueError(
                f"render stride {self.stride} must divide camera.depth_downsample ({ds}): the runtime "
                "must read rendered rays, not held ones"
            )
        self.rgb = (cfg.vlm.enabled or cfg.perception.backend == "onnx") if rgb is None else rgb
        self.lazy_rgb = cfg.perception.backend != "onnx"
        self.scenes_dir = scenes_dir
        self.body = embodiment or Embodiment.from_config(cfg)
        self.intr: Intrinsics = intrinsics_from_config(cfg)
        self.mount = CameraMount.from_config(cfg.camera)
        self.scene: Scene | None = None
        self.renderer: Renderer | None = None
        self._poses: list[Pose2D] = []
        self._scenes: dict[str, Scene] = {}

    # --- episode ---------------------------------------------------------------------------

    def load(self, episode: Episode, n_agents: int) -> list[Pose2D]:
        if episode.scene_id not in self._scenes:
            self._scenes[episode.scene_id] = load_scene(find_scene(self.scenes_dir, episode.scene_id))
        self.scene = self._scenes[episode.scene_id]
        self.renderer = Renderer(self.scene, max_range=self.cfg.camera.max_depth_m + 5.0)
        start = hab_pose(episode.start_position, episode.start_rotation)
        self._poses = [start] + [self._companion_start(start, i) for i in range(1, n_agents)]
        return list(self._poses)

    def _companion_start(self, start: Pose2D, i: int) -> Pose2D:
        """Peers start beside agent 0 (deterministic): the nearest navigable ring position."""
        for r in (0.5, 0.75, 1.0, 1.5):
            for k in range(12):
                a = start.yaw + math.pi / 2 * (1 if i % 2 else -1) + k * math.pi / 6 * (1 if i % 2 else -1)
                x, y = start.x + r * math.cos(a), start.y + r * math.sin(a)
                if self._free(x, y) and all(math.hypot(x - p.x, y - p.y) > 0.3 for p in self._poses):
                    return Pose2D(x, y, start.yaw)
        return start

    def _free(self, x: float, y: float) -> bool:
        return bool(
            self.scene.navigable(np.array([x]), np.array([y]), self.body.radius_m, self.body.height_m)[0]
        )

    # --- agents ----------------------------------------------------------------------------

    def pose(self, agent: int) -> Pose2D:
        return self._poses[agent]

    def render(self, agent: int) -> Frame:
        lazy = self.lazy_rgb and not self.eager_rgb
        return self.renderer.render(self.intr, self.mount, self._poses[agent], self.stride, self.rgb, lazy)

    def act(
        self, agent: int, action: Action, forward_m: float | None = None, turn_rad: float | None = None
    ) -> Pose2D:
        """Execute one action; ``forward_m`` / ``turn_rad`` override the body's amounts (actuation
        noise). A blocked FORWARD leaves the agent where it was (no sliding)."""
        p = self._poses[agent]
        step = self.body.forward_m if forward_m is None else forward_m
        turn = self.body.turn_rad if turn_rad is None else turn_rad
        if action == Action.FORWARD:
            nxt = p.compose_forward(step)
            mid = p.compose_forward(step / 2)
            if self._free(nxt.x, nxt.y) and self._free(mid.x, mid.y):
                p = nxt  # otherwise blocked: no sliding, the agent stays put
        elif action == Action.TURN_LEFT:
            p = Pose2D(p.x, p.y, p.yaw + turn)
        elif action == Action.TURN_RIGHT:
            p = Pose2D(p.x, p.y, p.yaw - turn)
        self._poses[agent] = p
        return p

    # --- goals and ground truth ------------------------------------------------------------

    def image_goal(self, params: ImageGoalParams) -> np.ndarray:
        """The goal photo, rendered from the episode's camera parameters (position is the camera)."""
        h, w = params.dimensions
        intr = Intrinsics.from_hfov(w, h, params.hfov)
        pose = hab_pose(params.position, params.rotation)
        mount = CameraMount(height_m=params.position[1] - self.scene.floor_y)
        return self.renderer.render(intr, mount, pose).rgb

    def distance_to_instance(self, x: float, y: float, inst: GoalInstance) -> float:
        """Euclidean distance to the object's footprint (its box in the bundle), else its position."""
        return float(self._footprint_distance(np.array([x]), np.array([y]), inst)[0])

    def sees_instance(self, agent: int, inst: GoalInstance) -> bool:
        """Whether some point of the instance's box is in plain sight from agent's camera (any
        heading): the line-of-sight half of the ``paper`` success rule. An instance the scene does
        not know is tested as a point at its position, 0.5 m up."""
        return self.sees_instance_from(self._poses[agent], inst)

    def sees_instance_from(self, pose: Pose2D, inst: GoalInstance) -> bool:
        """``sees_instance`` from a robot pose other than an agent's (the pose a VLM prompt names)."""
        cx, cy, _ = camera_world_pose(pose, self.mount)
        eye = (cx, cy, self.mount.height_m)
        if inst.object_id in self.scene.by_id:
            return sight.visible(self.scene, eye, inst.object_id)
        gx, gy = hab_to_map_xy(inst.position[0], inst.position[2])
        return sight.point_visible(self.scene, eye, (gx, gy, 0.5))

    def view_point_field(self, instances: tuple[GoalInstance, ...]):
        """Geodesic field to the instances' view points, as GOAT-Bench measures distance to goal
        (``distance_to: VIEW_POINTS``) under either success rule. An episode without view points
        gets them recomputed from the scene (the generator's dense construction,
        ``sim_harness.view_points``); an instance the scene does not know falls back to the
        navigable cells within 1 m of its position."""
        targets = []
        for inst in instances:
            if inst.view_points:
                targets += [hab_to_map_xy(vp[0][0], vp[0][2]) for vp in inst.view_points]
            elif inst.object_id in self.scene.by_id:
                targets += dense_view_points(
                    self.scene, inst.object_id, self.body.radius_m, self.body.height_m
                )
            else:
                targets += self._near_position(inst, 1.0)
        return self.scene.geodesic_field(targets, self.body.radius_m, self.body.height_m)

    def _near_position(self, inst: GoalInstance, within_m: float) -> list[tuple[float, float]]:
        nav, x0, y0, res = self.scene.nav_grid(self.body.radius_m, self.body.height_m)
        rows, cols = np.nonzero(nav)
        xs, ys = x0 + cols * res, y0 + rows * res
        near = self._footprint_distance(xs, ys, inst) <= within_m
        return list(zip(xs[near].tolist(), ys[near].tolist(), strict=True))

    def objects_near(self, x: float, y: float, radius_m: float) -> list[tuple[int, str]]:
        """(id, category) of every object whose footprint is within ``radius_m`` of (x, y)."""
        xs, ys = np.array([x]), np.array([y])
        out = []
        for o in self.scene.objects:
            p = o.prism
            if footprint_distance(xs, ys, p.cx, p.cy, p.hx, p.hy, p.yaw)[0] <= radius_m:
                out.append((o.id, o.category))
        return out

    def _footprint_distance(self, xs: np.ndarray, ys: np.ndarray, inst: GoalInstance) -> np.ndarray:
        obj = self.scene.by_id.get(inst.object_id)
        if obj is None:
            gx, gy = hab_to_map_xy(inst.position[0], inst.position[2])
            return np.hypot(xs - gx, ys - gy)
        p = obj.prism
        return footprint_distance(xs, ys, p.cx, p.cy, p.hx, p.hy, p.yaw)

    def geodesic(self, field, x: float, y: float) -> float:
        return self.scene.sample_field(field, x, y)


def view_points_for(
    scene: Scene, obj_id: int, radius: float, agent_height: float, within_m: float = 1.0, res: float = 0.1
) -> list[tuple[float, float]]:
    """Navigable positions within ``within_m`` of an object's footprint with a clear line of sight
    to its centre (no wall in between), on a grid centred on the object: the bundled set's
    (``generate --view-points sparse``) construction, kept so it regenerates byte for byte."""
    obj = scene.by_id[obj_id]
    p = obj.prism
    reach = max(p.hx, p.hy) + within_m
    xs = np.arange(p.cx - reach, p.cx + reach + 1e-9, res)
    ys = np.arange(p.cy - reach, p.cy + reach + 1e-9, res)
    gx, gy = np.meshgrid(xs, ys)
    gx, gy = gx.ravel(), gy.ravel()
    d = footprint_distance(gx, gy, p.cx, p.cy, p.hx, p.hy, p.yaw)
    ok = (d <= within_m) & scene.navigable(gx, gy, radius, agent_height)
    out = []
    for x, y in zip(gx[ok], gy[ok], strict=True):
        if _line_of_sight(scene, x, y, p.cx, p.cy):
            out.append((float(x), float(y)))
    return out


_WALLS: dict[int, tuple[Scene, np.ndarray]] = {}


def _wall_table(scene: Scene) -> np.ndarray:
    """(7, n) per wall: cx, cy, cos, sin, hx, hy and the radius of its bounding circle (cached)."""
    hit = _WALLS.get(id(scene))
    if hit is None or hit[0] is not scene:
        ws = scene.walls
        tab = np.array(
            [[w.cx, w.cy, math.cos(w.yaw), math.sin(w.yaw), w.hx, w.hy, math.hypot(w.hx, w.hy)] for w in ws]
        ).reshape(-1, 7)
        _WALLS.clear()  # one scene at a time is enough: a run loads scene after scene
        hit = _WALLS[id(scene)] = (scene, tab.T.copy())
    return hit[1]


def _line_of_sight(scene: Scene, x0: float, y0: float, x1: float, y1: float) -> bool:
    """No wall footprint holds a sample of the segment (every 5 cm). The walls are tested all at
    once, only those whose bounding circle comes near the segment: the per-wall arithmetic is the
    scalar one element for element, so the answer is the wall-by-wall loop's."""
    n = max(2, int(math.hypot(x1 - x0, y1 - y0) / 0.05))
    t = np.linspace(0.0, 1.0, n)
    xs, ys = x0 + t * (x1 - x0), y0 + t * (y1 - y0)
    cx, cy, c, s, hx, hy, r = _wall_table(scene)
    lo_x, hi_x, lo_y, hi_y = min(x0, x1), max(x0, x1), min(y0, y1), max(y0, y1)
    g = r + 1e-6
    near = np.flatnonzero((cx + g >= lo_x) & (cx - g <= hi_x) & (cy + g >= lo_y) & (cy - g <= hi_y))
    if near.size == 0:
        return True
    cx, cy, c, s, hx, hy = (a[near, None] for a in (cx, cy, c, s, hx, hy))
    lx, ly = c * (xs - cx) + s * (ys - cy), -s * (xs - cx) + c * (ys - cy)
    return not np.any((np.abs(lx) <= hx) & (np.abs(ly) <= hy))
