"""TileStore by hand: rectangles, keys and spans at negative coordinates, reads across tile
borders, which tiles a write allocates and stamps, the version clock, exports and the exact
errors of a bad import."""

from __future__ import annotations

import numpy as np
import pytest

from edge.mapping.tiles import Clock, Layer, TileStore, grow, intersect, mask_bounds, union

LAYERS = {"v": Layer(np.float32, 0.5), "b": Layer(np.bool_, False)}
LIMIT = (-8, 8, -8, 8)


def _store(clock=None) -> TileStore:
    return TileStore(4, LAYERS, LIMIT, clock)


def test_rectangles():
    assert union(None, None) is None
    assert union((0, 2, 0, 2), None) == (0, 2, 0, 2) and union(None, (1, 3, 1, 3)) == (1, 3, 1, 3)
    assert union((0, 2, 5, 6), (-3, 1, 1, 9)) == (-3, 2, 1, 9)
    assert intersect((0, 4, 0, 4), (2, 6, -1, 3)) == (2, 4, 0, 3)
    assert intersect((0, 4, 0, 4), (4, 6, 0, 4)) is None  # sharing an edge: no common cell
    assert intersect((0, 4, 0, 4), (0, 4, 4, 6)) is None
    assert intersect((0, 4, 0, 4), (3, 6, 3, 6)) == (3, 4, 3, 4)  # one common cell
    assert grow((0, 2, -1, 3), 2) == (-2, 4, -3, 5)
    mask = np.zeros((4, 5), bool)
    mask[1, 3] = mask[2, 1] = True
    assert mask_bounds(mask, -10, 20) == (-9, -7, 21, 24)
    assert mask_bounds(mask) == (1, 3, 1, 4)
    assert mask_bounds(np.zeros((3, 3), bool), 5, 5) is None


def test_clock_and_tile_side():
    c = Clock()
    assert (c.now, c.tick(), c.tick(), c.now) == (0, 1, 2, 2)
    assert Clock(7).tick() == 8
    assert TileStore(1, LAYERS, LIMIT).tile == 1
    with pytest.raises(ValueError, match=r"^tile side must be >= 1 cell, got 0$"):
        TileStore(0, LAYERS, LIMIT)


def test_keys_and_rects_at_negative_coordinates():
    s = _store()
    assert s.tile_rect((-1, -2)) == (-4, 0, -8, -4)
    assert list(s.keys_over((-5, 3, -1, 1))) == [(-2, -1), (-2, 0), (-1, -1), (-1, 0), (0, -1), (0, 0)]
    assert list(s.keys_over((0, 4, 0, 4))) == [(0, 0)]
    assert list(s.keys_over((-4, 0, 3, 5))) == [(-1, 0), (-1, 1)]
    assert list(s.keys_over((0, 5, 0, 1))) == [(0, 0), (1, 0)]  # row 4 opens tile row 1


def test_a_write_across_four_tiles_reads_back_and_stamps_them_once():
    clock = Clock(10)
    s = _store(clock)
    v = np.arange(16, dtype=np.float32).reshape(4, 4)
    s.write((-2, 2, -2, 2), {"v": v, "b": np.ones((4, 4), bool)})
    assert sorted(s.tiles) == [(-1, -1), (-1, 0), (0, -1), (0, 0)]
    assert s.versions == {k: 11 for k in s.tiles} and s.version == 11 and clock.now == 11
    assert s.tiles[(-1, -1)]["v"][2:, 2:].tolist() == [[0.0, 1.0], [4.0, 5.0]]
    assert s.tiles[(0, 0)]["v"][:2, :2].tolist() == [[10.0, 11.0], [14.0, 15.0]]
    assert s.tiles[(0, 0)]["v"][2, 2] == 0.5  # cells outside the rect keep the fill
    back = s.read((-3, 3, -3, 3))
    assert np.array_equal(back["v"][1:5, 1:5], v) and back["v"][0, 0] == 0.5 and back["v"][5, 5] == 0.5
    assert back["b"].sum() == 16
    assert s.read((-2, 2, -2, 2), ["v"]).keys() == {"v"}
    assert s.bounds() == (-4, 4, -4, 4)
    assert s.nbytes == 4 * (16 * 4 + 16 * 1)


