"""The ``office`` scene style: 4-6 x 4-5 cells over about 25 x 20 m, office room types, the
perception's categories, and every object reachable from every start of its episodes."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sim_harness.frames import hab_to_map_xy
from sim_harness.gen_office import PRIORS_OFFICE
from sim_harness.generator import generate_episodes, generate_scene
from sim_harness.scene import scene_from_dict
from sim_harness.semantics import vocabulary

R, H = 0.17, 1.41
NEW_CATEGORIES = {"whiteboard", "water dispenser"}  # named plainly; the perception tables lack them


@pytest.mark.parametrize("seed", range(7100, 7112))
def test_office_floor_shape_and_rooms(seed):
    doc = generate_scene(seed, style="office")
    assert doc["name"] == f"ofc_{seed:04d}" and json.dumps(doc) == json.dumps(
        generate_scene(seed, style="office")
    )
    sc = scene_from_dict(doc)
    xs = sorted({round(float(v), 3) for r in sc.rooms for v in r.polygon[:, 0]})
    ys = sorted({round(float(v), 3) for r in sc.rooms for v in r.polygon[:, 1]})
    n_cols, n_rows = len(xs) - 1, len(ys) - 1
    assert 4 <= n_cols <= 6 and 4 <= n_rows <= 5 and len(sc.rooms) == n_cols * n_rows
    x0, y0, x1, y1 = sc.bounds
    assert 23.0 <= x1 - x0 <= 27.0 and 18.5 <= y1 - y0 <= 21.5
    names = [r.name for r in sc.rooms]
    assert names.count("hallway") == n_cols + n_rows - 1  # one corridor row and one column
    assert {"office", "meeting room", "kitchenette", "bathroom", "storage", "printer room"} <= set(names)
    assert names.count("office") >= len(names) - (n_cols + n_rows - 1) - 8
    for r in sc.rooms:
        w, h = np.ptp(r.polygon[:, 0]), np.ptp(r.polygon[:, 1])
        assert min(w, h) >= (1.8 if r.name == "hallway" else 3.0) - 1e-6, (r.name, w, h)


def test_office_categories_are_the_perceptions_or_named_plainly():
    cats = {i.category for items in PRIORS_OFFICE.values() for i in items}
    assert cats - set(vocabulary()) == NEW_CATEGORIES
    made = {o["category"] for s in range(7100, 7104) for o in generate_scene(s, style="office")["objects"]}
    assert made <= cats and len(made) >= 20


@pytest.mark.parametrize("seed", [7200, 7201])
def test_every_office_object_is_reachable_from_every_start(seed):
    doc = generate_scene(seed, style="office")
    content = generate_episodes(doc, seed, 3)
    sc = scene_from_dict(doc)
    goals = [g for insts in content["goals"].values() for g in insts]
    assert len(goals) == len(doc["objects"]) >= 60  # none left out for want of a reachable view point
    starts = [hab_to_map_xy(e["start_position"][0], e["start_position"][2]) for e in content["episodes"]]
    for x, y in starts:  # a geodesic field from the start, finite at one of each goal's view points
        field = sc.geodesic_field([(x, y)], R, H)
        for g in goals:
            vps = [
                hab_to_map_xy(v["agent_state"]["position"][0], v["agent_state"]["position"][2])
                for v in g["view_points"]
            ]
            assert any(math.isfinite(sc.sample_field(field, vx, vy)) for vx, vy in vps), g["object_id"]
