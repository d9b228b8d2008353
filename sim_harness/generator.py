"""Seeded procedural apartments and office floors (scene bundles) and GOAT-format episodes on them.

An apartment is a grid of rectangular rooms of different types joined by 1 m doorways (a random
spanning tree of the grid, plus one extra door when possible). Furniture follows room-type priors
(a bed in a bedroom, a stove in the kitchen), mostly against walls, never blocking a doorway;
a share of it (``off_room``, ``sim_harness.furnishing``) goes to rooms where the priors would not
put it. Episodes have 5-10 subtasks mixing object, image and description goals, start on
navigable floor, and carry view points (dense by default, ``sim_harness.view_points``) and
rendered image-goal cameras.
"""

from __future__ import annotations

import itertools
import math

import cv2
import numpy as np

from edge.geometry.intrinsics import Intrinsics
from edge.geometry.transforms import CameraMount, Pose2D
from sim_harness.backend import view_points_for
from sim_harness.frames import map_to_hab_xz, yaw_to_quat
from sim_harness.furnishing import (
    CEILING,
    DOOR_W,
    OFF_ROOM_DEFAULT,
    OFF_ROOM_STREAM,
    WALL_H,
    WALL_T,
    Item,
    check_share,
    off_room_order,
    typical_rooms,
)
from sim_harness.gen_office import PRIORS_OFFICE, office_layout
from sim_harness.renderer import Renderer
from sim_harness.scene import FORMAT, scene_from_dict
from sim_harness.view_points import dense_view_points

ROOM_TYPES = ["living room", "kitchen", "bedroom", "bathroom", "office", "dining room", "bedroom", "hallway"]


