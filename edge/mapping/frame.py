"""One depth frame projected once, shared by the occupancy grid, the value map and the GoalProjector.

The expensive per-pixel work (rays, heights, cells) and the visibility cone happen here, so the
three consumers only index arrays. Visibility is a polar model: pixels are binned by the azimuth
of their ray (fixed per pixel, so the bins are precomputed), each bin is free up to its nearest
obstacle (or its farthest floor/no-return ray), and a cell is visible when its centre lies
inside some bin no farther than that bin's free range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from edge.config.schema import EdgeConfig
from edge.geometry.grid import GridSpec
from edge.geometry.intrinsics import Intrinsics
from edge.geometry.transforms import CameraMount, Pose2D, camera_world_pose, depth_masks, pixel_rays


@dataclass(frozen=True)
class ProjectedFrame:
    """Everything the map layers need from one frame, in the map frame."""

    pose: Pose2D
    camera_xy: tuple[float, float]
    # Per projected pixel (hits and clamped no-return rays), flat pixel index into the strided image.
    pixel_index: np.ndarray
    points: np.ndarray  # (M, 3) map-frame points
    rows: np.ndarray
    cols: np.ndarray
    is_hit: np.ndarray  # real return within range (not a clamped no-return ray)
    is_obstacle: np.ndarray  # hit, within range, height in the obstacle band, inside the grid
    # Visibility window: grid[r0:r1, c0:c1]; empty when nothing was visible.
    window: tuple[int, int, int, int]
    visible: np.ndarray  # bool, window-shaped
    cone_conf: np.ndarray  # float32, window-shaped, 0 outside the view
    depth: np.ndarray  # the strided depth image the pixels index into

    @property
    def obstacle_cells(self) -> tuple[np.ndarray, np.ndarray]:
        return self.rows[self.is_obstacle], self.cols[self.is_obstacle]


def cone_confidence(theta: np.ndarray, half_fov: float) -> np.ndarray:
    """cos^2 fall-off from 1 on the optical axis to 0 at the FOV edge (VLFM's cone); 0 outside."""
    x = np.clip(np.abs(theta) / half_fov, 0.0, 1.0)
    return np.cos(x * (math.pi / 2.0)) ** 2


class FrameProjector:
    """Precomputed per-pixel geometry for one camera; ``project`` is pure given these tables."""

    def __init__(self, cfg: EdgeConfig, grid: GridSpec, intrinsics: Intrinsics | None = None):
        cam = cfg.camera
        full = intrinsics or intrinsics_from_config(cfg)
        self.stride = cam.depth_downsample
        self.intr = full.downsampled(self.stride)
        self.full_shape = (full.height, full.width)
        self.grid = grid
        self.mount = CameraMount.from_config(cam)
        self.min_depth = cam.min_depth_m
        self.max_depth = cam.max_depth_m
        occ = cfg.occupancy
        self.z_lo, self.z_hi = occ.obstacle_min_height_m, occ.obstacle_max_height_m
        self.max_range = min(cam.max_depth_m, occ.vision_range_cells * grid.resolution)

        rays = pixel_rays(self.intr).reshape(-1, 3)
        self.dirs = rays @ self.mount.rotation().T  # base_link direction per pixel, scaled by depth
        self.offset = self.mount.translation()
        az = np.arctan2(self.dirs[:, 1], self.dirs[:, 0])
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

    def strided(self, image: np.ndarray) -> np.ndarray:
        """Apply the depth stride to a full-resolution image (depth or a detection mask)."""
        if image.shape[:2] != self.full_shape:
            raise ValueError(
                f"image shape {image.shape[:2]} does not match the camera's {self.full_shape[0]}x"
                f"{self.full_shape[1]} (camera.height x camera.width)"
            )
        return image[:: self.stride, :: self.stride] if self.stride > 1 else image

    def project(self, depth: np.ndarray, pose: Pose2D) -> ProjectedFrame:
        d = self.strided(np.asarray(depth)).astype(np.float64, copy=False)
        hit, beyond = depth_masks(d, self.min_depth, self.max_depth)
        used = (hit | beyond).ravel()
        idx = np.flatnonzero(used)
        z = np.where(hit.ravel()[idx], d.ravel()[idx], self.max_depth)
        base = self.dirs[idx] * z[:, None] + self.offset
        horiz = np.hypot(base[:, 0] - self.offset[0], base[:, 1])
        is_hit = hit.ravel()[idx] & (horiz <= self.max_range)

        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        world = np.empty_like(base)
        world[:, 0] = pose.x + c * base[:, 0] - s * base[:, 1]
        world[:, 1] = pose.y + s * base[:, 0] + c * base[:, 1]
        world[:, 2] = base[:, 2]
        rows, cols = self.grid.world_to_cell(world[:, 0], world[:, 1])
        inside = self.grid.in_bounds(rows, cols)
        height = base[:, 2]
        is_obstacle = is_hit & (height >= self.z_lo) & (height <= self.z_hi) & inside

        # Per azimuth bin: free up to the nearest obstacle, else to the farthest ray at or below
        # the band top (floor hits and no-return rays), capped at the mapping range.
        bins = self.pixel_bin[idx]
        near = np.full(self.n_bins, np.inf)
        np.minimum.at(near, bins[is_obstacle], horiz[is_obstacle])
        reach = np.zeros(self.n_bins)
        low = height <= self.z_hi
        np.maximum.at(reach, bins[low], np.minimum(horiz[low], self.max_range))
        free_range = np.minimum(near, reach)

        cam_x, cam_y, yaw = camera_world_pose(pose, self.mount)
        window, visible, conf = self._visibility(cam_x, cam_y, yaw, free_range)
        return ProjectedFrame(
            pose=pose,
            camera_xy=(cam_x, cam_y),
            pixel_index=idx,
            points=world,
            rows=rows,
            cols=cols,
            is_hit=is_hit,
            is_obstacle=is_obstacle,
            window=window,
            visible=visible,
            cone_conf=conf,
            depth=d,
        )

    def _visibility(self, cam_x: float, cam_y: float, yaw: float, free_range: np.ndarray):
        g = self.grid
        reach = float(free_range.max()) if free_range.size else 0.0
        if reach <= 0.0:
            empty = np.zeros((0, 0), dtype=bool)
            return (0, 0, 0, 0), empty, empty.astype(np.float32)
        # Bounding box of the fan: the camera plus the far end of every bin's centre ray.
        centres = np.arctan(self.t_lo + (np.arange(self.n_bins) + 0.5) * self.bin_width) + yaw
        xs = np.concatenate(([cam_x], cam_x + free_range * np.cos(centres)))
        ys = np.concatenate(([cam_y], cam_y + free_range * np.sin(centres)))
        margin = 2
        rows, cols = g.world_to_cell(xs, ys)
        r0 = int(max(0, rows.min() - margin))
        c0 = int(max(0, cols.min() - margin))
        r1 = int(min(g.rows, rows.max() + margin + 1))
        c1 = int(min(g.cols, cols.max() + margin + 1))
        if r0 >= r1 or c0 >= c1:
            empty = np.zeros((0, 0), dtype=bool)
            return (0, 0, 0, 0), empty, empty.astype(np.float32)
        dx = (g.origin_x + (np.arange(c0, c1) + 0.5) * g.resolution - cam_x).astype(np.float32)
        dy = (g.origin_y + (np.arange(r0, r1) + 0.5) * g.resolution - cam_y).astype(np.float32)
        dist = np.hypot(dy[:, None], dx[None, :])
        theta = np.arctan2(dy[:, None], dx[None, :]) - np.float32(yaw)
        theta = (theta + np.float32(math.pi)) % np.float32(2 * math.pi) - np.float32(math.pi)
        ahead = np.abs(theta) < np.float32(0.5 * math.pi - 1e-3)
        t = np.tan(np.where(ahead, theta, np.float32(0.0)))
        b = np.floor((t - np.float32(self.t_lo)) / np.float32(self.bin_width)).astype(np.int64)
        in_fov = ahead & (b >= 0) & (b < self.n_bins)
        limit = free_range.astype(np.float32)[np.clip(b, 0, self.n_bins - 1)] + np.float32(0.5 * g.resolution)
        visible = in_fov & (dist <= limit)
        conf = np.where(visible, cone_confidence(theta, self.half_fov), 0.0).astype(np.float32)
        return (r0, r1, c0, c1), visible, conf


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
