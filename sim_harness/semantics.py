"""Commonsense tables the simulated perception draws on: where things usually are, and which
categories a detector mixes up.

Written by hand as commonsense (a stove is in a kitchen, a sofa looks like an armchair), not read
from the scene generator, so the simulated semantic signal is only as right as a person's prior:
the held-out apartment style places things differently on purpose. Names are lower case; a
category or room the tables do not know gets ``UNKNOWN_PRIOR`` and no confusions.
"""

from __future__ import annotations

from functools import lru_cache

UNKNOWN_PRIOR = 0.15

# P(an object of this category is in a room of this type), roughly.
# fmt: off
ROOM_PRIORS: dict[str, dict[str, float]] = {
    "living room": {
        "sofa": 0.95, "couch": 0.95, "armchair": 0.6, "tv stand": 0.8, "tv": 0.8, "coffee table": 0.85,
        "plant": 0.5, "bookshelf": 0.45, "chair": 0.35, "table": 0.5, "cabinet": 0.4, "lamp": 0.6,
        "fireplace": 0.3, "piano": 0.1, "rug": 0.6,
    },
    "kitchen": {
        "refrigerator": 0.95, "stove": 0.95, "oven": 0.9, "sink": 0.9, "kitchen cabinet": 0.95,
        "cabinet": 0.9, "microwave": 0.8, "dishwasher": 0.6, "chair": 0.4, "table": 0.4,
        "dining table": 0.3, "plant": 0.2, "counter": 0.95, "kitchen island": 0.3,
    },
    "bedroom": {
        "bed": 0.98, "nightstand": 0.85, "wardrobe": 0.7, "dresser": 0.6, "chest of drawers": 0.6,
        "cabinet": 0.4, "chair": 0.3, "desk": 0.3, "plant": 0.2, "lamp": 0.6, "mirror": 0.4, "tv": 0.3,
    },
    "bathroom": {
        "toilet": 0.98, "bathtub": 0.7, "shower": 0.7, "washbasin": 0.95, "sink": 0.95, "cabinet": 0.3,
        "mirror": 0.9, "towel": 0.8, "plant": 0.1,
    },
    "office": {
        "desk": 0.95, "office chair": 0.9, "chair": 0.6, "bookshelf": 0.7, "filing cabinet": 0.6,
        "cabinet": 0.5, "plant": 0.4, "computer": 0.8, "printer": 0.4, "lamp": 0.5,
    },
    "dining room": {
        "dining table": 0.95, "table": 0.95, "chair": 0.9, "kitchen cabinet": 0.3, "cabinet": 0.4,
        "plant": 0.4, "sideboard": 0.5, "lamp": 0.3,
    },
    "hallway": {
        "shoe rack": 0.6, "coat rack": 0.5, "plant": 0.3, "cabinet": 0.2, "mirror": 0.4,
        "bench": 0.3, "door": 0.9,
    },
    "laundry room": {
        "washing machine": 0.95, "dryer": 0.8, "sink": 0.5, "cabinet": 0.5, "shelf": 0.5,
    },
    "storage": {"shelf": 0.8, "bookshelf": 0.3, "cabinet": 0.5, "box": 0.7, "shoe rack": 0.2},
}
# fmt: on

# Visual similarity of category pairs, symmetric, in [0, 1] (1: synonyms). The detector confuses a
# pair persistently with probability ``confusion_scale * similarity``.
_SIMILAR: dict[tuple[str, str], float] = {
    ("sofa", "couch"): 1.0,
    ("sofa", "armchair"): 0.6,
    ("armchair", "chair"): 0.5,
    ("office chair", "chair"): 0.7,
    ("armchair", "office chair"): 0.4,
    ("coffee table", "dining table"): 0.5,
    ("dining table", "desk"): 0.5,
    ("coffee table", "desk"): 0.3,
    ("table", "dining table"): 0.9,
    ("table", "coffee table"): 0.8,
    ("table", "desk"): 0.6,
    ("kitchen cabinet", "cabinet"): 0.9,
    ("filing cabinet", "cabinet"): 0.8,
    ("kitchen cabinet", "filing cabinet"): 0.5,
    ("wardrobe", "cabinet"): 0.6,
    ("wardrobe", "kitchen cabinet"): 0.3,
    ("wardrobe", "refrigerator"): 0.3,
    ("wardrobe", "bookshelf"): 0.3,
    ("nightstand", "cabinet"): 0.5,
    ("nightstand", "filing cabinet"): 0.4,
    ("nightstand", "tv stand"): 0.3,
    ("tv stand", "cabinet"): 0.5,
    ("tv stand", "kitchen cabinet"): 0.3,
    ("dresser", "chest of drawers"): 1.0,
    ("dresser", "cabinet"): 0.6,
    ("dresser", "nightstand"): 0.4,
    ("bookshelf", "shelf"): 0.8,
    ("bookshelf", "shoe rack"): 0.3,
    ("sink", "washbasin"): 0.9,
    ("bathtub", "shower"): 0.5,
    ("stove", "oven"): 0.9,
    ("stove", "kitchen cabinet"): 0.3,
    ("refrigerator", "kitchen cabinet"): 0.2,
    ("coat rack", "plant"): 0.2,
    ("bed", "sofa"): 0.2,
    ("washing machine", "dryer"): 0.8,
    ("tv", "computer"): 0.3,
}


def norm(name: str) -> str:
    return name.strip().lower()


def room_prior(category: str, room: str) -> float:
    return ROOM_PRIORS.get(norm(room), {}).get(norm(category), UNKNOWN_PRIOR)


def similarity(a: str, b: str) -> float:
    a, b = norm(a), norm(b)
    if a == b:
        return 1.0
    return _SIMILAR.get((a, b), _SIMILAR.get((b, a), 0.0))


@lru_cache(maxsize=4096)
def similar_to(category: str) -> tuple[tuple[str, float], ...]:
    """(other category, similarity) for every category the table relates to this one."""
    c = norm(category)
    out = [(b if a == c else a, s) for (a, b), s in _SIMILAR.items() if c in (a, b)]
    return tuple(sorted(out))


@lru_cache(maxsize=4096)
def cooccurrence(a: str, b: str) -> float:
    """How strongly seeing ``b`` suggests ``a`` is near: the best room type holding both."""
    return max((min(room_prior(a, r), room_prior(b, r)) for r in ROOM_PRIORS), default=0.0)


def vocabulary() -> tuple[str, ...]:
    """A standing detector vocabulary of common household categories (for the object memory)."""
    names = {c for priors in ROOM_PRIORS.values() for c in priors}
    names |= {c for pair in _SIMILAR for c in pair}
    return tuple(sorted(names))