PRIORS: dict[str, list[Item]] = {
    "bedroom": [
        Item("bed", (2.0, 1.6, 0.55), "wall", (1, 1)),
        Item("nightstand", (0.5, 0.4, 0.55), "wall", (1, 2)),
        Item("wardrobe", (1.2, 0.6, 2.0), "wall", (1, 1)),
        Item("plant", (0.4, 0.4, 1.1), "wall", (0, 1)),
    ],
    "kitchen": [
        Item("refrigerator", (0.8, 0.7, 1.8), "wall", (1, 1)),
        Item("stove", (0.7, 0.65, 0.9), "wall", (1, 1)),
        Item("sink", (0.8, 0.6, 0.9), "wall", (1, 1)),
        Item("kitchen cabinet", (1.2, 0.6, 0.9), "wall", (1, 2)),
        Item("chair", (0.5, 0.5, 0.9), "centre", (0, 2)),
    ],
    "living room": [
        Item("sofa", (2.0, 0.9, 0.85), "wall", (1, 1)),
        Item("armchair", (0.9, 0.9, 0.9), "wall", (0, 2)),
        Item("tv stand", (1.5, 0.45, 0.55), "wall", (1, 1)),
        Item("coffee table", (1.0, 0.6, 0.45), "centre", (1, 1)),
        Item("plant", (0.4, 0.4, 1.2), "wall", (0, 2)),
        Item("bookshelf", (1.0, 0.35, 1.8), "wall", (0, 1)),
    ],
    "bathroom": [
        Item("toilet", (0.45, 0.7, 0.8), "wall", (1, 1)),
        Item("bathtub", (1.7, 0.8, 0.6), "wall", (1, 1)),
        Item("washbasin", (0.6, 0.45, 0.85), "wall", (1, 1)),
    ],
    "office": [
        Item("desk", (1.4, 0.7, 0.75), "wall", (1, 1)),
        Item("office chair", (0.6, 0.6, 1.0), "centre", (1, 1)),
        Item("bookshelf", (1.0, 0.35, 1.8), "wall", (1, 2)),
        Item("filing cabinet", (0.5, 0.6, 1.0), "wall", (0, 1)),
        Item("plant", (0.4, 0.4, 1.2), "wall", (0, 1)),
    ],
    "dining room": [
        Item("dining table", (1.6, 0.9, 0.75), "centre", (1, 1)),
        Item("chair", (0.5, 0.5, 0.9), "wall", (2, 3)),
        Item("kitchen cabinet", (1.2, 0.5, 0.9), "wall", (0, 1)),
        Item("plant", (0.4, 0.4, 1.2), "wall", (0, 1)),
    ],
    "hallway": [
        Item("shoe rack", (0.8, 0.35, 0.5), "wall", (1, 1)),
        Item("coat rack", (0.5, 0.5, 1.7), "wall", (0, 1)),
        Item("plant", (0.4, 0.4, 1.1), "wall", (0, 1)),
    ],
}
# The held-out style's furniture: other rooms, other habits (a desk in a bedroom, a plant in a
# bathroom, an eat-in kitchen) and categories the bundled set does not have.
PRIORS_CORRIDOR: dict[str, list[Item]] = {
    "living room": [
        Item("sofa", (2.2, 0.95, 0.85), "wall", (1, 1)),
        Item("armchair", (0.9, 0.9, 0.95), "centre", (0, 1)),
        Item("tv stand", (1.6, 0.45, 0.6), "wall", (1, 1)),
        Item("coffee table", (1.1, 0.6, 0.45), "centre", (0, 1)),
        Item("plant", (0.45, 0.45, 1.3), "wall", (1, 2)),
        Item("cabinet", (1.0, 0.45, 1.0), "wall", (0, 1)),
    ],
    "kitchen": [
        Item("refrigerator", (0.75, 0.7, 1.9), "wall", (1, 1)),
        Item("stove", (0.6, 0.6, 0.9), "wall", (1, 1)),
        Item("sink", (0.9, 0.6, 0.9), "wall", (1, 1)),
        Item("kitchen cabinet", (1.0, 0.6, 0.9), "wall", (1, 3)),
        Item("dining table", (1.2, 0.8, 0.75), "centre", (0, 1)),
        Item("chair", (0.45, 0.45, 0.9), "centre", (1, 2)),
    ],
    "bedroom": [
        Item("bed", (2.0, 1.4, 0.5), "wall", (1, 1)),
        Item("nightstand", (0.45, 0.4, 0.6), "wall", (0, 2)),
        Item("wardrobe", (1.0, 0.6, 2.1), "wall", (0, 1)),
        Item("dresser", (1.1, 0.5, 0.9), "wall", (0, 1)),
        Item("desk", (1.2, 0.6, 0.75), "wall", (0, 1)),
        Item("chair", (0.5, 0.5, 0.9), "centre", (0, 1)),
    ],
    "bathroom": [
        Item("toilet", (0.45, 0.7, 0.8), "wall", (1, 1)),
        Item("washbasin", (0.6, 0.45, 0.85), "wall", (1, 1)),
        Item("bathtub", (1.6, 0.75, 0.6), "wall", (0, 1)),
        Item("plant", (0.35, 0.35, 0.9), "wall", (0, 1)),
        Item("cabinet", (0.6, 0.35, 0.8), "wall", (0, 1)),
    ],
    "office": [
        Item("desk", (1.6, 0.75, 0.75), "wall", (1, 1)),
        Item("office chair", (0.6, 0.6, 1.05), "centre", (1, 1)),
        Item("bookshelf", (0.9, 0.35, 2.0), "wall", (0, 2)),
        Item("armchair", (0.8, 0.8, 0.9), "wall", (0, 1)),
        Item("plant", (0.4, 0.4, 1.2), "wall", (0, 2)),
    ],
    "dining room": [
        Item("dining table", (1.8, 1.0, 0.75), "centre", (1, 1)),
        Item("chair", (0.5, 0.5, 0.9), "wall", (2, 4)),
        Item("cabinet", (1.4, 0.45, 0.9), "wall", (0, 1)),
        Item("plant", (0.4, 0.4, 1.2), "wall", (0, 1)),
    ],
    "laundry room": [
        Item("washing machine", (0.6, 0.6, 0.85), "wall", (1, 1)),
        Item("dryer", (0.6, 0.6, 0.85), "wall", (0, 1)),
        Item("sink", (0.6, 0.5, 0.9), "wall", (0, 1)),
        Item("shelf", (0.9, 0.4, 1.8), "wall", (0, 1)),
    ],
    "storage": [
        Item("shelf", (1.0, 0.45, 1.9), "wall", (1, 2)),
        Item("filing cabinet", (0.5, 0.6, 1.0), "wall", (0, 1)),
        Item("bookshelf", (0.9, 0.35, 1.8), "wall", (0, 1)),
    ],
    "hallway": [
        Item("shoe rack", (0.8, 0.35, 0.5), "wall", (0, 1)),
        Item("coat rack", (0.45, 0.45, 1.7), "wall", (0, 1)),
        Item("plant", (0.4, 0.4, 1.1), "wall", (0, 1)),
    ],
}
CORRIDOR_ROOMS = [
    "living room",
    "kitchen",
    "bedroom",
    "bedroom",
    "bathroom",
    "office",
    "laundry room",
    "storage",
]
COLOURS = {
    "white": (235, 235, 230),
    "black": (35, 35, 38),
    "grey": (128, 128, 132),
    "brown": (120, 78, 45),
    "beige": (215, 195, 160),
    "red": (180, 40, 40),
    "blue": (45, 75, 170),
    "green": (50, 130, 65),
    "yellow": (220, 190, 50),
    "orange": (220, 120, 40),
}


