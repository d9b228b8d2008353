"""Occupancy and value-map cells worked by hand on a coarse lattice (0.5 m cells, 4-cell tiles, a
hard limit of +-8 cells): the footprint disk off-centre and at the limit, the cells ahead, the
default fusion rectangle, the published values at their edges, the shared version clock and the
value map's float64 arithmetic on float32 layers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import level_cfg
from hypothesis import given
from hypothesis import strategies as st

from edge.geometry.grid import GridSpec
from edge.geometry.transforms import Pose2D
from edge.mapping.frame import MapGeometry
from edge.mapping.occupancy import (
    OccupancyGrid,
    OccupancyWindow,
    cells_ahead,
    cells_swept,
    fuse_occupancy,
    fuse_occupancy_windows,
    ros_occupancy_values,
)
from edge.mapping.tiles import Clock
from edge.mapping.value_map import ValueMap, fuse, fuse_posteriors, observation_variance, ucb

CFG = level_cfg()
LATTICE = GridSpec.lattice(0.5)
GEOMETRY = MapGeometry(LATTICE, 4, (-8, 8, -8, 8))


def _occ(clock=None) -> OccupancyGrid:
    return OccupancyGrid(GEOMETRY, CFG.occupancy, clock)


def _visited(occ: OccupancyGrid) -> set[tuple[int, int]]:
    win = occ.window((-10, 10, -10, 10))
    return {(int(r) - 10, int(c) - 10) for r, c in np.argwhere(win.visited)}


def _cells(rows, cols) -> set[tuple[int, int]]:
    return set(zip(np.asarray(rows).tolist(), np.asarray(cols).tolist(), strict=True))


# --- the footprint -------------------------------------------------------------------------


def test_footprint_on_a_cell_centre_is_the_plus_of_cells_at_exactly_the_radius():
    occ = _occ()
    occ.mark_visited(Pose2D(0.25, 0.25, 0.0), 0.5)  # neighbours' centres exactly 0.5 m away: inside
    assert _visited(occ) == {(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)}
    assert occ.bounds == (-1, 2, -1, 2)
    # Only tiles holding a newly visited cell are allocated: not (-1, -1), which holds only the
    # square's corner cell (-1, -1).
    assert sorted(occ.store.tiles) == [(-1, 0), (0, -1), (0, 0)]


def test_footprint_off_centre_by_hand():
    occ = _occ()
    # Robot at (0.35, 0.2) in cell (0, 0). Centre offsets dx in {-0.6, -0.1, 0.4} (cols -1..1),
    # dy in {-0.45, 0.05, 0.55} (rows -1..1); inside 0.5 m: (-1, 0) 0.2125, (0, 0) 0.0125, (0, 1) 0.1625.
    occ.mark_visited(Pose2D(0.35, 0.2, 0.0), 0.5)
    assert _visited(occ) == {(-1, 0), (0, 0), (0, 1)}
    assert occ.bounds == (-1, 1, 0, 2)


def test_a_second_footprint_keeps_the_first():
    occ = _occ()
    occ.mark_visited(Pose2D(0.25, 0.25, 0.0), 0.5)
    occ.mark_visited(Pose2D(0.75, 0.25, 0.0), 0.5)  # one cell east: its square holds (+-1, 0)
    assert _visited(occ) == {(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (-1, 1), (0, 2)}
    assert occ.bounds == (-1, 2, -1, 3)


def test_a_footprint_at_the_corner_of_the_limit_keeps_only_cells_inside():
    occ = _occ()
    occ.mark_visited(Pose2D(3.75, 3.75, 0.0), 0.5)  # cell (7, 7); (8, 7) and (7, 8) lie beyond
    assert _visited(occ) == {(7, 7), (6, 7), (7, 6)}
    occ = _occ()
    occ.mark_visited(Pose2D(3.75, 0.25, 0.0), 0.5)  # cell (0, 7): only (0, 8) lies beyond
    assert _visited(occ) == {(0, 7), (1, 7), (-1, 7), (0, 6)}


def test_a_zero_radius_marks_the_robots_own_cell():
    occ = _occ()
    occ.mark_visited(Pose2D(1.25, -0.75, 0.0), 0.0)
    assert _visited(occ) == {(-2, 2)}


# --- cells ahead ---------------------------------------------------------------------------


def test_cells_ahead_facing_east_by_hand():
    # Samples every 0.25 m: ahead 0.5, 0.75, 1.0 -> x 0.6, 0.85, 1.1 (cols 1, 2); to the side
    # -0.5 .. 0.5 -> y -0.4 .. 0.6 (rows -1, 0, 1). Both ends are included.
    rows, cols = cells_ahead(LATTICE, Pose2D(0.1, 0.1, 0.0), 0.5, 0.5, 0.5)
    assert _cells(rows, cols) == {(r, c) for r in (-1, 0, 1) for c in (1, 2)}
    assert rows.size == cols.size == 15


def test_cells_ahead_facing_north_by_hand():
    # yaw 90 deg: ahead is +y (rows 1, 2), the side is -x (x 0.6 .. -0.4: cols -1, 0, 1).
    rows, cols = cells_ahead(LATTICE, Pose2D(0.1, 0.1, math.pi / 2), 0.5, 0.5, 0.5)
    assert _cells(rows, cols) == {(r, c) for r in (1, 2) for c in (-1, 0, 1)}


def test_cells_ahead_are_clipped_to_a_window():
    window = LATTICE.window(-1, 1, 0, 2)  # global rows -1..0, cols 0..1
    rows, cols = cells_ahead(window, Pose2D(0.1, 0.1, 0.0), 0.5, 0.5, 0.5)
    assert _cells(rows, cols) == {(0, 1), (1, 1)}  # global (-1, 1) and (0, 1), as window cells
    empty = LATTICE.window(0, 0, -10, 10)  # no rows: holds no cell at all
    assert cells_ahead(empty, Pose2D(0.1, 0.1, 0.0), 0.5, 0.5, 0.5)[0].size == 0


# --- cells swept ---------------------------------------------------------------------------


def test_cells_swept_along_a_segment_by_hand():
    # From the centre of cell (0, 0) to that of (0, 2), radius 0.6: the three cells on the way
    # and their neighbours above and below (0.5 away), one more at each end (0.5 beyond it), not
    # the diagonals past the ends (0.71).
    rows, cols = cells_swept(LATTICE, 0.25, 0.25, 1.25, 0.25, 0.6)
    assert _cells(rows, cols) == {(r, c) for r in (-1, 0, 1) for c in (0, 1, 2)} | {(0, -1), (0, 3)}
    rows, cols = cells_swept(LATTICE, 0.25, 0.25, 0.25, 0.25, 0.6)  # ends coincide: a disk
    assert _cells(rows, cols) == {(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)}


def _segment_distance(px, py, x0, y0, x1, y1):
    """Point to segment, the other way round: perpendicular foot if it falls inside, else an end."""
    lx, ly = x1 - x0, y1 - y0
    length = math.hypot(lx, ly)
    ends = min(math.hypot(px - x0, py - y0), math.hypot(px - x1, py - y1))
    if length == 0.0:
        return ends
    along = ((px - x0) * lx + (py - y0) * ly) / length
    if 0.0 <= along <= length:
        return abs((px - x0) * ly - (py - y0) * lx) / length
    return ends


@given(
    ends=st.lists(st.floats(-3, 3), min_size=4, max_size=4),
    radius=st.floats(0.0, 1.5),
)
def test_cells_swept_are_exactly_the_cells_within_the_radius_of_the_segment(ends, radius):
    x0, y0, x1, y1 = ends

    def distance(cell):
        return _segment_distance((cell[1] + 0.5) * 0.5, (cell[0] + 0.5) * 0.5, x0, y0, x1, y1)

    # A centre on the boundary is in or out by rounding: either answer is right.
    clear = {(r, c) for r in range(-12, 12) for c in range(-12, 12) if abs(distance((r, c)) - radius) >= 1e-9}
    got = _cells(*cells_swept(LATTICE, x0, y0, x1, y1, radius))
    assert got & clear == {cell for cell in clear if distance(cell) < radius}
    assert all(distance(cell) <= radius + 1e-9 for cell in got)


# --- fusion and publishing -----------------------------------------------------------------


def _window(logodds, explored, visited, grid=None) -> OccupancyWindow:
    grid = grid or LATTICE.window(0, 1, 0, 3)
    return OccupancyWindow(
        grid, np.array([logodds], np.float32), np.array([explored]), np.array([visited]), 0.5
    )


def test_fusing_windows_by_hand():
    a = _window([0.7, -0.2, 0.0], [True, True, False], [True, False, False])
    b = _window([-0.4, 1.4, -0.2], [True, True, True], [False, False, True])
    fused = fuse_occupancy_windows([a, b])
    assert fused.logodds.dtype == np.float32
    assert fused.logodds.tolist() == [[pytest.approx(0.7), pytest.approx(1.4), pytest.approx(-0.2)]]
    assert fused.visited.tolist() == [[True, False, True]] and fused.explored.all()
    assert fused.obstacle_mask().tolist() == [[True, True, False]]
    assert fused.trinary().tolist() == [[1, 1, 0]] and fused.trinary().dtype == np.int8
    other = _window([0.0] * 3, [False] * 3, [False] * 3, LATTICE.window(1, 2, 0, 3))
    for windows in ([a, other], [other, a], [a, b, other]):
        with pytest.raises(ValueError, match="cannot fuse occupancy windows of different geometry"):
            fuse_occupancy_windows(windows)


def test_a_cell_at_the_occupied_threshold_is_an_obstacle():
    w = _window([0.5, 0.49, 0.5], [True, True, False], [False] * 3)
    assert w.obstacle_mask().tolist() == [[True, False, False]]
    assert w.trinary().tolist() == [[1, 0, -1]]


def test_fusion_defaults_to_both_explored_boxes():
    a, b = _occ(), _occ()
    assert fuse_occupancy(a, b).grid.shape == (0, 0)  # nothing mapped: an empty window
    a.mark_visited(Pose2D(0.25, 0.25, 0.0), 0.5)  # bounds (-1, 2, -1, 2)
    assert fuse_occupancy(a, b).grid.bounds == (-1, 2, -1, 2)
    assert fuse_occupancy(b, a).grid.bounds == (-1, 2, -1, 2)
    b.mark_visited(Pose2D(2.25, -1.25, 0.0), 0.5)  # cell (-3, 4): bounds (-4, -1, 3, 6)
    fused = fuse_occupancy(a, b)
    assert fused.grid.bounds == (-4, 2, -1, 6)
    assert int(fused.visited.sum()) == 10


def test_published_values_at_their_edges():
    logodds = np.array([[3.0, 1.4999, 1.5, -3.0, 6.0, 0.0]], np.float32)
    explored = np.array([[True, True, True, True, True, False]])
    out = ros_occupancy_values(logodds, explored, 1.5)
    # At or above the threshold 100; below it 100 sigmoid: 81.75 -> 82, 4.74 -> 5. Under a threshold
    # of 10: 95.26 -> 95, and 99.75, which rounds to 100, is capped at 99.
    assert out.dtype == np.int8
    assert out.tolist() == [[100, 82, 100, 5, 100, -1]]
    assert ros_occupancy_values(logodds, explored, 10.0).tolist() == [[95, 82, 82, 5, 99, -1]]


def test_layers_share_the_maps_version_clock():
    clock = Clock()
    occ = _occ(clock)
    vm = ValueMap(GEOMETRY, CFG.bvm, clock)
    occ.mark_visited(Pose2D(0.25, 0.25, 0.0), 0.5)
    vm.observe((0, 1, 0, 1), np.ones((1, 1), bool), 1.0, 0.25)
    assert clock.now == 2 and occ.store.version == vm.store.version == 2
    assert occ.store.versions == {(-1, 0): 1, (0, -1): 1, (0, 0): 1} and vm.store.versions == {(0, 0): 2}


# --- the value map -------------------------------------------------------------------------

F32 = np.float32([0.1, 0.3, 0.7])


def test_value_map_arithmetic_is_float64_on_float32_layers():
    mu, var = fuse(F32, F32, np.float32(0.6), np.float32(0.3))
    assert mu.dtype == var.dtype == np.float64
    v = F32.astype(np.float64)
    assert var.tolist() == (v * 0.30000001192092896 / (v + 0.30000001192092896)).tolist()
    got = observation_variance(F32, 0.25)
    assert got.dtype == np.float64 and got.tolist() == [1.0 - v[0], 1.0 - v[1], 1.0 - v[2]]
    # sqrt of the float32 variance taken in float64
    assert ucb(F32, F32, 1.7).tolist() == [float(x) + 1.7 * math.sqrt(float(x)) for x in F32]


def test_observation_variance_is_at_most_one():
    assert observation_variance(np.array([-0.5, 0.0, 0.5, 1.0]), 0.25).tolist() == [1.0, 1.0, 0.5, 0.25]


def test_one_posterior_fuses_to_itself_in_float64():
    mu, var = F32, np.float32([0.3, 0.2, 0.45])
    got_mu, got_var = fuse_posteriors([(mu, var)], 0.5, 0.5)
    assert got_var == pytest.approx(var.astype(np.float64), rel=1e-12)
    assert got_mu == pytest.approx(mu.astype(np.float64), rel=1e-12)
    with pytest.raises(ValueError, match=r"^fuse_posteriors needs at least one map$"):
        fuse_posteriors([], 0.5, 0.5)


def test_value_map_ucb_uses_the_configured_beta_unless_given():
    vm = ValueMap(GEOMETRY, CFG.bvm)
    vm.observe((0, 1, 0, 2), np.array([[True, False]]), 1.0, 0.25)  # (5/6, 1/6) beside the prior
    mu = np.float32([5 / 6, 0.5])
    sd = np.sqrt(np.float32([1 / 6, 0.5]).astype(np.float64))
    assert vm.ucb((0, 1, 0, 2))[0] == pytest.approx(mu + CFG.bvm.beta * sd, rel=1e-6)
    assert vm.ucb((0, 1, 0, 2), beta=0.0)[0] == pytest.approx(mu, rel=1e-6)
    assert vm.ucb((0, 1, 0, 2), beta=2.0)[0] == pytest.approx(mu + 2.0 * sd, rel=1e-6)


def test_observations_in_one_pass_keep_each_others_changes():
    vm = ValueMap(GEOMETRY, CFG.bvm)
    # The first touches only column 4 (tile (0, 1)); the second's rect covers it but not its mask.
    vm.observe_many(
        [
            ((0, 1, 4, 5), np.array([[True]]), 1.0, 0.25),
            ((0, 1, 3, 5), np.array([[True, False]]), 0.0, 0.25),
        ]
    )
    mu, var = vm.window((0, 1, 3, 5))
    assert mu.tolist() == [[pytest.approx(1 / 6), pytest.approx(5 / 6)]]
    assert var.tolist() == [[pytest.approx(1 / 6), pytest.approx(1 / 6)]]
    assert sorted(vm.store.tiles) == [(0, 0), (0, 1)]
