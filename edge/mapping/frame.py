"""One depth frame projected once, shared by the occupancy grid, the value map and the GoalProjector.

The expensive per-pixel work happens here, against tables computed once per camera: every strided
pixel's base_link ray, its horizontal length per metre of depth, its height slope and its azimuth
bin (and the pixels sorted by bin, so per-bin minima are one ``reduceat``). Per frame that leaves
a few float32 multiply-adds per pixel and no trigonometry; lattice cells are computed only for
obstacle pixels (and, on demand, for a detection's pixels).

Visibility is a polar model: pixels are binned by the azimuth of their ray (bins uniform in
tan(azimuth), one per image column), each bin is free up to its nearest obstacle (or its farthest
floor/no-return ray), and a cell is visible when its centre lies inside some bin no farther than
that bin's free range. A cell's bin follows from the ratio of its lateral to forward offset in the
camera frame (a division, no arctan), and its cone confidence is its bin's, from a table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from edge.config.schema import EdgeConfig
from edge.geometry.grid import GridSpec
from edge.geometry.intrinsics import Intrinsics
from edge.geometry.transforms import CameraMount, Pose2D, camera_world_pose, pixel_rays
from edge.mapping.tiles import Rect, intersect, union


@dataclass(frozen=True)
class MapGeometry:
    """The lattice every layer is indexed on, the tile size, and the hard limit (lattice rect)."""

    lattice: GridSpec
    tile: int
    limit: Rect

    @classmethod
    def from_config(cls, map_cfg) -> MapGeometry:
        res = map_cfg.resolution_m
        n = max(1, round(map_cfg.max_extent_m / 2 / res))
        return cls(GridSpec.lattice(res), map_cfg.tile_cells, (-n, n, -n, n))

    def inside(self, row, col) -> np.ndarray:
        """Lattice cells within the hard limit."""
        r0, r1, c0, c1 = self.limit
        row, col = np.asarray(row), np.asarray(col)
        return (row >= r0) & (row < r1) & (col >= c0) & (col < c1)

    def window(self, rect: Rect) -> GridSpec:
        return self.lattice.window(*rect)


@dataclass(frozen=True)
class ProjectedFrame:
    """Everything the map layers need from one frame, in lattice cells of the map frame.

    Per-pixel arrays cover the whole strided image (flat pixel index); ``depth`` is that image.
    """

    pose: Pose2D
    camera_xy: tuple[float, float]
    depth: np.ndarray  # float32, the strided depth image the pixels index into
    z: np.ndarray  # float32 per pixel: depth (no-return rays clamped to max depth); see ``used``
    used: np.ndarray  # the pixel entered the map (a hit, or a no-return ray)
    is_hit: np.ndarray  # real return within range (not a clamped no-return ray)
    is_obstacle: np.ndarray  # hit, within range, in the obstacle band, inside the hard limit
    obstacle_rows: np.ndarray  # lattice cells of the obstacle pixels
    obstacle_cols: np.ndarray
    # Visibility window: lattice rect (r0, r1, c0, c1); empty when nothing was visible.
    window: tuple[int, int, int, int]
    visible: np.ndarray  # bool, window-shaped
    cone_conf: np.ndarray  # float32, window-shaped, 0 outside the view
    _projector: FrameProjector | None = None

    @property
    def obstacle_cells(self) -> tuple[np.ndarray, np.ndarray]:
        return self.obstacle_rows, self.obstacle_cols

    @property
    def n_projected(self) -> int:
        """Pixels that entered the map (hits and clamped no-return rays)."""
        return int(np.count_nonzero(self.used))

    def cells(self, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lattice (row, col) of the map-frame points of the given flat pixel indices (obstacle
        pixels' cells were computed already: a detection's pixels mostly are)."""
        slot = self._obstacle_slot[pixels]
        known = slot >= 0
        rows = np.empty(pixels.size, dtype=np.int64)
        cols = np.empty(pixels.size, dtype=np.int64)
        rows[known] = self.obstacle_rows[slot[known]]
        cols[known] = self.obstacle_cols[slot[known]]
        rest = pixels[~known]
        if rest.size:
            rows[~known], cols[~known] = self._projector.pixel_cells(rest, self.z[rest], self.pose)
        return rows, cols

    @cached_property
    def _obstacle_slot(self) -> np.ndarray:
        slot = np.full(self.z.size, -1, dtype=np.int64)
        slot[np.flatnonzero(self.is_obstacle)] = np.arange(self.obstacle_rows.size)
        return slot

    @cached_property
    def view(self) -> tuple[Rect, np.ndarray, np.ndarray] | None:
        """What this frame observed, on one lattice rect: (rect, free-in-view mask, obstacle
        mask); None when it observed nothing. Computed once, shared by every layer."""
        orow, ocol = self.obstacle_rows, self.obstacle_cols
        rect = self.window if self.visible.size else None
        if orow.size:
            box = (int(orow.min()), int(orow.max()) + 1, int(ocol.min()), int(ocol.max()) + 1)
            rect = box if rect is None else union(rect, box)
        if rect is None:
            return None
        r0, r1, c0, c1 = rect
        seen = np.zeros((r1 - r0, c1 - c0), dtype=bool)
        if self.visible.size:
            wr0, wr1, wc0, wc1 = self.window
            seen[wr0 - r0 : wr1 - r0, wc0 - c0 : wc1 - c0] = self.visible
        obst = np.zeros_like(seen)
        obst.ravel()[(orow - r0) * (c1 - c0) + (ocol - c0)] = True
        return rect, seen, obst