def _rect_overlap(a, b, margin=0.0) -> bool:
    return not (
        a[2] + margin <= b[0] or b[2] + margin <= a[0] or a[3] + margin <= b[1] or b[3] + margin <= a[1]
    )


STYLES = ("grid", "corridor", "office")
VIEW_POINTS = ("dense", "sparse")
STYLE_PRIORS = {"grid": PRIORS, "corridor": PRIORS_CORRIDOR, "office": PRIORS_OFFICE}


def generate_scene(
    seed: int, name: str | None = None, style: str = "grid", off_room: float = OFF_ROOM_DEFAULT
) -> dict:
    """A scene bundle document (Habitat coordinates, as the format specifies).

    ``grid``: the bundled style, a 2x2 or 2x3 grid of rooms joined by a spanning tree of doors.
    ``corridor``: a different style for held-out tests, rooms on both sides of a long hallway,
    other furniture priors (``PRIORS_CORRIDOR``) and sizes varied by up to 25 %.
    ``office``: an office-building floor of about 25 x 20 m (``sim_harness.gen_office``).
    ``off_room``: the share of objects placed in a room atypical for them (the rule in
    ``sim_harness.furnishing``); 0 gives the bundled set and the earlier held-out sets exactly.
    """
    if style not in STYLES:
        raise ValueError(f"scene style must be one of {', '.join(STYLES)}, got {style!r}")
    off_room = check_share(off_room)
    rng = np.random.default_rng(seed)
    strays = (off_room, np.random.default_rng((seed, OFF_ROOM_STREAM)))
    if style == "grid":
        name = name or f"apt_{seed:04d}"
        rooms, types, walls, door_zones = _grid_layout(rng)
        objects = _furnish(rng, rooms, types, door_zones, PRIORS, 0.0, strays)
    elif style == "corridor":
        name = name or f"cor_{seed:04d}"
        rooms, types, walls, door_zones = _corridor_layout(rng)
        objects = _furnish(rng, rooms, types, door_zones, PRIORS_CORRIDOR, 0.25, strays)
    else:
        name = name or f"ofc_{seed:04d}"
        rooms, types, walls, door_zones = office_layout(rng)
        objects = _furnish(rng, rooms, types, door_zones, PRIORS_OFFICE, 0.15, strays)
    _describe(objects)
    return _document(name, rooms, types, walls, objects)