def test_only_tiles_with_a_changed_cell_are_allocated_and_stamped():
    s = _store()
    v = np.full((4, 8), 0.25, np.float32)
    changed = np.zeros((4, 8), bool)
    changed[1, 5] = True  # cell (1, 1): tile (0, 0); the rect also spans tile (0, -1)
    s.write((0, 4, -4, 4), {"v": v, "b": changed}, changed)
    assert sorted(s.tiles) == [(0, 0)] and s.versions == {(0, 0): 1}
    assert s.read((0, 4, 0, 4))["v"].tolist() == [[0.25] * 4] * 4  # the whole tile part is written
    # An existing tile takes the values without a changed cell, but keeps its version.
    s.write(
        (0, 4, 0, 4), {"v": np.zeros((4, 4), np.float32), "b": np.zeros((4, 4), bool)}, np.zeros((4, 4), bool)
    )
    assert s.read((0, 1, 0, 1))["v"][0, 0] == 0.0 and s.versions == {(0, 0): 1} and s.version == 1
    assert s.changed_since(0) == [(0, 0)] and s.changed_since(1) == []


def test_writes_beyond_the_limit_are_dropped():
    s = _store()
    s.write((6, 10, 6, 10), {"v": np.ones((4, 4), np.float32), "b": np.ones((4, 4), bool)})
    assert sorted(s.tiles) == [(1, 1)]
    assert s.read((6, 10, 6, 10))["b"].tolist() == [[True, True, False, False]] * 2 + [[False] * 4] * 2
    s.write((8, 12, 0, 4), {"v": np.ones((4, 4), np.float32), "b": np.ones((4, 4), bool)})
    assert sorted(s.tiles) == [(1, 1)] and s.version == 1  # wholly beyond: nothing, not even a tick


def test_a_write_clipped_by_the_limit_finds_its_changed_tiles():
    s = _store()
    changed = np.zeros((8, 8), bool)
    changed[7, 7] = True  # global (-3, 1): tile (-1, 0); the rect starts 2 rows and cols beyond
    s.write((-10, -2, -6, 2), {"v": np.ones((8, 8), np.float32), "b": changed}, changed)
    assert sorted(s.tiles) == [(-1, 0)] and s.read((-3, -2, 1, 2))["b"][0, 0]
    s2 = _store()
    s2.write((-2, 6, -10, -2), {"v": np.ones((8, 8), np.float32), "b": changed.T}, changed.T)
    assert sorted(s2.tiles) == [(1, -1)] and s2.read((5, 6, -3, -2))["b"][0, 0]  # global (5, -3)


def test_reads_of_an_empty_rect_or_store_are_the_fill():
    s = _store()
    got = s.read((2, 2, 0, 3))
    assert got["v"].shape == (0, 3) and got["v"].dtype == np.float32 and got["b"].dtype == np.bool_
    assert s.read((0, 2, 0, 2))["v"].tolist() == [[0.5, 0.5], [0.5, 0.5]]
    assert s.bounds() is None


def test_clear_drops_every_tile_and_moves_the_clock():
    s = _store()
    s.write((0, 1, 0, 1), {"v": np.zeros((1, 1), np.float32), "b": np.ones((1, 1), bool)})
    s.clear()
    assert s.tiles == {} and s.versions == {} and s.version == 2 and s.changed_since(0) == []


