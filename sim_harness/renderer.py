"""The built-in CPU renderer: an exact ray caster for scene bundles (vertical prisms, floor, ceiling).

For a level camera every image column is a vertical plane, so each prism is intersected in 2D
once per column and only the columns whose ray crosses its footprint are tested per row: the
cost follows what is in view, not rows x columns x prisms. A pitched camera takes the general
per-pixel path (slower, same answers). Depth is the optical-frame z of the first hit (what
RealSense and Habitat report); rays that hit nothing within range return 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from edge.geometry.intrinsics import Intrinsics
from edge.geometry.transforms import CameraMount, Pose2D, camera_world_pose, pixel_rays
from sim_harness.scene import Prism, Scene

FLOOR_RGB = np.array([150, 140, 125], np.float32)
CEILING_RGB = np.array([235, 235, 230], np.float32)


@dataclass(frozen=True)
class Frame:
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32, metres, 0 = no return
    instance: np.ndarray  # (H, W) int32, 0 = walls, floor, nothing


def _slab_2d(px, py, dx, dy, p: Prism):
    """Entry/exit parameters of 2D rays P + t D through a prism's footprint, and the entry face axis."""
    c, s = math.cos(p.yaw), math.sin(p.yaw)
    lx, ly = c * (px - p.cx) + s * (py - p.cy), -s * (px - p.cx) + c * (py - p.cy)
    ldx, ldy = c * dx + s * dy, -s * dx + c * dy
    ldx = np.where(np.abs(ldx) < 1e-12, 1e-12, ldx)
    ldy = np.where(np.abs(ldy) < 1e-12, 1e-12, ldy)
    tx1, tx2 = (-p.hx - lx) / ldx, (p.hx - lx) / ldx
    ty1, ty2 = (-p.hy - ly) / ldy, (p.hy - ly) / ldy
    txn, tyn = np.minimum(tx1, tx2), np.minimum(ty1, ty2)
    t_in = np.maximum(txn, tyn)
    t_out = np.minimum(np.maximum(tx1, tx2), np.maximum(ty1, ty2))
    return t_in, t_out, txn >= tyn


