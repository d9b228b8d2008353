"""The built-in CPU renderer: an exact ray caster for scene bundles (vertical prisms, floor, ceiling).

For a level camera every image column is a vertical plane, so each prism is intersected in 2D
once per column and only the columns whose ray crosses its footprint are tested per row: the
cost follows what is in view, not rows x columns x prisms. Two exact shortcuts keep it so: a
column's nearest wall hides every prism behind it whose height range the wall spans (such a
prism cannot reach a row the wall does not already cover, nearer), and a prism is tested only on
the rows its height range can project to. A pitched camera takes the general per-pixel path
(slower, same answers). Depth is the optical-frame z of the first hit (what RealSense and Habitat
report); rays that hit nothing within range return 0.

Only what the run consumes is rendered: ``stride`` casts one ray per stride x stride block (the
runtime strides depth by ``camera.depth_downsample``), and RGB only when asked for (a model or
the VLM judge looks at it). Strided samples are the very rays of the full-resolution render.
With ``lazy`` the colour frame is a handle (``edge.deferred``): the full-resolution cast runs at
its first read, from the pose of the frame, so a judge that looks once in twenty steps pays once.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np

from edge.deferred import Deferred, ImageSource
from edge.geometry.intrinsics import Intrinsics
from edge.geometry.transforms import CameraMount, Pose2D, camera_world_pose, pixel_rays
from sim_harness.scene import Prism, Scene

FLOOR_RGB = np.array([150, 140, 125], np.float32)
CEILING_RGB = np.array([235, 235, 230], np.float32)


@dataclass(frozen=True)
class Frame:
    """One camera frame at the camera's resolution (H, W).

    ``depth`` and ``instance`` hold the ray cast at the top-left pixel of each ``stride`` x ``stride``
    block over the whole block, so ``image[::stride, ::stride]`` is exactly what was rendered (and
    what a runtime striding by ``stride`` or a multiple of it reads). ``rgb`` is None when nobody
    asked for colour; a lazy frame's is cast at its first read (``edge.deferred.raw`` hands the
    handle on unevaluated).
    """

    rgb: ImageSource = Deferred(required=True)  # noqa: RUF009 (a descriptor); (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32, metres, 0 = no return
    instance: np.ndarray  # (H, W) int32, 0 = walls, floor, nothing
    stride: int = 1


def hold(image: np.ndarray, stride: int, shape: tuple[int, int]) -> np.ndarray:
    """Each sample repeated over its stride x stride block, cropped to ``shape`` (H, W)."""
    if stride == 1:
        return image
    h, w = image.shape[:2]
    big = np.broadcast_to(image[:, None, :, None], (h, stride, w, stride)).reshape(h * stride, w * stride)
    return np.ascontiguousarray(big[: shape[0], : shape[1]])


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


class _Prisms:
    """The scene's prisms as arrays, for the all-prisms-at-once slab test of the level path."""

    def __init__(self, prisms: list[Prism]):
        f = np.array
        self.cx, self.cy = f([p.cx for p in prisms]), f([p.cy for p in prisms])
        self.hx, self.hy = f([p.hx for p in prisms]), f([p.hy for p in prisms])
        # math.cos per prism, as _slab_2d does, so both paths compute the same bits.
        self.c, self.s = f([math.cos(p.yaw) for p in prisms]), f([math.sin(p.yaw) for p in prisms])
        self.z0, self.z1 = f([p.z0 for p in prisms]), f([p.z1 for p in prisms])
        walls = f([p.id == 0 for p in prisms], dtype=bool)
        self.walls = np.flatnonzero(walls)
        # Walls hide what lies behind them when they span its height range (see _occluded).
        if self.walls.size:
            lo, hi = float(self.z0[self.walls].max()), float(self.z1[self.walls].min())
        else:
            lo, hi = math.inf, -math.inf
        self.wall_lo, self.wall_hi = lo, hi
        self.hideable = (self.z0 >= lo) & (self.z1 <= hi)
        self.is_wall = walls
        # Bounding circles of the footprints, a little generous: the view culling's index.
        self.radius = np.hypot(self.hx, self.hy) * (1.0 + 1e-9) + 1e-6

    def in_view(self, px: float, py: float, yaw: float, angles: tuple[float, float], reach: float):
        """Indices (ascending) of the prisms whose footprint some ray of the view can enter within
        ``reach`` horizontal metres: rays at bearings ``angles`` = (lo, hi) relative to ``yaw``.

        Exact culling, conservative by construction: a footprint lies in its bounding circle, the
        directions that meet a circle at distance d > r from the camera are those within asin(r / d)
        of its bearing, and no ray enters it nearer than d - r. A prism dropped here crosses no
        column within range, so the caster's answer does not change (tests/test_sim_render_index.py).
        """
        vx, vy = self.cx - px, self.cy - py
        d = np.hypot(vx, vy)
        r = self.radius
        near = d <= r
        half = np.arcsin(np.clip(r / np.maximum(d, 1e-12), 0.0, 1.0))
        bearing = np.arctan2(vy, vx) - yaw
        bearing = (bearing + math.pi) % (2.0 * math.pi) - math.pi
        mid, span = (angles[0] + angles[1]) / 2, (angles[1] - angles[0]) / 2
        off = np.abs((bearing - mid + math.pi) % (2.0 * math.pi) - math.pi)
        seen = off <= span + half + 1e-6
        return np.flatnonzero(near | (seen & (d - r < reach)))

    def slabs(self, px: float, py: float, dx: np.ndarray, dy: np.ndarray, idx: np.ndarray | None = None):
        """_slab_2d for the prisms ``idx`` (default all) at once: (len(idx), W) entry/exit and
        entry-face arrays (element for element the arithmetic of the scalar version: the same bits)."""
        idx = np.arange(self.cx.size) if idx is None else idx
        cv, sv, cx, cy = self.c[idx], self.s[idx], self.cx[idx], self.cy[idx]
        c, s = cv[:, None], sv[:, None]
        lx = (cv * (px - cx) + sv * (py - cy))[:, None]
        ly = (-sv * (px - cx) + cv * (py - cy))[:, None]
        ldx, ldy = c * dx[None, :] + s * dy[None, :], -s * dx[None, :] + c * dy[None, :]
        ldx = np.where(np.abs(ldx) < 1e-12, 1e-12, ldx)
        ldy = np.where(np.abs(ldy) < 1e-12, 1e-12, ldy)
        hx, hy = self.hx[idx][:, None], self.hy[idx][:, None]
        tx1, tx2 = (-hx - lx) / ldx, (hx - lx) / ldx
        ty1, ty2 = (-hy - ly) / ldy, (hy - ly) / ldy
        txn, tyn = np.minimum(tx1, tx2), np.minimum(ty1, ty2)
        t_in = np.maximum(txn, tyn)
        t_out = np.minimum(np.maximum(tx1, tx2), np.maximum(ty1, ty2))
        return t_in, t_out, txn >= tyn

    def occluded(
        self, t_in: np.ndarray, crosses: np.ndarray, h: float, idx: np.ndarray | None = None
    ) -> np.ndarray:
        """(len(idx), W): pairs certainly hidden by a nearer wall in the same column (every wall
        that crosses a column is among ``idx``, default all, so the nearest one is found).

        A wall entered at t_w > 0 whose height range [z0, z1] contains the camera covers, at depth
        t_w, every row whose ray is within [z0, z1] at t_w. A prism entered farther away whose
        height range lies inside the wall's reaches only rows inside that set (its rows' slopes
        scale with 1/t), so none of its hits can be nearer: skipping it changes no pixel.
        """
        idx = np.arange(self.cx.size) if idx is None else idx
        walls = np.flatnonzero(self.is_wall[idx])
        if not walls.size or not (self.wall_lo <= h <= self.wall_hi):
            return np.zeros(t_in.shape, dtype=bool)
        tw = t_in[walls]
        block = np.where(crosses[walls] & (tw > 0.0), tw, np.inf).min(axis=0)
        return self.hideable[idx][:, None] & (t_in > block[None, :])


