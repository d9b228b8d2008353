"""The ``office`` scene style: one office-building floor of about 25 x 20 m.

A grid of 4-6 columns by 4-5 rows of cells; one interior row and one interior column are a
corridor (hallway segments 1.8-2.4 m wide, open to each other), the other cells are rooms:
offices, meeting rooms, a kitchenette, bathrooms, a storage room, a printer room and, on larger
floors, a lounge. Every room next to the corridor gets one door to it; a room that does not
touch it gets a door to a neighbour already connected (so every room is reachable), and up to
two extra doors join neighbouring rooms (office suites). Categories are the simulated
perception's (``sim_harness.semantics``) where it has them; ``whiteboard`` and ``water
dispenser`` are new. Room types the perception's tables lack ("meeting room", "kitchenette",
"printer room", "lounge") get its unknown-room prior.
"""

from __future__ import annotations

import numpy as np

from sim_harness.furnishing import DOOR_W, Item

HALL = "hallway"

PRIORS_OFFICE: dict[str, list[Item]] = {
    "office": [
        Item("desk", (1.4, 0.7, 0.75), "wall", (1, 3)),
        Item("office chair", (0.6, 0.6, 1.0), "centre", (1, 2)),
        Item("bookshelf", (1.0, 0.35, 1.9), "wall", (0, 1)),
        Item("filing cabinet", (0.5, 0.6, 1.0), "wall", (0, 2)),
        Item("cabinet", (0.9, 0.45, 1.0), "wall", (0, 1)),
        Item("plant", (0.4, 0.4, 1.2), "wall", (0, 1)),
    ],
    "meeting room": [
        Item("table", (2.0, 1.0, 0.75), "centre", (1, 1)),
        Item("chair", (0.5, 0.5, 0.9), "centre", (2, 4)),
        Item("tv", (1.4, 0.4, 1.6), "wall", (0, 1)),  # a screen on a floor stand
        Item("whiteboard", (1.6, 0.5, 1.9), "wall", (0, 1)),
        Item("plant", (0.4, 0.4, 1.2), "wall", (0, 1)),
    ],
    "kitchenette": [
        Item("refrigerator", (0.7, 0.7, 1.8), "wall", (1, 1)),
        Item("sink", (0.8, 0.6, 0.9), "wall", (1, 1)),
        Item("kitchen cabinet", (1.2, 0.6, 0.9), "wall", (1, 2)),
        Item("counter", (1.6, 0.6, 0.9), "wall", (0, 1)),
        Item("table", (1.0, 0.8, 0.75), "centre", (0, 1)),
        Item("chair", (0.45, 0.45, 0.9), "centre", (0, 2)),
    ],
    "bathroom": [
        Item("toilet", (0.45, 0.7, 0.8), "wall", (1, 2)),
        Item("washbasin", (0.6, 0.45, 0.85), "wall", (1, 2)),
        Item("cabinet", (0.6, 0.35, 0.8), "wall", (0, 1)),
    ],
    HALL: [
        Item("plant", (0.45, 0.45, 1.2), "wall", (0, 1)),
        Item("bench", (1.2, 0.4, 0.45), "wall", (0, 1)),
        Item("water dispenser", (0.35, 0.35, 1.2), "wall", (0, 1)),
    ],
    "storage": [
        Item("shelf", (1.0, 0.45, 1.9), "wall", (1, 3)),
        Item("box", (0.5, 0.5, 0.5), "wall", (1, 3)),
        Item("filing cabinet", (0.5, 0.6, 1.0), "wall", (0, 1)),
        Item("cabinet", (0.9, 0.45, 1.0), "wall", (0, 1)),
    ],
    "printer room": [
        Item("printer", (0.7, 0.65, 1.15), "wall", (1, 2)),  # a floor-standing multifunction printer
        Item("shelf", (0.9, 0.4, 1.8), "wall", (0, 1)),
        Item("cabinet", (0.8, 0.45, 0.9), "wall", (0, 1)),
        Item("box", (0.5, 0.5, 0.5), "wall", (0, 2)),
    ],
    "lounge": [
        Item("sofa", (2.0, 0.9, 0.85), "wall", (1, 1)),
        Item("armchair", (0.9, 0.9, 0.9), "wall", (0, 2)),
        Item("coffee table", (1.0, 0.6, 0.45), "centre", (0, 1)),
        Item("plant", (0.45, 0.45, 1.3), "wall", (1, 2)),
    ],
}


def _room_types(n_rooms: int, rng: np.random.Generator) -> list[str]:
    """The floor's room types, shuffled: the shared rooms a floor of this size has, then offices."""
    special = ["kitchenette", "bathroom", "meeting room", "storage", "printer room"]
    special += (
        ["bathroom"] * (n_rooms >= 12) + ["meeting room"] * (n_rooms >= 14) + ["lounge"] * (n_rooms >= 16)
    )
    types = special + ["office"] * (n_rooms - len(special))
    return [str(t) for t in rng.permutation(types)]


