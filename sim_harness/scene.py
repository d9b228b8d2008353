"""Scene bundles (``anygoal-scene/1``, shared/specs/scene_bundle.md): load, validate, and the geometry
the simulator needs (prisms in the map frame, the floor, navigability, geodesic distances).

Everything is converted to the runtime's map frame here, once: boxes become vertical prisms with
an oriented rectangular footprint. Unknown keys are ignored; a missing or malformed value raises
SceneError naming the file and the key.
"""

from __future__ import annotations

import gzip
import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import skfmm

from sim_harness.frames import hab_to_map_xy

FORMAT = "anygoal-scene/1"


class SceneError(ValueError):
    pass


@dataclass(frozen=True)
class Prism:
    """A vertical box: footprint centre, half extents along its local axes, yaw, height range."""

    cx: float
    cy: float
    hx: float
    hy: float
    yaw: float
    z0: float
    z1: float
    id: int  # instance id; 0 for walls
    color: tuple[int, int, int]


@dataclass(frozen=True)
class SceneObject:
    id: int
    category: str
    description: str
    prism: Prism

    @property
    def xy(self) -> tuple[float, float]:
        return self.prism.cx, self.prism.cy


@dataclass(frozen=True)
class Room:
    name: str
    polygon: np.ndarray  # (K, 2) map-frame xy


def id_color(i: int) -> tuple[int, int, int]:
    """A deterministic colour for an id without one (spec: 'the renderer picks')."""
    h = hashlib.sha256(str(i).encode()).digest()
    return int(60 + h[0] % 180), int(60 + h[1] % 180), int(60 + h[2] % 180)