def cone_confidence(theta: np.ndarray, half_fov: float) -> np.ndarray:
    """cos^2 fall-off from 1 on the optical axis to 0 at the FOV edge (VLFM's cone); 0 outside."""
    x = np.clip(np.abs(theta) / half_fov, 0.0, 1.0)
    return np.cos(x * (math.pi / 2.0)) ** 2


def _segment_reduce(ufunc, values: np.ndarray, starts: np.ndarray, nonempty: np.ndarray, identity):
    out = np.full(starts.size, identity, dtype=values.dtype)
    if values.size:
        out[nonempty] = ufunc.reduceat(values, starts[nonempty])
    return out


class FrameProjector:
    """Precomputed per-pixel geometry for one camera; ``project`` is pure given these tables."""

    def __init__(self, cfg: EdgeConfig, intrinsics: Intrinsics | None = None):
        cam = cfg.camera
        full = intrinsics or intrinsics_from_config(cfg)
        self.geometry = MapGeometry.from_config(cfg.map)
        self.grid = self.geometry.lattice
        self.stride = cam.depth_downsample
        self.intr = full.downsampled(self.stride)
        self.full_shape = (full.height, full.width)
        self.mount = CameraMount.from_config(cam)
        self.min_depth = cam.min_depth_m
        self.max_depth = cam.max_depth_m
        occ = cfg.occupancy
        self.z_lo, self.z_hi = occ.obstacle_min_height_m, occ.obstacle_max_height_m
        self.max_range = min(cam.max_depth_m, occ.vision_range_cells * self.grid.resolution)

        rays = pixel_rays(self.intr).reshape(-1, 3)
        dirs = rays @ self.mount.rotation().T  # base_link direction per pixel, scaled by depth
        offset = self.mount.translation()
        self.dir_x = dirs[:, 0].astype(np.float32)
        self.dir_y = dirs[:, 1].astype(np.float32)
        self.off_x, self.off_y = float(offset[0]), float(offset[1])
        self.hnorm = np.hypot(dirs[:, 0], dirs[:, 1]).astype(np.float32)  # horizontal metres per metre
        self.dz = dirs[:, 2].astype(np.float32)
        self.height0 = np.float32(offset[2])
        az = np.arctan2(dirs[:, 1], dirs[:, 0])
        # Bins are uniform in tan(azimuth), one per image column: for a level camera a column's
        # rays share one azimuth exactly, and bin k's centre is column k's ray.
        tan_az = np.tan(az)
        # The span comes from the row through the principal point: under pitch, rays far below
        # it fan out wider (and near-vertical ones arbitrarily wide), so they are clipped in.
        centre_row = tan_az.reshape(self.intr.height, self.intr.width)[
            int(np.clip(round(self.intr.cy), 0, self.intr.height - 1))
        ]
        t_min, t_max = float(centre_row.min()), float(centre_row.max())
        self.n_bins = self.intr.width
        self.bin_width = (t_max - t_min) / max(self.n_bins - 1, 1)
        self.t_lo = t_min - 0.5 * self.bin_width
        self.pixel_bin = np.clip(
            np.floor((tan_az - self.t_lo) / self.bin_width).astype(np.int64), 0, self.n_bins - 1
        )
        self.half_fov = float(max(abs(np.arctan(t_min)), abs(np.arctan(t_max))))
        # Pixels sorted by bin: per-bin minima and maxima are one reduceat each.
        self.bin_order = np.argsort(self.pixel_bin, kind="stable")
        sorted_bins = self.pixel_bin[self.bin_order]
        self.bin_starts = np.searchsorted(sorted_bins, np.arange(self.n_bins))
        self.bin_nonempty = np.bincount(self.pixel_bin, minlength=self.n_bins) > 0
        # A level camera's bins are exactly its image columns (right to left): per-bin reductions
        # are column reductions of the image, with no gather at all.
        per_column = self.pixel_bin.reshape(self.intr.height, self.intr.width)
        self.column_bins = None
        if (per_column == per_column[0]).all() and np.array_equal(
            np.sort(per_column[0]), np.arange(self.n_bins)
        ):
            self.column_bins = per_column[0].copy()
        centres = np.arctan(self.t_lo + (np.arange(self.n_bins) + 0.5) * self.bin_width)
        self.bin_cos, self.bin_sin = np.cos(centres), np.sin(centres)
        self.bin_conf = cone_confidence(centres, self.half_fov).astype(np.float32)
        self._conf_padded = np.concatenate(([0.0], self.bin_conf, [0.0])).astype(np.float32)

    def strided(self, image: np.ndarray) -> np.ndarray:
        """Apply the depth stride to a full-resolution image (depth or a detection mask)."""
        if image.shape[:2] != self.full_shape:
            raise ValueError(
                f"image shape {image.shape[:2]} does not match the camera's {self.full_shape[0]}x"
                f"{self.full_shape[1]} (camera.height x camera.width)"
            )
        return image[:: self.stride, :: self.stride] if self.stride > 1 else image

    def pixel_cells(self, pixels: np.ndarray, z: np.ndarray, pose: Pose2D) -> tuple[np.ndarray, np.ndarray]:
        """Lattice cells of pixels at depth ``z``. The offsets from the robot are small, so they
        are float32; the robot's own position is split into a whole cell and a fraction, so the
        sum keeps full precision however far from the origin the robot is."""
        g = self.grid
        inv = np.float32(1.0 / g.resolution)
        bx = self.dir_x[pixels] * z + np.float32(self.off_x)
        by = self.dir_y[pixels] * z + np.float32(self.off_y)
        c, s = np.float32(math.cos(pose.yaw)), np.float32(math.sin(pose.yaw))
        px, py = (pose.x - g.origin_x) / g.resolution, (pose.y - g.origin_y) / g.resolution
        ix, iy = math.floor(px), math.floor(py)
        col = np.floor((c * bx - s * by) * inv + np.float32(px - ix)).astype(np.int64) + ix
        row = np.floor((s * bx + c * by) * inv + np.float32(py - iy)).astype(np.int64) + iy
        return row, col

    def project(self, depth: np.ndarray, pose: Pose2D) -> ProjectedFrame:
        d = np.ascontiguousarray(self.strided(np.asarray(depth)), dtype=np.float32).ravel()
        with np.errstate(invalid="ignore"):
            hit = (d >= self.min_depth) & (d <= self.max_depth)
            beyond = d > self.max_depth
        used = hit | beyond
        # Invalid pixels keep their value here (NaN, negative, below the minimum): every mask below
        # requires ``hit`` or ``used``, so they never reach the map.
        z = np.minimum(d, np.float32(self.max_depth))
        horiz = z * self.hnorm
        height = z * self.dz + self.height0
        is_hit = hit & (horiz <= self.max_range)
        obstacle = is_hit & (height >= self.z_lo) & (height <= self.z_hi)
        pix = np.flatnonzero(obstacle)
        rows, cols = self.pixel_cells(pix, z[pix], pose)
        inside = self.geometry.inside(rows, cols)
        if not inside.all():
            obstacle[pix[~inside]] = False
            rows, cols = rows[inside], cols[inside]

        # Per azimuth bin: free up to the nearest obstacle, else to the farthest ray at or below
        # the band top (floor hits and no-return rays), capped at the mapping range.
        near_v = np.where(obstacle, horiz, np.float32(np.inf))
        reach_v = np.where(used & (height <= self.z_hi), horiz, np.float32(0.0))
        if self.column_bins is not None:
            shape = (self.intr.height, self.intr.width)
            near = np.empty(self.n_bins, dtype=np.float32)
            reach = np.empty(self.n_bins, dtype=np.float32)
            near[self.column_bins] = near_v.reshape(shape).min(axis=0)
            reach[self.column_bins] = reach_v.reshape(shape).max(axis=0)
        else:
            order = self.bin_order
            near = _segment_reduce(np.minimum, near_v[order], self.bin_starts, self.bin_nonempty, np.inf)
            reach = _segment_reduce(np.maximum, reach_v[order], self.bin_starts, self.bin_nonempty, 0.0)
        free_range = np.minimum(np.minimum(near, reach), np.float32(self.max_range)).astype(np.float64)

        cam_x, cam_y, yaw = camera_world_pose(pose, self.mount)
        window, visible, conf = self._visibility(cam_x, cam_y, yaw, free_range)
        return ProjectedFrame(
            pose=pose,
            camera_xy=(cam_x, cam_y),
            depth=d.reshape(self.intr.height, self.intr.width),
            z=z,
            used=used,
            is_hit=is_hit,
            is_obstacle=obstacle,
            obstacle_rows=rows,
            obstacle_cols=cols,
            window=window,
            visible=visible,
            cone_conf=conf,
            _projector=self,
        )

    def _visibility(self, cam_x: float, cam_y: float, yaw: float, free_range: np.ndarray):
        g = self.grid
        empty = np.zeros((0, 0), dtype=bool)
        nothing = ((0, 0, 0, 0), empty, empty.astype(np.float32))
        reach = float(free_range.max()) if free_range.size else 0.0
        if reach <= 0.0:
            return nothing
        # Bounding box of the fan: the camera plus the far end of every bin's centre ray.
        cy_, sy_ = math.cos(yaw), math.sin(yaw)
        ex = free_range * (self.bin_cos * cy_ - self.bin_sin * sy_)
        ey = free_range * (self.bin_sin * cy_ + self.bin_cos * sy_)
        inv, margin = 1.0 / g.resolution, 2
        px, py = (cam_x - g.origin_x) * inv, (cam_y - g.origin_y) * inv
        rect = (
            math.floor(py + min(0.0, float(ey.min())) * inv) - margin,
            math.floor(py + max(0.0, float(ey.max())) * inv) + margin + 1,
            math.floor(px + min(0.0, float(ex.min())) * inv) - margin,
            math.floor(px + max(0.0, float(ex.max())) * inv) + margin + 1,
        )
        rect = intersect(rect, self.geometry.limit)
        if rect is None:
            return nothing
        r0, r1, c0, c1 = rect
        # Cell centres relative to the camera, rotated into its frame: u forward, v to the left.
        dx = (g.origin_x + (np.arange(c0, c1) + 0.5) * g.resolution - cam_x).astype(np.float32)
        dy = (g.origin_y + (np.arange(r0, r1) + 0.5) * g.resolution - cam_y).astype(np.float32)
        c, s = np.float32(cy_), np.float32(sy_)
        u = (c * dx)[None, :] + (s * dy)[:, None]
        v = (c * dy)[:, None] - (s * dx)[None, :]
        # The cell's bin from tan = v / u, shifted by one so that slot 0 and slot n + 1 of the
        # padded tables stand for "outside the FOV" (left of the first bin, right of the last, or
        # not within ~90 deg of the axis, as the polar model).
        # Cells not within ~90 deg of the axis get u = -1, so v / u is finite; they are sent to
        # slot 0 by the sign test below (a cell exactly behind has v = 0 and must not land in a bin).
        behind = u <= np.float32(1e-3) * np.abs(v)
        u[behind] = np.float32(-1.0)
        b = v / u
        b -= np.float32(self.t_lo)
        b *= np.float32(1.0 / self.bin_width)
        b += np.float32(1.0)
        b[behind] = 0.0
        np.clip(b, 0.0, np.float32(self.n_bins + 1), out=b)
        idx = b.astype(np.intp)  # truncation is floor here: every value is >= 0
        limit = free_range + 0.5 * g.resolution
        lim2 = np.concatenate(([-1.0], limit * limit, [-1.0])).astype(np.float32)
        d2 = (dx * dx)[None, :] + (dy * dy)[:, None]  # rotation keeps distances
        visible = d2 <= lim2[idx]
        conf = self._conf_padded[idx]
        conf *= visible
        return rect, visible, conf


def intrinsics_from_config(cfg: EdgeConfig) -> Intrinsics:
    """Explicit fx/fy/cx/cy where given (RealSense), else from the HFOV."""
    cam = cfg.camera
    base = Intrinsics.from_hfov(cam.width, cam.height, cam.hfov_deg)
    if cam.fx is None:
        return base
    fx = cam.fx
    fy = cam.fy if cam.fy is not None else fx
    cx = cam.cx if cam.cx is not None else base.cx
    cy = cam.cy if cam.cy is not None else base.cy
    return Intrinsics(cam.width, cam.height, fx, fy, cx, cy)