def _grid_layout(rng):
    n_rows, n_cols = (2, 2) if rng.random() < 0.5 else (2, 3)
    widths = rng.uniform(3.2, 4.6, n_cols)
    heights = rng.uniform(3.0, 4.2, n_rows)
    xs = np.concatenate([[0.0], np.cumsum(widths)]) - widths.sum() / 2
    ys = np.concatenate([[0.0], np.cumsum(heights)]) - heights.sum() / 2
    types = list(rng.permutation(ROOM_TYPES))[: n_rows * n_cols]
    rooms = {(r, c): (xs[c], ys[r], xs[c + 1], ys[r + 1]) for r in range(n_rows) for c in range(n_cols)}

    # Doors: a random spanning tree over the room grid, plus one extra edge.
    edges = [((r, c), (r, c + 1)) for r in range(n_rows) for c in range(n_cols - 1)]
    edges += [((r, c), (r + 1, c)) for r in range(n_rows - 1) for c in range(n_cols)]
    order = [edges[i] for i in rng.permutation(len(edges))]
    parent = {k: k for k in rooms}

    def find(k):
        while parent[k] != k:
            k = parent[k]
        return k

    doors = []
    for a, b in order:
        if find(a) != find(b):
            parent[find(a)] = find(b)
            doors.append((a, b))
    extra = [e for e in order if e not in doors]
    if extra:
        doors.append(extra[0])

    walls, door_zones = [], []
    door_on = {}
    for a, b in doors:
        (ax0, ay0, ax1, ay1), (bx0, by0, bx1, by1) = rooms[a], rooms[b]
        if a[0] == b[0]:  # side by side: vertical shared wall at x = ax1
            lo, hi = max(ay0, by0), min(ay1, by1)
            centre = rng.uniform(lo + 0.5 + DOOR_W / 2, hi - 0.5 - DOOR_W / 2)
            door_on[(a, b)] = ("v", ax1, centre)
            door_zones.append((ax1 - 1.0, centre - DOOR_W / 2 - 0.1, ax1 + 1.0, centre + DOOR_W / 2 + 0.1))
        else:  # stacked: horizontal shared wall at y = ay1
            lo, hi = max(ax0, bx0), min(ax1, bx1)
            centre = rng.uniform(lo + 0.5 + DOOR_W / 2, hi - 0.5 - DOOR_W / 2)
            door_on[(a, b)] = ("h", ay1, centre)
            door_zones.append((centre - DOOR_W / 2 - 0.1, ay1 - 1.0, centre + DOOR_W / 2 + 0.1, ay1 + 1.0))

    def add_wall(x0, y0, x1, y1):
        walls.append(((x0, y0), (x1, y1)))

    # Outer boundary.
    X0, Y0, X1, Y1 = xs[0], ys[0], xs[-1], ys[-1]
    for seg in (((X0, Y0), (X1, Y0)), ((X0, Y1), (X1, Y1)), ((X0, Y0), (X0, Y1)), ((X1, Y0), (X1, Y1))):
        add_wall(*seg[0], *seg[1])
    # Interior walls, with a gap where a door is.
    for c in range(1, n_cols):
        for r in range(n_rows):
            x, lo, hi = xs[c], ys[r], ys[r + 1]
            d = door_on.get(((r, c - 1), (r, c)))
            if d:
                add_wall(x, lo, x, d[2] - DOOR_W / 2)
                add_wall(x, d[2] + DOOR_W / 2, x, hi)
            else:
                add_wall(x, lo, x, hi)
    for r in range(1, n_rows):
        for c in range(n_cols):
            y, lo, hi = ys[r], xs[c], xs[c + 1]
            d = door_on.get(((r - 1, c), (r, c)))
            if d:
                add_wall(lo, y, d[2] - DOOR_W / 2, y)
                add_wall(d[2] + DOOR_W / 2, y, hi, y)
            else:
                add_wall(lo, y, hi, y)
    return [rooms[k] for k in sorted(rooms)], types, walls, door_zones


def _corridor_layout(rng):
    """A hallway 1.4-1.9 m wide and 9-14 m long, rooms on both sides, one door each to the hall."""
    length, hall = rng.uniform(9.0, 14.0), rng.uniform(1.4, 1.9)
    X0, X1, yh0, yh1 = -length / 2, length / 2, -hall / 2, hall / 2
    Y0, Y1 = yh0 - rng.uniform(3.0, 4.2), yh1 + rng.uniform(3.0, 4.2)

    def cuts():
        xs = [X0]
        while X1 - xs[-1] > 5.4:  # every room 2.7 m wide or more, the last one too
            xs.append(xs[-1] + rng.uniform(2.7, min(4.6, X1 - xs[-1] - 2.7)))
        return [*xs, X1]

    top, bottom = cuts(), cuts()
    n = len(top) + len(bottom) - 2
    pool = [str(t) for t in rng.permutation(CORRIDOR_ROOMS)]
    types = ["hallway"] + [pool[k % len(pool)] for k in range(n)]
    rooms = [(X0, yh0, X1, yh1)]
    rooms += [(a, yh1, b, Y1) for a, b in itertools.pairwise(top)]
    rooms += [(a, Y0, b, yh0) for a, b in itertools.pairwise(bottom)]
    walls, door_zones = [], []
    for seg in (((X0, Y0), (X1, Y0)), ((X0, Y1), (X1, Y1)), ((X0, Y0), (X0, Y1)), ((X1, Y0), (X1, Y1))):
        walls.append(seg)
    for xs, y, y_far in ((top, yh1, Y1), (bottom, yh0, Y0)):
        doors = [rng.uniform(a + 0.5 + DOOR_W / 2, b - 0.5 - DOOR_W / 2) for a, b in itertools.pairwise(xs)]
        edge = X0
        for d in doors:  # the hall wall, with one door per room
            walls.append(((edge, y), (d - DOOR_W / 2, y)))
            edge = d + DOOR_W / 2
            door_zones.append((d - DOOR_W / 2 - 0.1, y - 1.0, d + DOOR_W / 2 + 0.1, y + 1.0))
        walls.append(((edge, y), (X1, y)))
        for x in xs[1:-1]:  # walls between neighbouring rooms
            walls.append(((x, y), (x, y_far)))
    return rooms, types, walls, door_zones