class Scene:
    def __init__(
        self,
        name: str,
        rooms: list[Room],
        walls: list[Prism],
        objects: list[SceneObject],
        floor_y: float,
        ceiling: float | None,
        source: str = "",
    ):
        self.name = name
        self.rooms = rooms
        self.walls = walls
        self.objects = objects
        self.floor_y = floor_y
        self.ceiling = ceiling  # height above the floor, or None
        self.source = source
        self.prisms = walls + [o.prism for o in objects]
        self.by_id = {o.id: o for o in objects}
        pts = np.concatenate([r.polygon for r in rooms])
        self.bounds = (
            float(pts[:, 0].min()),
            float(pts[:, 1].min()),
            float(pts[:, 0].max()),
            float(pts[:, 1].max()),
        )
        self._floor_res = 0.02
        self._floor = self._raster_floor(self._floor_res)
        self._nav_cache: dict[tuple[float, float], tuple[np.ndarray, float, float, float]] = {}
        self._boxes: dict[float, tuple[list[Prism], np.ndarray]] = {}

    # --- floor ------------------------------------------------------------------------------

    def _raster_floor(self, res: float) -> np.ndarray:
        x0, y0, x1, y1 = self.bounds
        w, h = math.ceil((x1 - x0) / res) + 2, math.ceil((y1 - y0) / res) + 2
        img = np.zeros((h, w), np.uint8)
        for r in self.rooms:
            poly = np.round((r.polygon - [x0, y0]) / res).astype(np.int32)
            cv2.fillPoly(img, [poly], 1)
        return img.astype(bool)

    def on_floor(self, x, y) -> np.ndarray:
        x0, y0, _, _ = self.bounds
        c = np.floor((np.asarray(x) - x0) / self._floor_res + 0.5).astype(np.int64)
        r = np.floor((np.asarray(y) - y0) / self._floor_res + 0.5).astype(np.int64)
        h, w = self._floor.shape
        ok = (r >= 0) & (r < h) & (c >= 0) & (c < w)
        out = np.zeros(np.shape(c), dtype=bool)
        out[ok] = self._floor[r[ok], c[ok]]
        return out

    # --- collision and navigability ---------------------------------------------------------

    def blocking(self, agent_height: float) -> list[Prism]:
        return [p for p in self.prisms if p.z0 < agent_height]

    def clearance(self, x, y, agent_height: float) -> np.ndarray:
        """Distance from points to the nearest blocking footprint (0 inside one)."""
        return self._clearance(x, y, self.blocking(agent_height))

    @staticmethod
    def _clearance(x, y, prisms: list[Prism]) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        best = np.full(np.shape(x), np.inf)
        for p in prisms:
            c, s = math.cos(p.yaw), math.sin(p.yaw)
            lx = c * (x - p.cx) + s * (y - p.cy)
            ly = -s * (x - p.cx) + c * (y - p.cy)
            dx = np.maximum(np.abs(lx) - p.hx, 0.0)
            dy = np.maximum(np.abs(ly) - p.hy, 0.0)
            np.minimum(best, np.hypot(dx, dy), out=best)
        return best

    def navigable(self, x, y, radius: float, agent_height: float) -> np.ndarray:
        """On the floor and not within ``radius`` of a wall or an object the agent cannot pass under.

        Only the footprints whose bounding box comes within ``radius`` of the points' bounding
        box are tested: any footprint nearer than ``radius`` to a point is among those, so the
        answer is the brute-force one, at a cost that follows the neighbourhood (a motion check,
        an object's view points), not the floor."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        if x.size == 0:
            return np.zeros(np.shape(x), dtype=bool)
        near = self._near_boxes(x, y, radius, agent_height)
        return self.on_floor(x, y) & (self._clearance(x, y, near) >= radius)

    def _near_boxes(self, x: np.ndarray, y: np.ndarray, radius: float, agent_height: float) -> list[Prism]:
        """The blocking prisms (in scene order) whose footprint's bounding box comes within
        ``radius`` of the bounding box of the points (x, y)."""
        if agent_height not in self._boxes:
            prisms = self.blocking(agent_height)
            box = np.zeros((len(prisms), 4))
            for k, p in enumerate(prisms):
                c, s = abs(math.cos(p.yaw)), abs(math.sin(p.yaw))
                ex, ey = c * p.hx + s * p.hy, s * p.hx + c * p.hy  # half extents of the rotated box
                box[k] = (p.cx - ex, p.cy - ey, p.cx + ex, p.cy + ey)
            self._boxes[agent_height] = (prisms, box)
        prisms, box = self._boxes[agent_height]
        g = radius + 1e-6  # the margin covers the rounding of the footprint distance
        lo_x, hi_x, lo_y, hi_y = x.min() - g, x.max() + g, y.min() - g, y.max() + g
        hit = (box[:, 2] >= lo_x) & (box[:, 0] <= hi_x) & (box[:, 3] >= lo_y) & (box[:, 1] <= hi_y)
        return [prisms[k] for k in np.flatnonzero(hit)]

    def nav_grid(self, radius: float, agent_height: float, res: float = 0.05):
        """(navigable bool grid, origin x, origin y, res): cell (r, c) centre = origin + (c, r) * res."""
        key = (radius, agent_height, res)
        if key not in self._nav_cache:
            x0, y0, x1, y1 = self.bounds
            xs = np.arange(x0, x1 + res, res)
            ys = np.arange(y0, y1 + res, res)
            gx, gy = np.meshgrid(xs, ys)
            self._nav_cache[key] = (self.navigable(gx, gy, radius, agent_height), x0, y0, res)
        return self._nav_cache[key]

    def geodesic_field(
        self, targets_xy: list[tuple[float, float]], radius: float, agent_height: float, res: float = 0.05
    ):
        """Geodesic distance (m) over the navigable grid to the nearest target; inf if unreachable."""
        nav, x0, y0, res = self.nav_grid(radius, agent_height, res)
        goal = np.zeros_like(nav)
        for tx, ty in targets_xy:
            r, c = round((ty - y0) / res), round((tx - x0) / res)
            if 0 <= r < nav.shape[0] and 0 <= c < nav.shape[1]:
                goal[r, c] = True
        goal &= nav
        field = np.full(nav.shape, np.inf)
        if goal.any():
            phi = np.ma.MaskedArray(np.where(goal, -1.0, 1.0), mask=~nav)
            d = skfmm.distance(phi, dx=res)
            vals = np.ma.getdata(d) + 0.5 * res
            vals[goal] = 0.0
            ok = ~np.ma.getmaskarray(d)
            _, labels = cv2.connectedComponents(nav.astype(np.uint8), connectivity=8)
            reach = np.isin(labels, np.unique(labels[goal]))
            field[ok & reach] = vals[ok & reach]
        return field, x0, y0, res

    @staticmethod
    def sample_field(field_info, x: float, y: float) -> float:
        field, x0, y0, res = field_info
        r, c = round((y - y0) / res), round((x - x0) / res)
        if not (0 <= r < field.shape[0] and 0 <= c < field.shape[1]):
            return math.inf
        v = field[r, c]
        if math.isfinite(v):
            return float(v)
        # The agent's own cell can sit on the rounded navigability edge: take the best neighbour.
        win = field[max(0, r - 1) : r + 2, max(0, c - 1) : c + 2]
        return float(win.min() + res) if np.isfinite(win).any() else math.inf


# --- loading -------------------------------------------------------------------------------


def _fail(source: str, key: str, problem: str) -> SceneError:
    return SceneError(f"{source}: {key}: {problem}")


def _num(source: str, key: str, v: Any) -> float:
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
        raise _fail(source, key, f"expected a number, got {v!r}")
    return float(v)


def _vec(source: str, key: str, v: Any, n: int) -> list[float]:
    if not isinstance(v, list) or len(v) != n:
        raise _fail(source, key, f"expected a list of {n} numbers, got {v!r}")
    return [_num(source, f"{key}[{i}]", x) for i, x in enumerate(v)]


def _color(source: str, key: str, v: Any, fallback_id: int) -> tuple[int, int, int]:
    if v is None:
        return id_color(fallback_id)
    rgb = _vec(source, key, v, 3)
    if any(c < 0 or c > 255 for c in rgb):
        raise _fail(source, key, f"colour components must be 0-255, got {v!r}")
    return int(rgb[0]), int(rgb[1]), int(rgb[2])


def _req(source: str, d: dict, key: str, where: str) -> Any:
    if key not in d:
        raise _fail(source, f"{where}{key}", "missing required key")
    return d[key]


def scene_from_dict(data: Any, source: str = "<scene>") -> Scene:
    if not isinstance(data, dict):
        raise _fail(source, "top level", "expected a JSON object")
    fmt = _req(source, data, "format", "")
    if fmt != FORMAT:
        raise _fail(source, "format", f"expected {FORMAT!r}, got {fmt!r}")
    floor_y = _num(source, "floor_y", data.get("floor_y", 0.0))
    ceiling = data.get("ceiling_y")
    ceiling_h = None if ceiling is None else _num(source, "ceiling_y", ceiling) - floor_y
    rooms_raw = _req(source, data, "rooms", "")
    if not isinstance(rooms_raw, list) or not rooms_raw:
        raise _fail(source, "rooms", "expected a non-empty list")
    rooms = []
    for i, r in enumerate(rooms_raw):
        where = f"rooms[{i}]."
        if not isinstance(r, dict):
            raise _fail(source, f"rooms[{i}]", "expected an object")
        name = _req(source, r, "name", where)
        if not isinstance(name, str):
            raise _fail(source, f"{where}name", f"expected a string, got {name!r}")
        poly = _req(source, r, "polygon", where)
        if not isinstance(poly, list) or len(poly) < 3:
            raise _fail(source, f"{where}polygon", "expected a list of at least 3 [x, z] points")
        pts = [hab_to_map_xy(*_vec(source, f"{where}polygon[{k}]", p, 2)) for k, p in enumerate(poly)]
        rooms.append(Room(name, np.array(pts, dtype=np.float64)))
    walls = []
    for i, w in enumerate(_req(source, data, "walls", "")):
        where = f"walls[{i}]."
        if not isinstance(w, dict):
            raise _fail(source, f"walls[{i}]", "expected an object")
        ax, ay = hab_to_map_xy(*_vec(source, f"{where}a", _req(source, w, "a", where), 2))
        bx, by = hab_to_map_xy(*_vec(source, f"{where}b", _req(source, w, "b", where), 2))
        t = _num(source, f"{where}thickness", _req(source, w, "thickness", where))
        h = _num(source, f"{where}height", _req(source, w, "height", where))
        length = math.hypot(bx - ax, by - ay)
        if t <= 0 or h <= 0 or length <= 0:
            raise _fail(source, f"walls[{i}]", "thickness, height and length must be positive")
        walls.append(
            Prism(
                (ax + bx) / 2,
                (ay + by) / 2,
                length / 2,
                t / 2,
                math.atan2(by - ay, bx - ax),
                0.0,
                h,
                0,
                _color(source, f"{where}color", w.get("color"), 10_000 + i),
            )
        )
    objects, seen = [], set()
    for i, o in enumerate(_req(source, data, "objects", "")):
        where = f"objects[{i}]."
        if not isinstance(o, dict):
            raise _fail(source, f"objects[{i}]", "expected an object")
        oid = _req(source, o, "id", where)
        if not isinstance(oid, int) or isinstance(oid, bool) or oid <= 0:
            raise _fail(source, f"{where}id", f"expected an integer > 0, got {oid!r}")
        if oid in seen:
            raise _fail(source, f"{where}id", f"duplicate instance id {oid}")
        seen.add(oid)
        cat = _req(source, o, "category", where)
        if not isinstance(cat, str) or not cat.strip():
            raise _fail(source, f"{where}category", f"expected a non-empty string, got {cat!r}")
        cx, cy, cz = _vec(source, f"{where}center", _req(source, o, "center", where), 3)
        sx, sy, sz = _vec(source, f"{where}size", _req(source, o, "size", where), 3)
        if min(sx, sy, sz) <= 0:
            raise _fail(source, f"{where}size", f"extents must be positive, got {[sx, sy, sz]}")
        yaw = _num(source, f"{where}yaw", o.get("yaw", 0.0))
        mx, my = hab_to_map_xy(cx, cz)
        bottom = cy - sy / 2 - floor_y
        desc = o.get("description") or ""
        if not isinstance(desc, str):
            raise _fail(source, f"{where}description", f"expected a string, got {desc!r}")
        # Habitat x-extent lies along map -y, z-extent along map -x: half extents (sz/2, sx/2).
        prism = Prism(
            mx,
            my,
            sz / 2,
            sx / 2,
            yaw,
            bottom,
            bottom + sy,
            oid,
            _color(source, f"{where}color", o.get("color"), oid),
        )
        objects.append(SceneObject(oid, cat.strip(), desc, prism))
    name = data.get("name") or Path(source).name.split(".")[0]
    return Scene(str(name), rooms, walls, objects, floor_y, ceiling_h, source)


def load_scene(path: str | Path) -> Scene:
    path = Path(path)
    if not path.is_file():
        raise SceneError(f"{path}: file not found")
    try:
        raw = gzip.decompress(path.read_bytes()) if path.suffix == ".gz" else path.read_bytes()
        data = json.loads(raw)
    except (OSError, EOFError, gzip.BadGzipFile) as exc:
        raise SceneError(f"{path}: cannot read: {exc}") from None
    except json.JSONDecodeError as exc:
        raise SceneError(
            f"{path}: invalid JSON at line {exc.lineno}, column {exc.colno}: {exc.msg}"
        ) from None
    return scene_from_dict(data, str(path))


def find_scene(scenes_dir: str | Path, scene_id: str) -> Path:
    """GOAT ``scene_id`` -> bundle file: the path relative to the scenes directory, with or without
    the ``.scene.json(.gz)`` suffix (HM3D ids like ``hm3d/val/xyz.basis.glb`` map to ``xyz``)."""
    base = Path(scenes_dir)
    direct = base / scene_id
    if direct.is_file():
        return direct
    stem = Path(scene_id).name.split(".")[0]
    for cand in (base / f"{stem}.scene.json.gz", base / f"{stem}.scene.json"):
        if cand.is_file():
            return cand
    raise SceneError(f"{base}: no scene bundle for scene_id {scene_id!r} (looked for {stem}.scene.json[.gz])")
