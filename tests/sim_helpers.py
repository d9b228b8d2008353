"""Small hand-built scenes, a fast camera and test perception presets for the sim_harness tests."""

from __future__ import annotations

import dataclasses
import gzip
import json
from pathlib import Path

from edge.config.loader import apply_overrides, load_profile
from edge.config.schema import EdgeConfig
from sim_harness.episodes import Episode, GoalInstance, Subtask
from sim_harness.frames import map_to_hab_xz, yaw_to_quat
from sim_harness.perception_models import make_preset

SMALL_CAMERA = {"camera": {"width": 90, "height": 160, "depth_downsample": 1}}

# A detector that sees every in-range object, exactly, with confidence ~0.99: isolates the range rule.
PERFECT_DETECTOR = [
    "detector.recall_max=1",
    "detector.instance_recall_beta=1000,0.001",
    "detector.size_half_px=1",
    "detector.size_slope=0.01",
    "detector.visible_half=0",
    "detector.visible_slope=0.001",
    "detector.tp_confidence_beta=200,1",
    "detector.confusion_scale=0",
    "detector.confusion_base=0",
    "detector.background_rate=0",
    "detector.mask_noise_px=0",
    "detector.min_area_px=5",
]


def small_cfg() -> EdgeConfig:
    """sim_goat with a 90x160 camera (same HFOV): 16x fewer pixels to render."""
    return apply_overrides(load_profile("sim_goat"), SMALL_CAMERA)


def small_profile(tmp_path: Path) -> Path:
    path = tmp_path / "small.yaml"
    path.write_text("extends: sim_goat\ncamera:\n  width: 90\n  height: 160\n  depth_downsample: 1\n")
    return path


def perfect_preset(*extra: str):
    return make_preset("sam3_like", [*PERFECT_DETECTOR, *extra])


def _hab(x: float, y: float) -> list[float]:
    return [round(v, 4) for v in map_to_hab_xz(x, y)]


def box(oid: int, category: str, x: float, y: float, sx: float, sy: float, h: float) -> dict:
    """An object centred at map (x, y) with extents sx along map x and sy along map y."""
    hx, hz = map_to_hab_xz(x, y)
    return {"id": oid, "category": category, "center": [hx, h / 2, hz], "size": [sy, h, sx], "yaw": 0.0}


def room_scene(
    rooms: list[tuple[str, tuple[float, float, float, float]]], objects: list[dict], walls=()
) -> dict:
    """Rectangular rooms (map x0, y0, x1, y1) with an outer wall around their union's box."""
    x0 = min(r[1][0] for r in rooms)
    y0 = min(r[1][1] for r in rooms)
    x1 = max(r[1][2] for r in rooms)
    y1 = max(r[1][3] for r in rooms)
    outer = [((x0, y0), (x1, y0)), ((x1, y0), (x1, y1)), ((x1, y1), (x0, y1)), ((x0, y1), (x0, y0))]
    return {
        "format": "anygoal-scene/1",
        "name": "test_scene",
        "floor_y": 0.0,
        "ceiling_y": 2.6,
        "rooms": [
            {"name": name, "polygon": [_hab(a, b), _hab(c, b), _hab(c, d), _hab(a, d)]}
            for name, (a, b, c, d) in rooms
        ],
        "walls": [
            {"a": _hab(*a), "b": _hab(*b), "thickness": 0.1, "height": 2.6} for a, b in [*outer, *walls]
        ],
        "objects": objects,
    }


def write_scene(tmp_path: Path, doc: dict) -> Path:
    d = tmp_path / "scenes"
    d.mkdir(exist_ok=True)
    (d / f"{doc['name']}.scene.json.gz").write_bytes(gzip.compress(json.dumps(doc).encode()))
    return d


def instance(oid: int, category: str, x: float, y: float, desc: str = "") -> GoalInstance:
    """A goal instance without view points (the backend recomputes them from the scene)."""
    hx, hz = map_to_hab_xz(x, y)
    return GoalInstance(category, oid, (hx, 0.3, hz), (), lang_desc=desc or f"the {category}")


def episode(
    subtasks: list[tuple[str, str, int | None, list[GoalInstance]]], start=(0.0, 0.0, 0.0)
) -> Episode:
    """(category, modality, object_id, instances) per subtask; start = map (x, y, yaw)."""
    subs = tuple(
        Subtask(k, cat, mod, oid, 0, tuple(insts)) for k, (cat, mod, oid, insts) in enumerate(subtasks)
    )
    hx, hz = map_to_hab_xz(start[0], start[1])
    return Episode("0", "test_scene.scene.json.gz", (hx, 0.0, hz), tuple(yaw_to_quat(start[2])), subs)


def with_memory(cfg: EdgeConfig, enabled: bool) -> EdgeConfig:
    return dataclasses.replace(cfg, memory=dataclasses.replace(cfg.memory, enabled=enabled))