NARROW_M, NARROW_DEPTH_M = 2.6, 0.4  # strays into a room narrower than this: only this deep


def _furnish(rng, rooms, types, door_zones, priors, size_jitter: float, strays=(0.0, None)) -> list[dict]:
    """Objects by the room priors; ``strays`` = (share, its random stream) moves that share to
    atypical rooms (``sim_harness.furnishing``), against a wall, and never a deep one into a
    hallway-narrow room (it could close the passage)."""
    share, stray_rng = strays
    typical = typical_rooms(priors)
    inners = [
        (x0 + WALL_T / 2, y0 + WALL_T / 2, x1 - WALL_T / 2, y1 - WALL_T / 2) for x0, y0, x1, y1 in rooms
    ]
    objects, placed, next_id = [], [], 1
    for home, rtype in enumerate(types):
        for item in priors[rtype]:
            if size_jitter > 0:
                f = rng.uniform(1 - size_jitter, 1 + size_jitter, 3)
                item = Item(
                    item.category, tuple(float(v) for v in np.array(item.size) * f), item.where, item.count
                )
            for _ in range(int(rng.integers(item.count[0], item.count[1] + 1))):
                tries = [home]
                if share > 0 and stray_rng.random() < share:
                    tries = [*off_room_order(stray_rng, item.category, home, types, typical), home]
                for room in tries:
                    x0, y0, x1, y1 = inners[room]
                    stray = room != home
                    if stray and min(x1 - x0, y1 - y0) < NARROW_M and item.size[1] > NARROW_DEPTH_M:
                        fp = None
                        continue
                    what = Item(item.category, item.size, "wall", item.count) if stray else item
                    fp = _place(rng, what, inners[room], placed, door_zones)
                    if fp is not None:
                        break
                if fp is None:
                    continue
                rect, yaw = fp
                placed.append(rect)
                colour_name = list(COLOURS)[int(rng.integers(len(COLOURS)))]
                base = np.array(COLOURS[colour_name]) + rng.integers(-15, 16, 3)
                objects.append(
                    {
                        "id": next_id,
                        "category": item.category,
                        "rect": rect,
                        "yaw": yaw,
                        "height": item.size[2],
                        "colour": colour_name,
                        "color": [int(v) for v in np.clip(base, 0, 255)],
                        "room": types[room],
                    }
                )
                next_id += 1
    return objects


def _describe(objects: list[dict]) -> None:
    for o in objects:
        cx, cy = (o["rect"][0] + o["rect"][2]) / 2, (o["rect"][1] + o["rect"][3]) / 2
        others = [p for p in objects if p is not o and p["room"] == o["room"]]
        near = min(
            others,
            key=lambda p: math.hypot(
                (p["rect"][0] + p["rect"][2]) / 2 - cx, (p["rect"][1] + p["rect"][3]) / 2 - cy
            ),
            default=None,
        )
        where = f"next to the {near['colour']} {near['category']}" if near else "against the wall"
        o["description"] = f"the {o['colour']} {o['category']} in the {o['room']}, {where}"