class Renderer:
    def __init__(self, scene: Scene, max_range: float = 10.0):
        self.scene = scene
        self.max_range = max_range
        self._rays: dict[Intrinsics, np.ndarray] = {}
        self._lut: tuple[np.ndarray, np.ndarray] | None = None

    def _pixel_rays(self, intr: Intrinsics) -> np.ndarray:
        if intr not in self._rays:
            self._rays[intr] = pixel_rays(intr)
        return self._rays[intr]

    def render(self, intr: Intrinsics, mount: CameraMount, pose: Pose2D) -> Frame:
        if abs(mount.pitch_deg) > 1e-9:
            return self._render_general(intr, mount, pose)
        return self._render_level(intr, mount, pose)

    # --- level camera: column-wise ----------------------------------------------------------

    def _render_level(self, intr: Intrinsics, mount: CameraMount, pose: Pose2D) -> Frame:
        H, W = intr.height, intr.width
        cam_x, cam_y, yaw = camera_world_pose(pose, mount)
        h = mount.height_m
        xo = (np.arange(W) - intr.cx) / intr.fx  # optical x per column
        yo = (np.arange(H) - intr.cy) / intr.fy  # optical y per row (down positive)
        c, s = math.cos(yaw), math.sin(yaw)
        dx = c * 1.0 - s * (-xo)  # world horizontal direction per column (t = optical depth)
        dy = s * 1.0 + c * (-xo)
        horiz = np.sqrt(1.0 + xo**2)  # horizontal metres per unit of optical depth
        t_max = self.max_range / horiz

        # Column-major buffers (W, H): a prism touches whole columns, so gathers are contiguous.
        depth = np.full((W, H), np.inf)
        code = np.full((W, H), -1, np.int64)  # 3 * prism index + face (0 top/bottom, 1 x side, 2 y side)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_yo = 1.0 / yo
        for k, p in enumerate(self.scene.prisms):
            t_in, t_out, x_face = _slab_2d(cam_x, cam_y, dx, dy, p)
            cols = np.flatnonzero((t_out >= np.maximum(t_in, 0.0)) & (t_in < t_max))
            if cols.size == 0:
                continue
            # Vertical slab: z(t) = h - yo t stays within [z0, z1].
            ta, tb = (h - p.z1) * inv_yo, (h - p.z0) * inv_yo
            level_in = p.z0 <= h <= p.z1
            tz_lo = np.where(yo > 0, ta, np.where(yo < 0, tb, -np.inf if level_in else np.inf))
            tz_hi = np.where(yo > 0, tb, np.where(yo < 0, ta, np.inf if level_in else -np.inf))
            ti = t_in[cols][:, None]
            lo = np.maximum(ti, tz_lo[None, :])
            hi = np.minimum(t_out[cols][:, None], tz_hi[None, :])
            t_hit = np.maximum(lo, 1e-6)
            sub = depth[cols]
            closer = (lo <= hi) & (hi > 1e-6) & (t_hit < sub)
            if not closer.any():
                continue
            depth[cols] = np.where(closer, t_hit, sub)
            face = np.where(tz_lo[None, :] >= ti, 0, np.where(x_face[cols][:, None], 1, 2))
            code[cols] = np.where(closer, 3 * k + face, code[cols])

        depth, code = np.ascontiguousarray(depth.T), np.ascontiguousarray(code.T)
        self._planes(depth, code, yo[:, None], cam_x, cam_y, dx[None, :], dy[None, :], h)
        too_far = depth * np.sqrt(horiz[None, :] ** 2 + yo[:, None] ** 2) > self.max_range
        return self._compose(depth, code, too_far)

    # --- general camera: per pixel ----------------------------------------------------------

    def _render_general(self, intr: Intrinsics, mount: CameraMount, pose: Pose2D) -> Frame:
        rays = self._pixel_rays(intr).reshape(-1, 3) @ mount.rotation().T
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        dx = c * rays[:, 0] - s * rays[:, 1]
        dy = s * rays[:, 0] + c * rays[:, 1]
        dz = np.where(np.abs(rays[:, 2]) < 1e-12, 1e-12, rays[:, 2])
        cam_x, cam_y, _ = camera_world_pose(pose, mount)
        h = mount.height_m
        depth = np.full(dx.shape, np.inf)
        code = np.full(dx.shape, -1, np.int64)
        for k, p in enumerate(self.scene.prisms):
            t_in, t_out, x_face = _slab_2d(cam_x, cam_y, dx, dy, p)
            ta, tb = (p.z0 - h) / dz, (p.z1 - h) / dz
            tz_lo = np.minimum(ta, tb)
            lo = np.maximum(t_in, tz_lo)
            hi = np.minimum(t_out, np.maximum(ta, tb))
            t_hit = np.maximum(lo, 1e-6)
            closer = (lo <= hi) & (hi > 1e-6) & (t_hit < depth)
            depth[closer] = t_hit[closer]
            code[closer] = 3 * k + np.where(tz_lo >= t_in, 0, np.where(x_face, 1, 2))[closer]
        H, W = intr.height, intr.width
        depth, code = depth.reshape(H, W), code.reshape(H, W)
        self._planes(depth, code, -dz.reshape(H, W), cam_x, cam_y, dx.reshape(H, W), dy.reshape(H, W), h)
        too_far = depth * np.linalg.norm(rays, axis=1).reshape(H, W) > self.max_range
        return self._compose(depth, code, too_far)

    # --- shared: planes and colour ----------------------------------------------------------

    def _planes(self, depth, code, down, cam_x, cam_y, dx, dy, h) -> None:
        """Floor under and ceiling over the rooms (outside every room polygon there is neither).

        ``down``: the ray's downward slope per unit optical depth (positive looking down).
        """
        n = 3 * len(self.scene.prisms)
        with np.errstate(divide="ignore", invalid="ignore"):
            t_floor = np.where(down > 0, h / down, np.inf)
        self._plane(np.broadcast_to(t_floor, depth.shape), depth, code, cam_x, cam_y, dx, dy, n, checker=True)
        if self.scene.ceiling is not None:
            with np.errstate(divide="ignore", invalid="ignore"):
                t_ceil = np.where(down < 0, (h - self.scene.ceiling) / down, np.inf)
            self._plane(
                np.broadcast_to(t_ceil, depth.shape), depth, code, cam_x, cam_y, dx, dy, n + 2, checker=False
            )

    def _plane(self, t, depth, code, cam_x, cam_y, dx, dy, base_code: int, checker: bool) -> None:
        rows, cols = np.nonzero(t < depth)
        if rows.size == 0:
            return
        tt = t[rows, cols]
        x = cam_x + tt * np.broadcast_to(dx, depth.shape)[rows, cols]
        y = cam_y + tt * np.broadcast_to(dy, depth.shape)[rows, cols]
        ok = self.scene.on_floor(x, y)
        rows, cols, tt = rows[ok], cols[ok], tt[ok]
        depth[rows, cols] = tt
        if checker:
            code[rows, cols] = base_code + ((np.floor(x[ok] / 0.5) + np.floor(y[ok] / 0.5)) % 2).astype(
                np.int64
            )
        else:
            code[rows, cols] = base_code

    def _luts(self) -> tuple[np.ndarray, np.ndarray]:
        """Colour and instance id per code: prisms x faces, floor (2 checker shades), ceiling, nothing."""
        if self._lut is None:
            faces = np.array([1.0, 0.8, 0.62], np.float32)
            pal = np.array([p.color for p in self.scene.prisms], np.float32).reshape(-1, 3)
            prism_rgb = (pal[:, None, :] * faces[None, :, None]).reshape(-1, 3)
            extra = np.stack([FLOOR_RGB * 0.85, FLOOR_RGB, CEILING_RGB, np.zeros(3, np.float32)])
            rgb = np.clip(np.concatenate([prism_rgb, extra]), 0, 255).astype(np.uint8)
            ids = np.concatenate([np.repeat([p.id for p in self.scene.prisms], 3), [0, 0, 0, 0]]).astype(
                np.int32
            )
            self._lut = (rgb, ids)
        return self._lut

    def _compose(self, depth, code, too_far) -> Frame:
        rgb_lut, id_lut = self._luts()
        none = (code < 0) | too_far | ~np.isfinite(depth)
        code = np.where(none, len(rgb_lut) - 1, code)
        return Frame(rgb_lut[code], np.where(none, 0.0, depth).astype(np.float32), id_lut[code])