def _sizes(rng: np.random.Generator, total: float, n: int, hall_at: int, hall_w: float) -> np.ndarray:
    """Cell edges along one axis, centred on 0: the corridor cell ``hall_w`` wide, the others
    sharing the rest with +-20 % jitter."""
    share = rng.uniform(0.8, 1.2, n)
    share[hall_at] = 0.0
    sizes = share / share.sum() * (total - hall_w)
    sizes[hall_at] = hall_w
    return np.concatenate([[0.0], np.cumsum(sizes)]) - total / 2


def office_layout(rng: np.random.Generator):
    """(rooms, types, walls, door zones) in the generator's map-frame conventions."""
    n_cols, n_rows = int(rng.integers(4, 7)), int(rng.integers(4, 6))
    width, depth, hall_w = rng.uniform(23.0, 27.0), rng.uniform(18.5, 21.5), rng.uniform(1.8, 2.4)
    hall_col, hall_row = int(rng.integers(1, n_cols - 1)), int(rng.integers(1, n_rows - 1))
    xs = _sizes(rng, width, n_cols, hall_col, hall_w)
    ys = _sizes(rng, depth, n_rows, hall_row, hall_w)
    cells = [(r, c) for r in range(n_rows) for c in range(n_cols)]
    is_hall = {k: k[0] == hall_row or k[1] == hall_col for k in cells}
    rooms_only = [k for k in cells if not is_hall[k]]
    room_type = dict(zip(rooms_only, _room_types(len(rooms_only), rng), strict=True))
    types = [HALL if is_hall[k] else room_type[k] for k in cells]

    def neighbours(k):
        r, c = k
        return [
            (r + dr, c + dc)
            for dr, dc in ((0, 1), (1, 0), (0, -1), (-1, 0))
            if 0 <= r + dr < n_rows and 0 <= c + dc < n_cols
        ]

    links: dict[frozenset, str] = {}
    for k in cells:
        for n in neighbours(k):
            if is_hall[k] and is_hall[n]:
                links[frozenset((k, n))] = "open"
    connected = {k for k in cells if is_hall[k]}
    for k in rooms_only:  # one door to the corridor
        halls = [n for n in neighbours(k) if is_hall[n]]
        if halls:
            links[frozenset((k, halls[int(rng.integers(len(halls)))]))] = "door"
            connected.add(k)
    while len(connected) < len(cells):  # the rest through a connected neighbour
        frontier = sorted(
            (k, n) for k in rooms_only if k not in connected for n in neighbours(k) if n in connected
        )
        k, n = frontier[int(rng.integers(len(frontier)))]
        links[frozenset((k, n))] = "door"
        connected.add(k)
    pairs = sorted({tuple(sorted((k, n))) for k in rooms_only for n in neighbours(k) if not is_hall[n]})
    spare = [p for p in pairs if frozenset(p) not in links]
    for i in rng.permutation(len(spare))[: int(rng.integers(0, 3))]:
        links[frozenset(spare[int(i)])] = "door"

    walls, door_zones = [], []
    X0, Y0, X1, Y1 = xs[0], ys[0], xs[-1], ys[-1]
    walls += [((X0, Y0), (X1, Y0)), ((X0, Y1), (X1, Y1)), ((X0, Y0), (X0, Y1)), ((X1, Y0), (X1, Y1))]
    edges = [((r, c - 1), (r, c), "v") for r in range(n_rows) for c in range(1, n_cols)]
    edges += [((r - 1, c), (r, c), "h") for r in range(1, n_rows) for c in range(n_cols)]
    for a, b, axis in edges:
        kind = links.get(frozenset((a, b)), "wall")
        if axis == "v":  # the shared edge x = xs[c], from y lo to hi
            at, lo, hi = xs[b[1]], ys[b[0]], ys[b[0] + 1]
        else:
            at, lo, hi = ys[b[0]], xs[b[1]], xs[b[1] + 1]

        def seg(u0, u1, at=at, axis=axis):
            return ((at, u0), (at, u1)) if axis == "v" else ((u0, at), (u1, at))

        def zone(u0, u1, at=at, axis=axis):
            return (at - 1.0, u0, at + 1.0, u1) if axis == "v" else (u0, at - 1.0, u1, at + 1.0)

        if kind == "open":
            door_zones.append(zone(lo, hi))
        elif kind == "door":
            d = rng.uniform(lo + 0.5 + DOOR_W / 2, hi - 0.5 - DOOR_W / 2)
            walls += [seg(lo, d - DOOR_W / 2), seg(d + DOOR_W / 2, hi)]
            door_zones.append(zone(d - DOOR_W / 2 - 0.1, d + DOOR_W / 2 + 0.1))
        else:
            walls.append(seg(lo, hi))
    rooms = [(xs[c], ys[r], xs[c + 1], ys[r + 1]) for r, c in cells]
    return rooms, types, walls, door_zones
