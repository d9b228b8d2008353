"""What the generator's styles share: building constants, furniture items, and the off-room rule.

Off-room placement (``generate --off-room SHARE``): real homes and offices put things where a
prior would not (a TV in a bedroom, a plant in a hallway, a printer in a living room). Each
object the priors would place is, with probability SHARE, placed instead in a room of a type
whose priors (of that style) never list its category: a type drawn uniformly among such types
present in the scene, then one room of that type uniformly (so a floor with many hallway
segments does not get most strays). A stray stands against a wall, and goes into a room narrower
than 2.6 m (a hallway) only if at most 0.4 m deep, so it cannot close a passage. Where that
room has no space, the other rooms of those types are tried in a random order, then its own
room; where the scene has no such type (a plant where every room type has plants) it stays in
its own room. The draws come from their own random stream, so a share of 0 leaves the layout
stream, and the output, as without the rule.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

WALL_T, WALL_H, CEILING, DOOR_W = 0.12, 2.6, 2.6, 1.0
OFF_ROOM_DEFAULT = 0.15
OFF_ROOM_STREAM = 0x0FF  # the off-room rule's random stream: numpy.random.default_rng((seed, this))


@dataclass(frozen=True)
class Item:
    category: str
    size: tuple[float, float, float]  # along the wall, depth from the wall, height
    where: str  # "wall" or "centre"
    count: tuple[int, int]


def typical_rooms(priors: dict[str, list[Item]]) -> dict[str, set[str]]:
    """Category -> the room types whose priors list it (its typical rooms, in this style)."""
    out: dict[str, set[str]] = {}
    for room, items in priors.items():
        for item in items:
            out.setdefault(item.category, set()).add(room)
    return out


def check_share(share: float) -> float:
    if not 0.0 <= share <= 1.0:
        raise ValueError(f"off-room share must be in [0, 1], got {share}")
    return float(share)


def off_room_order(
    rng: np.random.Generator, category: str, home: int, types: list[str], typical: dict[str, set[str]]
) -> list[int]:
    """Room indices to try for a stray object, best first (the rule in the module docstring);
    empty where no room of the scene is atypical for it."""
    typ = typical.get(category, set())
    atypical = sorted({t for t in types if t not in typ})
    if not atypical:
        return []
    first_type = atypical[int(rng.integers(len(atypical)))]
    of_type = [k for k, t in enumerate(types) if t == first_type]
    first = of_type[int(rng.integers(len(of_type)))]
    rest = [k for k, t in enumerate(types) if t in atypical and k != first and k != home]
    return [first, *(rest[int(k)] for k in rng.permutation(len(rest)))]
