"""The scene generator: the bundled set and the earlier held-out sets are exactly what the generator
makes at off-room 0 with sparse view points (so a refactor cannot drift them), the held-out
corridor style is a different, valid, connected apartment, and ``--off-room`` moves its share."""

from __future__ import annotations

import gzip
import hashlib
import json
import math

import cv2
import numpy as np
import pytest

from sim_harness import cli
from sim_harness.furnishing import off_room_order, typical_rooms
from sim_harness.generator import STYLE_PRIORS, STYLES, VIEW_POINTS, generate_episodes, generate_scene
from sim_harness.paths import BUNDLED_EPISODES, BUNDLED_SCENES
from sim_harness.scene import scene_from_dict


def _bytes(doc: dict) -> bytes:
    return json.dumps(doc, separators=(",", ":")).encode()


def test_bundled_scenes_are_the_generators_output():
    for k in range(10):
        made = _bytes(generate_scene(k, off_room=0.0))
        assert made == gzip.decompress((BUNDLED_SCENES / f"apt_{k:04d}.scene.json.gz").read_bytes()), k


def test_bundled_episodes_are_the_generators_output():
    doc = generate_scene(0, off_room=0.0)
    made = _bytes(generate_episodes(doc, 0, 3, view_points="sparse"))
    assert made == gzip.decompress((BUNDLED_EPISODES.parent / "content" / "apt_0000.json.gz").read_bytes())


# sha256 of the JSON the generator wrote before --off-room and dense view points existed (at c1505aa)
EARLIER = {
    ("grid", 3000): (
        "1205623a19ee4e4bc6b1c93af24412103ad40ec5eb4e68bb3c0ff4784e4238c9",
        "7d08e28d343869fa4d9cc76c284dffa09825cee0f089e044d3f9fc897f914e83",
    ),
    ("corridor", 4000): (
        "5781f537f583b7010ba8cb1ffb0cd09177fe48008881cf972aed8ace20e974a7",
        "31a71386d89ef52cf74c8184c4a605f09a6f4f4233faaf1a96a051b23b4df78d",
    ),
}


@pytest.mark.parametrize(("style", "seed"), list(EARLIER))
def test_held_out_sets_at_off_room_0_are_unchanged(style, seed):
    doc = generate_scene(seed, style=style, off_room=0.0)
    content = generate_episodes(doc, seed, 2, view_points="sparse")
    assert (hashlib.sha256(_bytes(doc)).hexdigest(), hashlib.sha256(_bytes(content)).hexdigest()) == EARLIER[
        (style, seed)
    ]
    assert _bytes(generate_scene(seed, style=style)) != _bytes(doc)  # the default share moves things


def _room_of(sc, x: float, y: float) -> str:
    for r in sc.rooms:
        xs, ys = r.polygon[:, 0], r.polygon[:, 1]
        if xs.min() <= x <= xs.max() and ys.min() <= y <= ys.max():
            return r.name
    raise AssertionError(f"({x}, {y}) is in no room")


def _off_room(style: str, seeds, share: float) -> tuple[int, int]:
    """(objects, objects in a room whose type's priors do not list their category), measured
    from the scenes' room polygons; each description names the room the object is in."""
    typical = typical_rooms(STYLE_PRIORS[style])
    n = k = 0
    for seed in seeds:
        sc = scene_from_dict(generate_scene(seed, style=style, off_room=share))
        for o in sc.objects:
            room = _room_of(sc, *o.xy)
            assert f" in the {room}, " in o.description, o.description
            n, k = n + 1, k + (room not in typical[o.category])
    return n, k


@pytest.mark.parametrize(
    ("style", "seeds"),
    [("grid", range(5000, 5060)), ("corridor", range(6000, 6030)), ("office", range(7000, 7008))],
)
def test_off_room_share_is_within_binomial_bounds(style, seeds):
    n, k = _off_room(style, seeds, 0.15)
    assert n >= 500
    assert abs(k - 0.15 * n) <= 3 * math.sqrt(n * 0.15 * 0.85), (k, n)
    n0, k0 = _off_room(style, seeds[:10], 0.0)
    assert n0 > 0 and k0 == 0


def test_a_stray_goes_to_an_atypical_type_first_uniformly_by_type():
    """Kitchen, two bedrooms, a hallway; a stove is typical only of kitchens. Its candidates are
    rooms 1, 2 and 3, never its own; the first is a bedroom half the time (by type), not the two
    thirds a uniform draw over rooms would give."""
    types = ["kitchen", "bedroom", "bedroom", "hallway"]
    typical = {"stove": {"kitchen"}, "plant": set(types)}
    orders = [off_room_order(np.random.default_rng(s), "stove", 0, types, typical) for s in range(2000)]
    assert all(sorted(o) == [1, 2, 3] for o in orders)
    bedroom_first = np.mean([types[o[0]] == "bedroom" for o in orders])
    assert abs(bedroom_first - 0.5) <= 3 * math.sqrt(0.25 / 2000)
    assert off_room_order(np.random.default_rng(0), "plant", 0, types, typical) == []


def test_off_room_share_out_of_range_is_refused(tmp_path, capsys):
    with pytest.raises(ValueError, match=r"^off-room share must be in \[0, 1\], got 1.5$"):
        generate_scene(1, off_room=1.5)
    assert cli.main(["generate", "--out", str(tmp_path), "--scenes", "1", "--off-room", "-0.1"]) == 2
    assert capsys.readouterr().err.strip() == "sim_harness: --off-room must be in [0, 1], got -0.1"
    with pytest.raises(ValueError, match=r"^view points must be one of dense, sparse, got 'all'$"):
        generate_episodes(generate_scene(1), 1, 1, view_points="all")


def test_cli_knows_the_generators_styles_and_view_points():
    assert (cli.STYLES, cli.VIEW_POINTS) == (STYLES, VIEW_POINTS)
    args = cli.build_parser().parse_args(["generate", "--out", "x"])
    assert (args.style, args.off_room, args.view_points) == ("grid", 0.15, "dense")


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
    with pytest.raises(ValueError, match=r"^scene style must be one of grid, corridor, office, got 'loft'$"):
        generate_scene(1, style="loft")


def test_corridor_rooms_are_never_slivers():
    for seed in range(2000, 2040):
        sc = scene_from_dict(generate_scene(seed, style="corridor"))
        for room in sc.rooms[1:]:
            xs, ys = room.polygon[:, 0], room.polygon[:, 1]
            assert min(xs.max() - xs.min(), ys.max() - ys.min()) >= 2.7 - 1e-6, (seed, room.name)