class _LazyColour:
    """The colour frame of one pose, cast at the first call and kept (thread-safe: a reader on a
    detector thread and one on the control loop get the one array)."""

    def __init__(self, renderer: Renderer, intr: Intrinsics, mount: CameraMount, pose: Pose2D):
        self._args: tuple | None = (renderer, intr, mount, pose)
        self._rgb: np.ndarray | None = None
        self._lock = threading.Lock()

    def __call__(self) -> np.ndarray:
        with self._lock:
            if self._args is not None:
                renderer, intr, mount, pose = self._args
                self._rgb = renderer.colour(intr, mount, pose)
                self._args = None  # drop the renderer: a kept frame holds only its pixels
            return self._rgb

    @property
    def cast(self) -> bool:
        """Whether the colour has been cast."""
        return self._args is None


class Renderer:
    def __init__(self, scene: Scene, max_range: float = 10.0, cull: bool = True):
        self.scene = scene
        self.max_range = max_range
        # False: the plain caster, every prism tested on every column and written back by index
        # (the reference the tests hold the culled one and its in-place writes to).
        self.cull = cull
        self._rays: dict[Intrinsics, np.ndarray] = {}
        self._ray_len: dict[tuple[Intrinsics, int], np.ndarray] = {}
        self._lut: tuple[np.ndarray, np.ndarray] | None = None
        self._arrays = _Prisms(scene.prisms) if scene.prisms else None

    def _pixel_rays(self, intr: Intrinsics) -> np.ndarray:
        if intr not in self._rays:
            self._rays[intr] = pixel_rays(intr)
        return self._rays[intr]

    def render(
        self,
        intr: Intrinsics,
        mount: CameraMount,
        pose: Pose2D,
        stride: int = 1,
        rgb: bool = True,
        lazy: bool = False,
    ) -> Frame:
        """A frame at ``intr``'s resolution; with ``rgb`` the colour image at full resolution
        (depth and instance are then its rays sampled at ``stride``). With ``lazy`` too, depth and
        instance are cast at ``stride`` now and the colour at its first read (same pixels)."""
        if stride < 1:
            raise ValueError(f"render: stride must be >= 1, got {stride}")
        if rgb and lazy:
            fr = self.render(intr, mount, pose, stride, rgb=False)
            return Frame(_LazyColour(self, intr, mount, pose), fr.depth, fr.instance, stride)
        step = 1 if rgb else stride
        depth, code, none = self._cast(intr, mount, pose, step)
        rgb_lut, id_lut = self._luts()
        code = np.where(none, len(rgb_lut) - 1, code)
        depth = np.where(none, 0.0, depth).astype(np.float32)
        colour = np.take(rgb_lut, code, axis=0) if rgb else None  # take: a fast gather, the same bytes
        if rgb and stride > 1:
            depth, code = depth[::stride, ::stride], code[::stride, ::stride]
        shape = (intr.height, intr.width)
        return Frame(colour, hold(depth, stride, shape), hold(np.take(id_lut, code), stride, shape), stride)

    def colour(self, intr: Intrinsics, mount: CameraMount, pose: Pose2D) -> np.ndarray:
        """Only the full-resolution colour image of ``render`` (the same pixels, without the depth
        and instance images a lazy frame already has)."""
        _, code, none = self._cast(intr, mount, pose, 1)
        rgb_lut, _ = self._luts()
        return np.take(rgb_lut, np.where(none, len(rgb_lut) - 1, code), axis=0)

    def _cast(self, intr: Intrinsics, mount: CameraMount, pose: Pose2D, step: int):
        """(depth, code, none): the cast at ``step``, and where it returned nothing."""
        if abs(mount.pitch_deg) > 1e-9:
            depth, code, too_far = self._render_general(intr, mount, pose, step)
        else:
            depth, code, too_far = self._render_level(intr, mount, pose, step)
        return depth, code, (code < 0) | too_far | ~np.isfinite(depth)

    # --- level camera: column-wise ----------------------------------------------------------

    def _render_level(self, intr: Intrinsics, mount: CameraMount, pose: Pose2D, stride: int):
        cam_x, cam_y, yaw = camera_world_pose(pose, mount)
        h = mount.height_m
        xo = (np.arange(0, intr.width, stride) - intr.cx) / intr.fx  # optical x per column
        yo = (np.arange(0, intr.height, stride) - intr.cy) / intr.fy  # optical y per row (down positive)
        W, H = xo.size, yo.size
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
        pr = self._arrays
        idx = np.zeros(0, np.int64)
        if pr is not None:
            if self.cull:
                angles = (-math.atan(float(xo[-1])), -math.atan(float(xo[0])))
                idx = pr.in_view(cam_x, cam_y, yaw, angles, self.max_range)
            else:
                idx = np.arange(len(self.scene.prisms))
            T_in, T_out, X_face = pr.slabs(cam_x, cam_y, dx, dy, idx)
            crosses = (T_out >= np.maximum(T_in, 0.0)) & (T_in < t_max[None, :])
            todo = crosses & ~pr.occluded(T_in, crosses, h, idx)
        prisms = self.scene.prisms
        for j, k in enumerate(idx.tolist()):  # ascending: ties go to the same prism as without culling
            p = prisms[k]
            cols = np.flatnonzero(todo[j])
            if cols.size == 0:
                continue
            t_in, t_out = T_in[j, cols], T_out[j, cols]
            r0, r1 = _row_window(yo, t_in, t_out, h, p)
            if r0 >= r1:
                continue
            rows = slice(r0, r1)
            # Vertical slab: z(t) = h - yo t stays within [z0, z1].
            ta, tb = (h - p.z1) * inv_yo[rows], (h - p.z0) * inv_yo[rows]
            y = yo[rows]
            level_in = p.z0 <= h <= p.z1
            tz_lo = np.where(y > 0, ta, np.where(y < 0, tb, -np.inf if level_in else np.inf))
            tz_hi = np.where(y > 0, tb, np.where(y < 0, ta, np.inf if level_in else -np.inf))
            ti = t_in[:, None]
            lo = np.maximum(ti, tz_lo[None, :])
            hi = np.minimum(t_out[:, None], tz_hi[None, :])
            t_hit = np.maximum(lo, 1e-6)
            # A run of adjacent columns (the usual case) is a slice: views, written in place.
            c0 = int(cols[0])
            run = self.cull and int(cols[-1]) - c0 + 1 == cols.size
            span = slice(c0, c0 + cols.size) if run else cols
            sub = depth[span, rows]
            closer = (lo <= hi) & (hi > 1e-6) & (t_hit < sub)
            if not closer.any():
                continue
            side = np.where(X_face[j, cols], 3 * k + 1, 3 * k + 2)[:, None]  # the code of the face hit
            hit = np.where(tz_lo[None, :] >= ti, 3 * k, side)
            if isinstance(span, slice):
                np.copyto(sub, t_hit, where=closer)
                np.copyto(code[span, rows], hit, where=closer)
            else:
                depth[cols, rows] = np.where(closer, t_hit, sub)
                code[cols, rows] = np.where(closer, hit, code[cols, rows])

        depth, code = np.ascontiguousarray(depth.T), np.ascontiguousarray(code.T)
        self._planes(depth, code, yo[:, None], cam_x, cam_y, dx[None, :], dy[None, :], h)
        key = (intr, stride)
        if key not in self._ray_len:  # metres per unit of optical depth, per pixel (the same each frame)
            self._ray_len[key] = np.sqrt(horiz[None, :] ** 2 + yo[:, None] ** 2)
        too_far = depth * self._ray_len[key] > self.max_range
        return depth, code, too_far

    # --- general camera: per pixel ----------------------------------------------------------

    def _render_general(self, intr: Intrinsics, mount: CameraMount, pose: Pose2D, stride: int):
        grid = self._pixel_rays(intr)[::stride, ::stride]
        H, W = grid.shape[:2]
        rays = grid.reshape(-1, 3) @ mount.rotation().T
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
        depth, code = depth.reshape(H, W), code.reshape(H, W)
        self._planes(depth, code, -dz.reshape(H, W), cam_x, cam_y, dx.reshape(H, W), dy.reshape(H, W), h)
        too_far = depth * np.linalg.norm(rays, axis=1).reshape(H, W) > self.max_range
        return depth, code, too_far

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


def _row_window(yo: np.ndarray, t_in: np.ndarray, t_out: np.ndarray, h: float, p: Prism) -> tuple[int, int]:
    """Rows [r0, r1) whose rays can meet the prism in these columns: at distance t a ray of slope yo
    is at height h - yo t, so only slopes between (h - z1) / t and (h - z0) / t for some t in
    [t_in, t_out] can. One row of margin each side keeps the per-row test the judge."""
    if t_in.min() <= 1e-6:  # the camera is over or under the footprint: any row may see it
        return 0, yo.size
    a = min(((h - p.z1) / t_in).min(), ((h - p.z1) / t_out).min())
    b = max(((h - p.z0) / t_in).max(), ((h - p.z0) / t_out).max())
    r0 = int(np.searchsorted(yo, a, side="left")) - 1
    r1 = int(np.searchsorted(yo, b, side="right")) + 1
    return max(0, r0), min(yo.size, r1)
