"""The scene generator: the bundled set is exactly what the generator makes (so a refactor cannot
drift it), and the held-out corridor style is a different, valid, connected apartment."""

from __future__ import annotations

import gzip
import json

import cv2
import numpy as np
import pytest

from sim_harness.generator import generate_scene
from sim_harness.paths import BUNDLED_SCENES
from sim_harness.scene import scene_from_dict


def test_bundled_scenes_are_the_generators_output():
    for k in range(10):
        made = json.dumps(generate_scene(k), separators=(",", ":")).encode()
        assert made == gzip.decompress((BUNDLED_SCENES / f"apt_{k:04d}.scene.json.gz").read_bytes()), k


@pytest.mark.parametrize("seed", [2000, 2001, 2002])
def test_corridor_style_is_different_and_connected(seed):
    doc = generate_scene(seed, style="corridor")
    assert doc["name"] == f"cor_{seed:04d}" and json.dumps(doc) == json.dumps(
        generate_scene(seed, style="corridor")
    )
    sc = scene_from_dict(doc)
    names = [r.name for r in sc.rooms]
    assert names[0] == "hallway" and len(names) >= 5
    x0, _, x1, _ = sc.bounds
    assert x1 - x0 >= 9.0  # a long hall, unlike the 2x2 / 2x3 grids
    nav, gx0, gy0, res = sc.nav_grid(0.17, 1.41)
    _, labels = cv2.connectedComponents(nav.astype(np.uint8), connectivity=8)
    main = 1 + int(np.argmax(np.bincount(labels.ravel())[1:]))
    for room in sc.rooms:  # every room reachable through its door
        cx, cy = room.polygon.mean(axis=0)
        r0, c0 = round((cy - gy0) / res), round((cx - gx0) / res)
        assert (labels[max(0, r0 - 20) : r0 + 21, max(0, c0 - 20) : c0 + 21] == main).any(), room.name
    assert {o.category for o in sc.objects} - {"bed", "sofa", "chair", "plant"}  # more than the basics


def test_unknown_style_is_refused():
    with pytest.raises(ValueError, match="scene style must be one of grid, corridor"):
        generate_scene(1, style="loft")


def test_corridor_rooms_are_never_slivers():
    for seed in range(2000, 2040):
        sc = scene_from_dict(generate_scene(seed, style="corridor"))
        for room in sc.rooms[1:]:
            xs, ys = room.polygon[:, 0], room.polygon[:, 1]
            assert min(xs.max() - xs.min(), ys.max() - ys.min()) >= 2.7 - 1e-6, (seed, room.name)
