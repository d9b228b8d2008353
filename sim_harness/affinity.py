"""How strongly seeing one object category in a view suggests another is near: the table the
simulated whole-view CLIP relevance scores through.

Source: written by hand from everyday knowledge of which household and office objects share a
view (the kind of association ConceptNet's ``LocatedNear`` / ``AtLocation`` relations and Visual
Genome's object co-occurrence counts record), pairwise between object categories. It names no room
type, and it was not read from ``sim_harness.generator``'s placement tables: it carries links the
generator never makes (a TV with a bed, a mirror with a coat rack, a lamp with a sofa) and misses
pairings the generator makes often (a plant with almost anything, a chair in a kitchen). Values are
in [0, 1], symmetric; a pair not listed has affinity 0, a category with itself 1. Visual look-alikes
(``semantics.similarity``) count as affinity too, as a CLIP embedding would confuse them.
"""

from __future__ import annotations

from functools import lru_cache

from sim_harness import semantics

# fmt: off
_PAIRS: dict[tuple[str, str], float] = {
    # sleeping
    ("bed", "nightstand"): 0.8, ("bed", "wardrobe"): 0.6, ("bed", "dresser"): 0.6,
    ("bed", "chest of drawers"): 0.6, ("bed", "lamp"): 0.5, ("bed", "mirror"): 0.3, ("bed", "tv"): 0.25,
    ("bed", "rug"): 0.3, ("bed", "desk"): 0.2, ("bed", "chair"): 0.15,
    ("nightstand", "lamp"): 0.7, ("nightstand", "dresser"): 0.5, ("nightstand", "wardrobe"): 0.4,
    ("wardrobe", "dresser"): 0.5, ("wardrobe", "mirror"): 0.4, ("dresser", "mirror"): 0.5,
    # sitting and watching
    ("sofa", "coffee table"): 0.8, ("sofa", "armchair"): 0.7, ("sofa", "tv stand"): 0.7, ("sofa", "tv"): 0.7,
    ("sofa", "rug"): 0.5, ("sofa", "lamp"): 0.4, ("sofa", "bookshelf"): 0.35, ("sofa", "plant"): 0.25,
    ("sofa", "cabinet"): 0.2, ("couch", "coffee table"): 0.8, ("couch", "tv"): 0.7,
    ("armchair", "coffee table"): 0.6, ("armchair", "lamp"): 0.45, ("armchair", "tv stand"): 0.4,
    ("armchair", "bookshelf"): 0.35, ("armchair", "plant"): 0.25, ("armchair", "fireplace"): 0.4,
    ("coffee table", "tv stand"): 0.6, ("coffee table", "rug"): 0.5, ("tv stand", "tv"): 0.9,
    ("tv stand", "bookshelf"): 0.3, ("tv stand", "plant"): 0.2, ("bookshelf", "lamp"): 0.25,
    # cooking
    ("refrigerator", "kitchen cabinet"): 0.8, ("refrigerator", "stove"): 0.75, ("refrigerator", "sink"): 0.65,
    ("refrigerator", "microwave"): 0.7, ("refrigerator", "counter"): 0.7, ("refrigerator", "dishwasher"): 0.5,
    ("refrigerator", "dining table"): 0.3, ("refrigerator", "coffee machine"): 0.4,
    ("stove", "oven"): 0.9, ("stove", "kitchen cabinet"): 0.85, ("stove", "counter"): 0.8,
    ("stove", "sink"): 0.7, ("stove", "microwave"): 0.5,
    ("sink", "counter"): 0.8, ("sink", "kitchen cabinet"): 0.75, ("sink", "dishwasher"): 0.6,
    ("sink", "washing machine"): 0.25, ("sink", "mirror"): 0.2, ("sink", "coffee machine"): 0.35,
    ("kitchen cabinet", "microwave"): 0.6, ("kitchen cabinet", "dishwasher"): 0.5,
    ("kitchen cabinet", "counter"): 0.8, ("kitchen cabinet", "dining table"): 0.25,
    ("kitchen cabinet", "coffee machine"): 0.5, ("microwave", "coffee machine"): 0.5,
    ("water cooler", "coffee machine"): 0.45, ("water cooler", "refrigerator"): 0.3,
    # washing
    ("toilet", "washbasin"): 0.8, ("toilet", "bathtub"): 0.65, ("toilet", "shower"): 0.65,
    ("toilet", "mirror"): 0.6, ("toilet", "towel"): 0.6, ("toilet", "cabinet"): 0.15,
    ("bathtub", "washbasin"): 0.6, ("bathtub", "shower"): 0.5, ("bathtub", "towel"): 0.5,
    ("bathtub", "mirror"): 0.35, ("washbasin", "mirror"): 0.8, ("washbasin", "towel"): 0.5,
    ("shower", "towel"): 0.5, ("washing machine", "dryer"): 0.85, ("washing machine", "shelf"): 0.3,
    ("washing machine", "cabinet"): 0.3, ("dryer", "shelf"): 0.3,
    # working
    ("desk", "office chair"): 0.9, ("desk", "computer"): 0.8, ("desk", "filing cabinet"): 0.55,
    ("desk", "bookshelf"): 0.45, ("desk", "lamp"): 0.45, ("desk", "chair"): 0.45, ("desk", "printer"): 0.45,
    ("desk", "plant"): 0.2, ("office chair", "computer"): 0.7, ("office chair", "filing cabinet"): 0.45,
    ("office chair", "bookshelf"): 0.3, ("office chair", "printer"): 0.3, ("office chair", "whiteboard"): 0.4,
    ("computer", "printer"): 0.6, ("printer", "filing cabinet"): 0.5, ("printer", "copier"): 0.7,
    ("filing cabinet", "bookshelf"): 0.3, ("filing cabinet", "shelf"): 0.3,
    ("conference table", "office chair"): 0.6, ("conference table", "chair"): 0.6,
    ("conference table", "whiteboard"): 0.65, ("conference table", "tv"): 0.3, ("whiteboard", "desk"): 0.3,
    # eating
    ("dining table", "chair"): 0.85, ("dining table", "sideboard"): 0.5, ("dining table", "lamp"): 0.3,
    ("dining table", "cabinet"): 0.25, ("dining table", "plant"): 0.2, ("chair", "table"): 0.6,
    ("chair", "coffee table"): 0.2,
    # coming and going, storing
    ("shoe rack", "coat rack"): 0.65, ("shoe rack", "bench"): 0.4, ("shoe rack", "door"): 0.5,
    ("shoe rack", "mirror"): 0.3, ("shoe rack", "plant"): 0.15, ("coat rack", "bench"): 0.35,
    ("coat rack", "mirror"): 0.3, ("coat rack", "door"): 0.45, ("shelf", "box"): 0.5,
    ("shelf", "cabinet"): 0.35,
    ("bookshelf", "shelf"): 0.5, ("plant", "lamp"): 0.2,
}
# fmt: on


@lru_cache(maxsize=8192)
def affinity(goal: str, seen: str) -> float:
    """How much a view showing ``seen`` looks like a view near ``goal``, in [0, 1]."""
    g, s = semantics.norm(goal), semantics.norm(seen)
    if g == s:
        return 1.0
    listed = _PAIRS.get((g, s), _PAIRS.get((s, g), 0.0))
    return max(listed, semantics.similarity(g, s))


def categories() -> frozenset[str]:
    return frozenset(c for pair in _PAIRS for c in pair)