def _document(name, rooms, types, walls, objects) -> dict:
    # Convert to the bundle (Habitat) frame: map (x, y) -> [x_h, z_h] = [-y, -x].
    def hab(x, y):
        return [round(v, 4) for v in map_to_hab_xz(x, y)]

    doc = {
        "format": FORMAT,
        "name": name,
        "floor_y": 0.0,
        "ceiling_y": CEILING,
        "rooms": [
            {"name": t, "polygon": [hab(a[0], a[1]), hab(a[2], a[1]), hab(a[2], a[3]), hab(a[0], a[3])]}
            for a, t in zip(rooms, types, strict=True)
        ],
        "walls": [],
        "objects": [],
    }
    for (ax, ay), (bx, by) in walls:
        length = math.hypot(bx - ax, by - ay)
        if length < 1e-6:
            continue
        ux, uy = (bx - ax) / length, (by - ay) / length  # extend by half a thickness: closed corners
        a2, b2 = (ax - ux * WALL_T / 2, ay - uy * WALL_T / 2), (bx + ux * WALL_T / 2, by + uy * WALL_T / 2)
        doc["walls"].append(
            {"a": hab(*a2), "b": hab(*b2), "thickness": WALL_T, "height": WALL_H, "color": [225, 222, 215]}
        )
    for o in objects:
        x0, y0, x1, y1 = o["rect"]
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        # Footprint is axis-aligned in the map; with yaw 0 a bundle box spans size[0] along map y
        # and size[2] along map x.
        doc["objects"].append(
            {
                "id": o["id"],
                "category": o["category"],
                "center": [hab(cx, cy)[0], round(o["height"] / 2, 4), hab(cx, cy)[1]],
                "size": [round(y1 - y0, 4), round(o["height"], 4), round(x1 - x0, 4)],
                "yaw": 0.0,
                "color": o["color"],
                "description": o["description"],
            }
        )
    return doc


def _place(rng, item: Item, inner, placed, door_zones):
    x0, y0, x1, y1 = inner
    along, depth = item.size[0], item.size[1]
    for _ in range(30):
        if item.where == "centre":
            w, h = (along, depth) if rng.random() < 0.5 else (depth, along)
            cx = rng.uniform(x0 + w / 2 + 0.9, x1 - w / 2 - 0.9) if x1 - x0 > w + 1.8 else (x0 + x1) / 2
            cy = rng.uniform(y0 + h / 2 + 0.9, y1 - h / 2 - 0.9) if y1 - y0 > h + 1.8 else (y0 + y1) / 2
            rect = (cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2)
        else:
            side = int(rng.integers(4))
            if side in (0, 1):  # along a horizontal wall
                if x1 - x0 < along + 0.2:
                    continue
                cx = rng.uniform(x0 + along / 2 + 0.05, x1 - along / 2 - 0.05)
                rect = (
                    (cx - along / 2, y0 + 0.02, cx + along / 2, y0 + 0.02 + depth)
                    if side == 0
                    else (cx - along / 2, y1 - 0.02 - depth, cx + along / 2, y1 - 0.02)
                )
            else:
                if y1 - y0 < along + 0.2:
                    continue
                cy = rng.uniform(y0 + along / 2 + 0.05, y1 - along / 2 - 0.05)
                rect = (
                    (x0 + 0.02, cy - along / 2, x0 + 0.02 + depth, cy + along / 2)
                    if side == 2
                    else (x1 - 0.02 - depth, cy - along / 2, x1 - 0.02, cy + along / 2)
                )
        if any(_rect_overlap(rect, p, 0.15) for p in placed) or any(
            _rect_overlap(rect, z) for z in door_zones
        ):
            continue
        return rect, 0.0
    return None


