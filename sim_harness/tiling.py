"""Large floors from small ones: a scene bundle document repeated on an nx x ny lattice.

The copies sit side by side (each keeps its own outer walls, so they do not connect); object ids
are renumbered to stay unique. A floor of any size with the bundled style's density of walls and
furniture, for the renderer's and the motion checks' cost on big scenes and their exactness tests.
"""

from __future__ import annotations

import copy


def tile_doc(doc: dict, nx: int, ny: int, name: str | None = None) -> dict:
    """``doc`` (Habitat x, z coordinates) repeated ``nx`` times along x and ``ny`` times along z."""
    pts = [p for r in doc["rooms"] for p in r["polygon"]]
    w = max(p[0] for p in pts) - min(p[0] for p in pts)
    h = max(p[1] for p in pts) - min(p[1] for p in pts)
    out = copy.deepcopy(doc)
    out["name"] = name or f"{doc['name']}_x{nx}x{ny}"
    out["rooms"], out["walls"], out["objects"] = [], [], []
    next_id = 1
    for i in range(nx):
        for j in range(ny):
            ox, oz = (i - (nx - 1) / 2) * w, (j - (ny - 1) / 2) * h
            for r in doc["rooms"]:
                out["rooms"].append({**r, "polygon": [[x + ox, z + oz] for x, z in r["polygon"]]})
            for wall in doc["walls"]:
                a, b = wall["a"], wall["b"]
                out["walls"].append({**wall, "a": [a[0] + ox, a[1] + oz], "b": [b[0] + ox, b[1] + oz]})
            for o in doc["objects"]:
                c = o["center"]
                out["objects"].append({**o, "id": next_id, "center": [c[0] + ox, c[1], c[2] + oz]})
                next_id += 1
    return out
