from __future__ import annotations

import math as _math

from edge.config.loader import apply_overrides, load_profile
from edge.config.schema import EdgeConfig
from edge.demo.boxworld import Box, render
from edge.geometry.transforms import CameraMount, Pose2D
from edge.mapping.frame import intrinsics_from_config


def make_cfg(profile: str = "go1", **overrides) -> EdgeConfig:
    """A profile with dotted-key overrides, e.g. make_cfg(**{"camera.pitch_deg": 0.0})."""
    nested: dict = {}
    for key, value in overrides.items():
        sec, name = key.split(".")
        nested.setdefault(sec, {})[name] = value
    return apply_overrides(load_profile(profile), nested)


def level_cfg(**overrides) -> EdgeConfig:
    """go1 geometry with the camera over base_link, level, 1 m high: easy hand geometry."""
    base = {
        "camera.x_offset_m": 0.0,
        "camera.pitch_deg": 0.0,
        "camera.height_m": 1.0,
        "occupancy.obstacle_max_height_m": 1.5,
    }
    base.update(overrides)
    return make_cfg("go1", **base)


ORIGIN = Pose2D(0.0, 0.0, 0.0)


def shoot(cfg: EdgeConfig, boxes: list[Box], pose: Pose2D = ORIGIN):
    """Render a frame of ``boxes`` with the config's camera: (depth, instance ids)."""
    return render(
        boxes, intrinsics_from_config(cfg), CameraMount.from_config(cfg.camera), pose, max_range=20.0
    )


def wall_ahead(x: float, half_width: float = 6.0, height: float = 2.5, thickness: float = 0.1) -> Box:
    return Box(x, -half_width, 0.0, x + thickness, half_width, height, id=1, label="wall")


def closed_loop(agent, cfg, boxes, pose, goal_id, max_steps=200, others=(), t0=0.0):
    """Drive ``agent`` in a box world with oracle goal masks until STOP or budget; returns
    (results, poses). ``others``: (instance id, label) pairs reported as object detections."""
    from edge.demo.box_loop import drive

    rec = drive(agent, cfg, boxes, pose, goal_id, max_steps, others=list(others), t0=t0)
    return rec.results, rec.poses


def scripted_poses(start, waypoints, forward, turn):
    """Discrete F/L/R motion: turn-then-forward to each waypoint (no planner involved)."""
    pose = start
    yield pose
    for wx, wy in waypoints:
        while _math.hypot(wx - pose.x, wy - pose.y) > forward / 2:
            want = _math.atan2(wy - pose.y, wx - pose.x)
            err = (want - pose.yaw + _math.pi) % (2 * _math.pi) - _math.pi
            if abs(err) > turn / 2:
                pose = Pose2D(pose.x, pose.y, pose.yaw + _math.copysign(turn, err))
            else:
                pose = pose.compose_forward(min(forward, _math.hypot(wx - pose.x, wy - pose.y)))
            yield pose


def reseal(root) -> None:
    """Re-seal a recording after a test edited it, as a recorder running other code would have
    written it: fresh observation digests in the step lines, then the events' line count and digest
    in the manifest. What is left to catch the edit is the replay's comparison of decisions."""
    import hashlib
    import json
    from pathlib import Path

    root = Path(root)
    lines = []
    for line in (root / "events.jsonl").read_text().splitlines():
        rec = json.loads(line)
        if isinstance(rec, dict) and rec.get("type") == "step":
            obs = (root / "obs" / f"{rec['index']:06d}.npz").read_bytes()
            rec["obs_sha256"] = hashlib.sha256(obs).hexdigest()
        lines.append(json.dumps(rec) + "\n")
    raw = "".join(lines).encode()
    (root / "events.jsonl").write_bytes(raw)
    man = json.loads((root / "manifest.json").read_text())
    man["events"] = {"lines": len(lines), "sha256": hashlib.sha256(raw).hexdigest()}
    (root / "manifest.json").write_text(json.dumps(man))


def goat_goal(cat, oid, desc="a thing", children=(), images=True) -> dict:
    """One GOAT-Bench goal instance as the content files hold it. ``images``: True for one image
    goal, False for no ``image_goals`` key, None for ``"image_goals": null``."""
    g = {
        "object_category": cat,
        "object_id": oid,
        "position": [1.0, 0.5, 2.0],
        "view_points": [{"agent_state": {"position": [1.0, 0.0, 1.0], "rotation": [0, 0, 0, 1]}, "iou": 0.5}],
        "lang_desc": desc,
        "children_object_categories": list(children),
    }
    if images is True:
        g["image_goals"] = [
            {
                "position": [1, 1.31, 1],
                "rotation": [0, 0, 0, 1],
                "hfov": 42,
                "image_dimensions": [224, 224],
                "frame_coverage": 0.1,
                "object_coverage": 1.0,
            }
        ]
    elif images is None:
        g["image_goals"] = None
    return g


def hand_map(cfg: EdgeConfig, rect, obstacle=None, explored=None, goal=None):
    """A map drawn by hand over the lattice ``rect`` (rows, cols end exclusive): ``explored``
    cells (default all) free or ``obstacle``, and goal evidence 1.0 where ``goal``. Returns
    (mapper, the shared map on it); ``mapper.grid`` and ``mapper.geometry`` are the lattice."""
    import numpy as np

    from edge.decision.shared_map import SharedMap
    from edge.demo.building import write_explored
    from edge.mapping.mapper import Mapper

    shape = (rect[1] - rect[0], rect[3] - rect[2])
    obstacle = np.zeros(shape, bool) if obstacle is None else obstacle
    explored = np.ones(shape, bool) if explored is None else explored
    mapper = Mapper(cfg, intrinsics_from_config(cfg))
    write_explored(mapper, rect, obstacle, explored)
    if goal is not None:
        mapper.goals.store.write(rect, {"evidence": np.where(goal, 1.0, 0.0).astype(np.float32)}, goal)
    return mapper, SharedMap.from_mappers([mapper])