def test_export_and_import_by_hand():
    s = _store()
    s.write((-1, 1, 3, 5), {"v": np.full((2, 2), 2.0, np.float32), "b": np.ones((2, 2), bool)})
    keys, layers = s.export_tiles()
    assert keys.dtype == np.int64 and keys.tolist() == [[-1, 0], [-1, 1], [0, 0], [0, 1]]
    assert layers["v"].shape == (4, 4, 4) and layers["v"][0, 3, 3] == 2.0 and layers["v"][0, 0, 0] == 0.5
    k1, l1 = s.export_tiles([(0, 1), (5, 5)])  # a key without a tile is left out
    assert k1.tolist() == [[0, 1]] and l1["b"].shape == (1, 4, 4)
    k0, l0 = s.export_tiles([])
    assert k0.shape == (0, 2) and l0["v"].shape == (0, 4, 4) and l0["v"].dtype == np.float32
    assert l0["b"].dtype == np.bool_
    clock = Clock(5)
    t = _store(clock)
    t.import_tiles(keys, layers)
    assert sorted(t.tiles) == [(-1, 0), (-1, 1), (0, 0), (0, 1)] and set(t.versions.values()) == {6}
    assert s.bounds() == t.bounds() == (-4, 4, 0, 8)
    assert np.array_equal(t.read((-4, 4, 0, 8))["v"], s.read((-4, 4, 0, 8))["v"])
    layers["v"][:] = 9.0  # the store holds copies
    assert t.read((0, 1, 4, 5))["v"][0, 0] == 2.0
    t.import_tiles(k0, l0)
    assert clock.now == 6  # importing nothing stamps nothing


def test_an_import_names_tiles_by_default():
    with pytest.raises(ValueError, match=r"^tiles: layers \['v'\] do not match \['b', 'v'\]$"):
        _store().import_tiles(np.zeros((0, 2), np.int64), {"v": np.zeros((0, 4, 4), np.float32)})


def _good():
    return np.array([[0, 0]]), {"v": np.zeros((1, 4, 4), np.float32), "b": np.zeros((1, 4, 4), bool)}


@pytest.mark.parametrize(
    ("mangle", "message"),
    [
        (lambda k, lay: (k[:, :1], lay), r"^t: keys must be an \(n, 2\) integer array, got int64 \(1, 1\)$"),
        (lambda k, lay: (k.ravel(), lay), r"^t: keys must be an \(n, 2\) integer array, got int64 \(2,\)$"),
        (
            lambda k, lay: (k.astype(np.float64), lay),
            r"^t: keys must be an \(n, 2\) integer array, got float64 \(1, 2\)$",
        ),
        (lambda k, lay: (k, {"v": lay["v"]}), r"^t: layers \['v'\] do not match \['b', 'v'\]$"),
        (
            lambda k, lay: (k, {**lay, "v": lay["v"][:, :3]}),
            r"^t: layer 'v' has shape \(1, 3, 4\), expected \(1, 4, 4\)$",
        ),
        (
            lambda k, lay: (k, {**lay, "v": lay["v"].astype(np.float64)}),
            r"^t: layer 'v' has dtype float64, expected float32$",
        ),
        (
            lambda k, lay: (k, {**lay, "v": np.full((1, 4, 4), np.inf, np.float32)}),
            r"^t: layer 'v' holds NaN or infinite values$",
        ),
        (lambda k, lay: (k + 2, lay), r"^t: tile \(2, 2\) lies beyond the map's hard limit$"),
        (lambda k, lay: (k - 3, lay), r"^t: tile \(-3, -3\) lies beyond the map's hard limit$"),
    ],
)
def test_a_bad_import_is_named_and_changes_nothing(mangle, message):
    s = _store()
    keys, layers = mangle(*_good())
    with pytest.raises(ValueError, match=message):
        s.import_tiles(keys, layers, "t")
    assert s.tiles == {} and s.version == 0


def test_tiles_at_the_edge_of_the_limit_import():
    s = _store()
    keys = np.array([[1, -2], [-2, 1]])
    s.import_tiles(keys, {"v": np.zeros((2, 4, 4), np.float32), "b": np.ones((2, 4, 4), bool)})
    assert sorted(s.tiles) == [(-2, 1), (1, -2)] and s.bounds() == (-8, 8, -8, 8)