def generate_episodes(
    doc: dict,
    seed: int,
    n_episodes: int,
    radius: float = 0.17,
    agent_height: float = 1.41,
    camera_height: float = 1.31,
    image_size: int = 224,
    view_points: str = "dense",
) -> dict:
    """GOAT content document ({episodes, goals}) for one generated scene.

    ``view_points``: ``dense`` (GOAT-Bench-like, ``sim_harness.view_points``: every navigable
    cell within 1 m of the footprint in sight of it, thinned to 0.25 m) or ``sparse`` (the
    bundled set's: about 12 of the 0.1 m grid points within 1 m with a wall-free line to the
    centre; image goals are taken from the whole grid).
    """
    if view_points not in VIEW_POINTS:
        raise ValueError(f"view points must be one of {', '.join(VIEW_POINTS)}, got {view_points!r}")
    rng = np.random.default_rng(10_000 + seed)
    scene = scene_from_dict(doc, doc["name"])
    renderer = Renderer(scene)
    nav, gx0, gy0, res = scene.nav_grid(radius, agent_height)
    n, labels = cv2.connectedComponents(nav.astype(np.uint8), connectivity=8)
    main = 1 + int(np.argmax(np.bincount(labels.ravel())[1:])) if n > 1 else 0
    goals: dict[str, list[dict]] = {}
    reachable = []
    for obj in scene.objects:
        if view_points == "dense":
            vps = dense_view_points(scene, obj.id, radius, agent_height, allowed=labels == main)
            listed = vps
        else:
            vps = view_points_for(scene, obj.id, radius, agent_height)
            vps = [(x, y) for x, y in vps if labels[round((y - gy0) / res), round((x - gx0) / res)] == main]
            listed = vps[:: max(1, len(vps) // 12)]
        if not vps:
            continue
        images = _image_goals(renderer, scene, obj, vps, rng, camera_height, image_size)
        cx, cy = obj.xy
        hx, hz = map_to_hab_xz(cx, cy)
        key = f"{doc['name']}_{obj.category}"
        goals.setdefault(key, []).append(
            {
                "object_category": obj.category,
                "object_id": obj.id,
                "position": [hx, round((obj.prism.z0 + obj.prism.z1) / 2, 4), hz],
                "view_points": [
                    {
                        "agent_state": {
                            "position": [*_hab3(x, y)],
                            "rotation": yaw_to_quat(math.atan2(cy - y, cx - x)),
                        },
                        "iou": 1.0,
                    }
                    for x, y in listed
                ],
                "lang_desc": obj.description,
                "image_goals": images,
                "children_object_categories": [],
            }
        )
        reachable.append((obj, bool(images)))
    rows, cols = np.nonzero(labels == main)
    episodes = []
    for e in range(n_episodes):
        k = int(rng.integers(rows.size))
        sx, sy = gx0 + cols[k] * res, gy0 + rows[k] * res
        n_sub = int(rng.integers(5, 11))
        modalities = list(rng.permutation(["object", "image", "description"] * 4))[:n_sub]
        tasks = []
        for m in map(str, modalities):
            pool = [(o, has_img) for o, has_img in reachable if m != "image" or has_img]
            obj, _ = pool[int(rng.integers(len(pool)))]
            task = [obj.category, m, obj.id]
            if m == "image":
                task.append(0)
            tasks.append(task)
        episodes.append(
            {
                "episode_id": f"{doc['name']}_{e}",
                "scene_id": f"{doc['name']}.scene.json.gz",
                "start_position": [*_hab3(sx, sy)],
                "start_rotation": yaw_to_quat(float(rng.uniform(-math.pi, math.pi))),
                "tasks": tasks,
            }
        )
    return {"episodes": episodes, "goals": goals}


def _hab3(x: float, y: float) -> list[float]:
    hx, hz = map_to_hab_xz(x, y)
    return [round(hx, 4), 0.0, round(hz, 4)]


def _image_goals(renderer, scene, obj, vps, rng, camera_height, size) -> list[dict]:
    """A goal photo taken from a view point facing the object, kept if the object fills enough."""
    intr = Intrinsics.from_hfov(size, size, 42.0)
    mount = CameraMount(camera_height)
    cx, cy = obj.xy
    for k in rng.permutation(len(vps))[:6]:
        x, y = vps[int(k)]
        yaw = math.atan2(cy - y, cx - x)
        frame = renderer.render(intr, mount, Pose2D(x, y, yaw))
        coverage = float((frame.instance == obj.id).mean())
        if coverage >= 0.03:
            hx, hz = map_to_hab_xz(x, y)
            return [
                {
                    "position": [round(hx, 4), camera_height, round(hz, 4)],
                    "rotation": yaw_to_quat(yaw),
                    "hfov": 42.0,
                    "image_dimensions": [size, size],
                    "frame_coverage": round(coverage, 4),
                    "object_coverage": 1.0,
                }
            ]
    return []
