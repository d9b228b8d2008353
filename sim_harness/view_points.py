"""Dense view points, as GOAT-Bench's: the navigable positions around an object from which it is seen.

GOAT-Bench lists many view points per goal instance (every navigable position near the object
from which it is visible), so its ``goat_code`` success rule (geodesic < 0.25 m to a view point)
means "stopped where the object is in view". The construction here:

1. candidates: every cell of the scene's navigation grid (``Scene.nav_grid``, 0.05 m) within
   ``within_m`` (1 m) of the object's footprint;
2. line of sight: the 2-D segment from the cell to the footprint's nearest point, or to its
   centre, crosses no wall and no other object at least as tall as the target (a shorter one
   in between leaves the target's top in view of a camera above it);
3. thinning to ``spacing`` (0.25 m): the candidates on the grid's 0.25 m lattice are kept, then
   the others in row order, each only if it is ``spacing`` or more from every kept one. Kept
   points are therefore pairwise >= ``spacing`` apart, and every candidate lies within less
   than ``spacing`` of a kept one (no gap in a narrow strip the lattice misses).

Points are nav-grid cell centres, so a geodesic field built on the same grid has them exactly.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from sim_harness.scene import Prism, Scene

SPACING_M = 0.25
WITHIN_M = 1.0


def nearest_on_footprint(xs: np.ndarray, ys: np.ndarray, p: Prism) -> tuple[np.ndarray, np.ndarray]:
    """The footprint point (oriented rectangle, boundary or inside) nearest to each point."""
    c, s = math.cos(p.yaw), math.sin(p.yaw)
    lx, ly = c * (xs - p.cx) + s * (ys - p.cy), -s * (xs - p.cx) + c * (ys - p.cy)
    qx, qy = np.clip(lx, -p.hx, p.hx), np.clip(ly, -p.hy, p.hy)
    return p.cx + c * qx - s * qy, p.cy + s * qx + c * qy


def segments_cross(ax: np.ndarray, ay: np.ndarray, bx: np.ndarray, by: np.ndarray, p: Prism) -> np.ndarray:
    """Whether each segment a->b touches the prism's footprint (Liang-Barsky clipping in its frame)."""
    c, s = math.cos(p.yaw), math.sin(p.yaw)
    lax, lay = c * (ax - p.cx) + s * (ay - p.cy), -s * (ax - p.cx) + c * (ay - p.cy)
    lbx, lby = c * (bx - p.cx) + s * (by - p.cy), -s * (bx - p.cx) + c * (by - p.cy)
    dx, dy = lbx - lax, lby - lay
    t0, t1 = np.zeros(np.shape(ax)), np.ones(np.shape(ax))
    miss = np.zeros(np.shape(ax), dtype=bool)
    for step, room in ((-dx, lax + p.hx), (dx, p.hx - lax), (-dy, lay + p.hy), (dy, p.hy - lay)):
        # a near-parallel edge gives +-inf (or overflows to it), which the min/max below read rightly
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            t = room / step
        t0 = np.where(step < 0, np.maximum(t0, t), t0)
        t1 = np.where(step > 0, np.minimum(t1, t), t1)
        miss |= (step == 0) & (room < 0)
    return ~miss & (t0 <= t1)


def _blockers(scene: Scene, target: Prism, reach: float) -> list[Prism]:
    """Walls and other objects at least as tall as the target, near enough to cut a sight line."""
    out = []
    for q in scene.walls + [o.prism for o in scene.objects if o.id != target.id]:
        if q.id != 0 and q.z1 < target.z1 - 1e-9:
            continue
        if math.hypot(q.cx - target.cx, q.cy - target.cy) - math.hypot(q.hx, q.hy) <= reach:
            out.append(q)
    return out


def visible_from(scene: Scene, obj_id: int, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Step 2 of the construction: a clear sight line to the nearest footprint point or the centre."""
    p = scene.by_id[obj_id].prism
    xs, ys = np.asarray(xs, dtype=np.float64), np.asarray(ys, dtype=np.float64)
    reach = float(np.max(np.hypot(xs - p.cx, ys - p.cy), initial=0.0))
    nx, ny = nearest_on_footprint(xs, ys, p)
    cx, cy = np.full_like(xs, p.cx), np.full_like(ys, p.cy)
    to_near = np.ones(xs.shape, dtype=bool)
    to_centre = np.ones(xs.shape, dtype=bool)
    for q in _blockers(scene, p, reach):
        to_near &= ~segments_cross(xs, ys, nx, ny, q)
        to_centre &= ~segments_cross(xs, ys, cx, cy, q)
    return to_near | to_centre


def dense_view_points(
    scene: Scene,
    obj_id: int,
    radius: float,
    agent_height: float,
    within_m: float = WITHIN_M,
    spacing: float = SPACING_M,
    allowed: np.ndarray | None = None,
) -> list[tuple[float, float]]:
    """The module's construction for one object: (x, y) map positions, lattice points first.

    ``allowed`` (a mask on the nav grid, e.g. its largest connected component) restricts the
    candidates before thinning, so the coverage guarantee holds within it."""
    nav, x0, y0, res = scene.nav_grid(radius, agent_height)
    step = round(spacing / res)
    if step < 1 or abs(step * res - spacing) > 1e-9:
        raise ValueError(f"view point spacing {spacing} must be a multiple of the grid's {res} m")
    p = scene.by_id[obj_id].prism
    span = math.hypot(p.hx, p.hy) + within_m
    c_lo, c_hi = (
        max(0, math.floor((p.cx - span - x0) / res)),
        min(nav.shape[1], math.ceil((p.cx + span - x0) / res) + 1),
    )
    r_lo, r_hi = (
        max(0, math.floor((p.cy - span - y0) / res)),
        min(nav.shape[0], math.ceil((p.cy + span - y0) / res) + 1),
    )
    if c_lo >= c_hi or r_lo >= r_hi:
        return []
    rr, cc = np.mgrid[r_lo:r_hi, c_lo:c_hi]
    xs, ys = x0 + cc * res, y0 + rr * res
    nx, ny = nearest_on_footprint(xs, ys, p)
    free = nav if allowed is None else nav & allowed
    ok = free[r_lo:r_hi, c_lo:c_hi] & (np.hypot(xs - nx, ys - ny) <= within_m + 1e-9)
    ok[ok] = visible_from(scene, obj_id, xs[ok], ys[ok])
    kept = ok & (rr % step == 0) & (cc % step == 0)
    disc = (np.hypot(*np.mgrid[-step : step + 1, -step : step + 1]) < step).astype(np.uint8)
    covered = cv2.dilate(kept.astype(np.uint8), disc).astype(bool)
    order = [(int(r), int(c)) for r, c in zip(*np.nonzero(kept), strict=True)]
    for r, c in zip(*np.nonzero(ok & ~covered), strict=True):
        if covered[r, c]:
            continue
        order.append((int(r), int(c)))
        win = covered[max(0, r - step) : r + step + 1, max(0, c - step) : c + step + 1]
        d = disc[step - (r - max(0, r - step)) :, step - (c - max(0, c - step)) :][
            : win.shape[0], : win.shape[1]
        ]
        win |= d.astype(bool)
    return [(float(xs[r, c]), float(ys[r, c])) for r, c in order]
