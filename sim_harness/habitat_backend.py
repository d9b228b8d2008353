"""The Habitat backend: HM3D scenes + GOAT-Bench episodes through habitat-sim, where it is installed.

habitat-sim cannot be installed on the build machines, so the import is guarded and everything
that does not need it (the sensor and agent specification, frames, metrics) is plain Python and
tested here. The sensor is GOAT-Bench's Stretch camera (360 wide x 640 tall, HFOV 42, 1.31 m),
with a depth and a semantic sensor at the same pose; the agent is 1.41 m tall with radius 0.17,
moves 0.25 m / turns 30 degrees, and does not slide.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from edge.config.schema import EdgeConfig
from edge.decision.actions import Action
from edge.geometry.transforms import Pose2D
from sim_harness.backend import footprint_distance
from sim_harness.episodes import Episode, GoalInstance, ImageGoalParams
from sim_harness.frames import hab_pose, hab_to_map_xy, map_to_hab_xz
from sim_harness.renderer import Frame

try:  # pragma: no cover - exercised only where habitat-sim exists
    import habitat_sim
except ImportError:  # the build machines: no compatible wheel
    habitat_sim = None

INSTALL_HINT = (
    "habitat-sim is not installed; install it "
    "(conda: `conda install habitat-sim headless -c conda-forge -c aihabitat`) "
    "and HM3D + GOAT-Bench data, or use --backend builtin"
)


@dataclass(frozen=True)
class SensorSpec:
    uuid: str
    kind: str  # "color", "depth", "semantic"
    resolution_hw: tuple[int, int]
    hfov_deg: float
    position: tuple[float, float, float]


@dataclass(frozen=True)
class AgentSpec:
    height_m: float
    radius_m: float
    forward_m: float
    turn_deg: float
    sensors: tuple[SensorSpec, ...]
    allow_sliding: bool = False


def stretch_spec(cfg: EdgeConfig, agent_height_m: float = 1.41) -> AgentSpec:
    """GOAT-Bench's Stretch task config, with depth and semantics added at the RGB sensor's pose."""
    cam = cfg.camera
    res = (cam.height, cam.width)
    pos = (0.0, cam.height_m, 0.0)
    sensors = tuple(
        SensorSpec(uuid, kind, res, cam.hfov_deg, pos)
        for uuid, kind in (("rgb", "color"), ("depth", "depth"), ("semantic", "semantic"))
    )
    return AgentSpec(agent_height_m, cfg.nav.robot_radius_m, cfg.nav.forward_m, cfg.nav.turn_deg, sensors)


IMAGE_GOAL_UUID = "image_goal_rgb"


def image_goal_view(
    params: ImageGoalParams,
) -> tuple[SensorSpec, tuple[float, float, float], tuple[float, ...]]:
    """The goal camera of an image subtask: a colour sensor at the episode's HFOV and size, and the
    world pose (position, quaternion w, x, y, z) it is rendered from. GOAT-Bench's and habitat-lab's
    image-goal sensors render the goal the same way: a temporary sensor placed at that pose."""
    spec = SensorSpec(IMAGE_GOAL_UUID, "color", tuple(params.dimensions), params.hfov, (0.0, 0.0, 0.0))
    x, y, z, w = params.rotation
    return spec, tuple(params.position), (w, x, y, z)


class HabitatBackend:  # pragma: no cover - needs habitat-sim and HM3D
    def __init__(self, cfg: EdgeConfig, scenes_dir: str):
        if habitat_sim is None:
            raise RuntimeError(INSTALL_HINT)
        self.cfg = cfg
        self.scenes_dir = scenes_dir
        self.spec = stretch_spec(cfg)
        self.sim = None
        self.n = 0
        self.scene = None  # pictures need a scene bundle; Habitat runs write none
        self._box_cache: dict | None = None

    def _configure(self, scene_path: str, n_agents: int):
        hs = habitat_sim
        sim_cfg = hs.SimulatorConfiguration()
        sim_cfg.scene_id = scene_path
        sim_cfg.allow_sliding = self.spec.allow_sliding
        kinds = {
            "color": hs.SensorType.COLOR,
            "depth": hs.SensorType.DEPTH,
            "semantic": hs.SensorType.SEMANTIC,
        }
        agents = []
        for _ in range(n_agents):
            sensors = []
            for s in self.spec.sensors:
                cs = hs.CameraSensorSpec()
                cs.uuid, cs.sensor_type = s.uuid, kinds[s.kind]
                cs.resolution, cs.hfov, cs.position = list(s.resolution_hw), s.hfov_deg, list(s.position)
                sensors.append(cs)
            ac = hs.agent.AgentConfiguration(
                height=self.spec.height_m, radius=self.spec.radius_m, sensor_specifications=sensors
            )
            ac.action_space = {
                "move_forward": hs.agent.ActionSpec(
                    "move_forward", hs.agent.ActuationSpec(amount=self.spec.forward_m)
                ),
                "turn_left": hs.agent.ActionSpec(
                    "turn_left", hs.agent.ActuationSpec(amount=self.spec.turn_deg)
                ),
                "turn_right": hs.agent.ActionSpec(
                    "turn_right", hs.agent.ActuationSpec(amount=self.spec.turn_deg)
                ),
            }
            agents.append(ac)
        return hs.Configuration(sim_cfg, agents)

    def load(self, episode: Episode, n_agents: int) -> list[Pose2D]:
        import os

        path = os.path.join(self.scenes_dir, episode.scene_id)
        if self.sim is not None:
            self.sim.close()
        self.sim = habitat_sim.Simulator(self._configure(path, n_agents))
        self._box_cache = None
        self.n = n_agents
        for i in range(n_agents):
            state = habitat_sim.AgentState()
            state.position = np.array(episode.start_position)
            state.rotation = np.quaternion(episode.start_rotation[3], *episode.start_rotation[:3])
            self.sim.initialize_agent(i, state)
        return [self.pose(i) for i in range(n_agents)]

    def pose(self, agent: int) -> Pose2D:
        st = self.sim.get_agent(agent).get_state()
        q = st.rotation
        return hab_pose(st.position, [q.x, q.y, q.z, q.w])

    def render(self, agent: int) -> Frame:
        obs = self.sim.get_sensor_observations(agent)
        return Frame(obs["rgb"][..., :3], obs["depth"].astype(np.float32), obs["semantic"].astype(np.int32))

    def act(
        self, agent: int, action: Action, forward_m: float | None = None, turn_rad: float | None = None
    ) -> Pose2D:
        if forward_m is not None or turn_rad is not None:
            raise ValueError("actuation noise is not wired into the Habitat backend; use --backend builtin")
        name = {
            Action.FORWARD: "move_forward",
            Action.TURN_LEFT: "turn_left",
            Action.TURN_RIGHT: "turn_right",
        }.get(action)
        if name:
            self.sim.get_agent(agent).act(name)
        return self.pose(agent)

    def image_goal(self, params: ImageGoalParams) -> np.ndarray:
        """Render the goal photo: add a sensor to agent 0, pose it (not the agent) at the goal
        camera, draw, then remove it; the agent's own state is untouched."""
        hs = habitat_sim
        spec, position, wxyz = image_goal_view(params)
        cs = hs.CameraSensorSpec()
        cs.uuid, cs.sensor_type = spec.uuid, hs.SensorType.COLOR
        cs.resolution, cs.hfov, cs.position = list(spec.resolution_hw), spec.hfov_deg, list(spec.position)
        self.sim.add_sensor(cs, 0)
        agent = self.sim.get_agent(0)
        saved = agent.get_state()
        try:
            pose = hs.SixDOFPose(position=np.array(position), rotation=np.quaternion(*wxyz))
            state = hs.AgentState(saved.position, saved.rotation, {**saved.sensor_states, spec.uuid: pose})
            agent.set_state(state, infer_sensor_states=False)
            sensor = self.sim._sensors[spec.uuid]
            sensor.draw_observation()
            rgb = np.asarray(sensor.get_observation())[..., :3].copy()
        finally:
            del self.sim._sensors[spec.uuid]
            hs.SensorFactory.delete_subtree_sensor(agent.scene_node, spec.uuid)
            del agent._sensors[spec.uuid]
            agent.agent_config.sensor_specifications = [
                s for s in agent.agent_config.sensor_specifications if s.uuid != spec.uuid
            ]
            agent.set_state(saved, infer_sensor_states=True)
        return rgb.astype(np.uint8)

    def distance_to_instance(self, x: float, y: float, inst: GoalInstance) -> float:
        """The built-in backend's definition: Euclidean distance to the object's footprint (its
        semantic bounding box seen from above), else to its position."""
        box = self._boxes().get(inst.object_id)
        if box is None:
            gx, gy = hab_to_map_xy(inst.position[0], inst.position[2])
            return math.hypot(x - gx, y - gy)
        return float(footprint_distance(np.array([x]), np.array([y]), *box)[0])

    def sees_instance(self, agent: int, inst: GoalInstance) -> bool:
        """Line of sight from the agent's RGB sensor to the semantic box (centre and 8 corners pulled
        5 % inwards) by habitat-sim's ray cast, which needs the simulator built with physics; a
        ray counts as clear when its first hit is the object or lies beyond the point. Not run on
        the build machines (no habitat-sim there)."""
        if not hasattr(self.sim, "cast_ray"):
            raise RuntimeError(
                "the paper rule's line of sight needs habitat-sim's cast_ray; use --rule goat_code"
            )
        obj = next((o for o in self.sim.semantic_scene.objects if _object_id(o) == inst.object_id), None)
        state = self.sim.get_agent(agent).get_state()
        eye = np.asarray(state.sensor_states["rgb"].position, float)
        if obj is None:
            points = [np.asarray(inst.position, float)]
        else:
            c, half = np.asarray(obj.aabb.center, float), np.asarray(obj.aabb.sizes, float) / 2 * 0.95
            points = [c] + [c + half * (np.array(k) * 2 - 1) for k in np.ndindex(2, 2, 2)]
        for q in points:
            d = q - eye
            dist = float(np.linalg.norm(d))
            if dist < 1e-6:
                return True
            hits = self.sim.cast_ray(habitat_sim.geo.Ray(eye, d / dist), dist).hits
            first = min(hits, key=lambda h: h.ray_distance, default=None)
            if first is None or first.ray_distance >= dist - 0.05:
                return True
        return False

    def _boxes(self) -> dict[int, tuple[float, float, float, float, float]]:
        if self._box_cache is None:
            self._box_cache = semantic_footprints(self.sim.semantic_scene.objects)
        return self._box_cache

    def objects_near(self, x: float, y: float, radius_m: float) -> list[tuple[int, str]]:
        out = []
        for obj in self.sim.semantic_scene.objects:
            oid = _object_id(obj)
            box = self._boxes().get(oid)
            if box is not None and footprint_distance(np.array([x]), np.array([y]), *box)[0] <= radius_m:
                out.append((oid, obj.category.name() if obj.category is not None else ""))
        return out

    def view_point_field(self, instances):
        """The instances' view points (GOAT-Bench VIEW_POINTS), as Habitat positions; an instance
        without view points contributes its position."""
        return [vp[0] for g in instances for vp in g.view_points] or [g.position for g in instances]

    def geodesic(self, field, x: float, y: float) -> float:
        hx, hz = map_to_hab_xz(x, y)
        path = habitat_sim.MultiGoalShortestPath()
        path.requested_start = np.array([hx, self.sim.get_agent(0).get_state().position[1], hz])
        path.requested_ends = [np.array(p) for p in field]
        return float(path.geodesic_distance) if self.sim.pathfinder.find_path(path) else math.inf


def _object_id(obj) -> int | None:
    """GOAT-Bench compares its ``object_id`` with the semantic object's id (``obj.id == object_id``,
    goat_bench/utils/utils.py); HM3D ids are strings ending in the number."""
    raw = str(getattr(obj, "id", ""))
    tail = raw.rsplit("_", 1)[-1]
    return int(tail) if tail.lstrip("-").isdigit() else None


def semantic_footprints(objects) -> dict[int, tuple[float, float, float, float, float]]:
    """object id -> (cx, cy, hx, hy, yaw) in the map frame from each semantic object's axis-aligned
    box (Habitat x/z extents become map y/x half extents). Pure: tested without habitat-sim."""
    out = {}
    for obj in objects:
        oid = _object_id(obj)
        if oid is None:
            continue
        c, sz = np.asarray(obj.aabb.center, float), np.asarray(obj.aabb.sizes, float)
        cx, cy = hab_to_map_xy(c[0], c[2])
        out[oid] = (cx, cy, sz[2] / 2.0, sz[0] / 2.0, 0.0)
    return out
