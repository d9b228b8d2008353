"""Conversions between the runtime's data and standard ROS 2 messages, for either message kit.

Pure functions: no rclpy, no node. Every builder passes every field, so the same code serves the
live node (rclpy classes) and the MCAP recorder (rosbags classes). Readers accept either kind of
message (attribute access only; arrays through the buffer protocol).

Where the paper's stack used custom types, the standard ones used instead (docs/ros.md):

| paper                                  | here                                                    |
|----------------------------------------|---------------------------------------------------------|
| ``hetspace_discrete_ctrl/DiscreteCmd`` | ``std_msgs/UInt8``: 0 STOP, 1 FORWARD, 2 TURN_LEFT,     |
|                                        | 3 TURN_RIGHT (Habitat / GOAT-Bench numbering)           |
| ``hetspace_nav/VLMQuery``              | ``std_msgs/String``, one JSON object per VLM answer     |
| (status, traces)                       | ``diagnostic_msgs/DiagnosticArray``; ``std_msgs/String``|
|                                        | JSON decision traces                                    |
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from edge.decision.actions import Action
from edge.geometry.intrinsics import Intrinsics
from edge.geometry.transforms import Pose2D
from edge.ros.kit import MessageKit

NS = 1_000_000_000


class MessageError(ValueError):
    """A message the runtime cannot use; ``str()`` names the field and what was wrong."""


# --- time, header, pose --------------------------------------------------------------------


def stamp_ns(stamp: Any) -> int:
    """``builtin_interfaces/Time`` -> integer nanoseconds."""
    return int(stamp.sec) * NS + int(stamp.nanosec)


def time_msg(kit: MessageKit, ns: int) -> Any:
    ns = int(ns)
    if ns < 0:
        raise MessageError(f"stamp {ns} ns is negative: ROS time starts at 0")
    return kit.new("builtin_interfaces/msg/Time", sec=ns // NS, nanosec=ns % NS)


def seconds_to_ns(t: float) -> int:
    return round(t * NS)


def header(kit: MessageKit, ns: int, frame_id: str) -> Any:
    return kit.new("std_msgs/msg/Header", stamp=time_msg(kit, ns), frame_id=frame_id)


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Rotation about z (REP-103 yaw) of a unit quaternion, whatever its roll and pitch."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def pose_msg(kit: MessageKit, x: float, y: float, yaw: float = 0.0, z: float = 0.0) -> Any:
    return kit.new(
        "geometry_msgs/msg/Pose",
        position=kit.new("geometry_msgs/msg/Point", x=float(x), y=float(y), z=float(z)),
        orientation=kit.new(
            "geometry_msgs/msg/Quaternion", x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0)
        ),
    )


def pose_stamped_msg(kit: MessageKit, pose: Pose2D, ns: int, frame_id: str) -> Any:
    return kit.new(
        "geometry_msgs/msg/PoseStamped", header=header(kit, ns, frame_id), pose=pose_msg(kit, *_xyyaw(pose))
    )


def odometry_msg(kit: MessageKit, pose: Pose2D, ns: int, frame_id: str, child_frame_id: str) -> Any:
    zeros = np.zeros(36)
    return kit.new(
        "nav_msgs/msg/Odometry",
        header=header(kit, ns, frame_id),
        child_frame_id=child_frame_id,
        pose=kit.new(
            "geometry_msgs/msg/PoseWithCovariance", pose=pose_msg(kit, *_xyyaw(pose)), covariance=zeros
        ),
        twist=kit.new(
            "geometry_msgs/msg/TwistWithCovariance", twist=twist_msg(kit, 0.0, 0.0), covariance=zeros.copy()
        ),
    )


def _xyyaw(p: Pose2D) -> tuple[float, float, float]:
    return p.x, p.y, p.yaw


def pose2d_from_msg(msg: Any) -> tuple[Pose2D, int]:
    """(planar pose, stamp ns) from ``geometry_msgs/PoseStamped`` or ``nav_msgs/Odometry``.

    A motion-capture bridge reports the full 6-DoF pose: x, y and the yaw about z are kept; a
    non-unit or non-finite quaternion is rejected rather than silently normalised.
    """
    inner = msg.pose.pose if hasattr(msg.pose, "pose") else msg.pose
    p, q = inner.position, inner.orientation
    vals = (p.x, p.y, q.x, q.y, q.z, q.w)
    if not all(math.isfinite(v) for v in vals):
        raise MessageError(
            f"pose has a non-finite value: position {p.x, p.y}, orientation {q.x, q.y, q.z, q.w}"
        )
    norm = math.sqrt(q.x**2 + q.y**2 + q.z**2 + q.w**2)
    if abs(norm - 1.0) > 1e-3:
        raise MessageError(f"pose orientation is not a unit quaternion (norm {norm:.4f})")
    return Pose2D(float(p.x), float(p.y), yaw_from_quaternion(q.x, q.y, q.z, q.w)), stamp_ns(msg.header.stamp)


# --- actuation -----------------------------------------------------------------------------


def twist_msg(kit: MessageKit, linear_x: float, angular_z: float) -> Any:
    def vec(x: float = 0.0, z: float = 0.0) -> Any:
        return kit.new("geometry_msgs/msg/Vector3", x=float(x), y=0.0, z=float(z))

    return kit.new("geometry_msgs/msg/Twist", linear=vec(x=linear_x), angular=vec(z=angular_z))


def action_msg(kit: MessageKit, action: Action) -> Any:
    return kit.new("std_msgs/msg/UInt8", data=int(action))


def action_from_msg(msg: Any) -> Action:
    try:
        return Action(int(msg.data))
    except ValueError:
        allowed = ", ".join(f"{a.value} {a.name}" for a in Action)
        raise MessageError(f"discrete action {msg.data} is not one of {allowed}") from None


def string_msg(kit: MessageKit, text: str) -> Any:
    return kit.new("std_msgs/msg/String", data=text)


def json_msg(kit: MessageKit, record: Any) -> Any:
    """A ``std_msgs/String`` holding one compact JSON document (keys sorted: byte-stable)."""
    return string_msg(kit, json.dumps(record, sort_keys=True, separators=(",", ":"), allow_nan=False))


def bool_msg(kit: MessageKit, value: bool) -> Any:
    return kit.new("std_msgs/msg/Bool", data=bool(value))


# --- occupancy grid ------------------------------------------------------------------------


@dataclass(frozen=True)
class GridExport:
    """An explored bounding box of the occupancy map as the mapping layer exports it.

    ``data`` is int8 (-1 unknown, 0..100 occupancy percent), row-major with row = y and
    column = x from the corner cell at ``origin`` (world x, y of that cell's corner), which is
    exactly ``nav_msgs/OccupancyGrid`` order.
    """

    data: np.ndarray
    origin: tuple[float, float]
    resolution: float
    width: int
    height: int

    @classmethod
    def of(cls, export: tuple | GridExport) -> GridExport:
        """From the mapping layer's ``(data, origin, resolution, width, height)`` tuple."""
        if isinstance(export, GridExport):
            return export
        try:
            data, origin, resolution, width, height = export
        except (TypeError, ValueError):
            raise MessageError(
                "occupancy export must be (int8 data, (origin_x, origin_y), resolution, width, height)"
            ) from None
        return cls(
            np.asarray(data), (float(origin[0]), float(origin[1])), float(resolution), int(width), int(height)
        )

    def validated(self) -> np.ndarray:
        """The data as a flat int8 array, after checking size, dtype and values."""
        d = self.data
        if self.width <= 0 or self.height <= 0:
            raise MessageError(
                f"occupancy export is {self.width}x{self.height}: width and height must be > 0"
            )
        if not (self.resolution > 0 and math.isfinite(self.resolution)):
            raise MessageError(f"occupancy export resolution {self.resolution} must be a positive number")
        if d.size != self.width * self.height:
            raise MessageError(
                f"occupancy export has {d.size} cells (shape {d.shape}) but width x height is "
                f"{self.width} x {self.height} = {self.width * self.height}"
            )
        if d.ndim == 2 and d.shape != (self.height, self.width):
            raise MessageError(
                f"occupancy export shape {d.shape} is not (height, width) = {self.height, self.width}"
            )
        if d.dtype != np.int8:
            raise MessageError(f"occupancy export data must be int8, got {d.dtype}")
        bad = (d < -1) | (d > 100)
        if bad.any():
            i = int(np.flatnonzero(bad.ravel())[0])
            raise MessageError(f"occupancy export cell {i} is {int(d.ravel()[i])}: allowed -1 or 0..100")
        return np.ascontiguousarray(d).ravel()


def occupancy_grid_msg(kit: MessageKit, export: tuple | GridExport, ns: int, frame_id: str) -> Any:
    g = GridExport.of(export)
    flat = g.validated()
    stamp = time_msg(kit, ns)
    info = kit.new(
        "nav_msgs/msg/MapMetaData",
        map_load_time=stamp,
        resolution=g.resolution,
        width=g.width,
        height=g.height,
        origin=pose_msg(kit, g.origin[0], g.origin[1]),
    )
    return kit.new(
        "nav_msgs/msg/OccupancyGrid",
        header=kit.new("std_msgs/msg/Header", stamp=time_msg(kit, ns), frame_id=frame_id),
        info=info,
        data=kit.seq(flat),
    )


def occupancy_from_msg(msg: Any) -> GridExport:
    info = msg.info
    o = info.origin
    if abs(yaw_from_quaternion(o.orientation.x, o.orientation.y, o.orientation.z, o.orientation.w)) > 1e-9:
        raise MessageError("occupancy grid origin is rotated: only axis-aligned maps are supported")
    data = np.frombuffer(memoryview(msg.data).cast("B"), dtype=np.int8).copy()
    out = GridExport(
        data.reshape(int(info.height), int(info.width)) if data.size == info.width * info.height else data,
        (float(o.position.x), float(o.position.y)),
        float(info.resolution),
        int(info.width),
        int(info.height),
    )
    out.validated()
    return out


def grid_export(ros) -> GridExport:
    """An ``edge.mapping.occupancy.RosOccupancy`` (the explored bounding box) as an export."""
    data = np.asarray(ros.data, dtype=np.int8).reshape(ros.height, ros.width)
    return GridExport(data, (ros.origin_x, ros.origin_y), ros.resolution, ros.width, ros.height)


# --- images and camera info ----------------------------------------------------------------

# encoding -> (dtype, channels)
_ENCODINGS = {
    "rgb8": (np.uint8, 3),
    "bgr8": (np.uint8, 3),
    "rgba8": (np.uint8, 4),
    "bgra8": (np.uint8, 4),
    "mono8": (np.uint8, 1),
    "8UC1": (np.uint8, 1),
    "8UC3": (np.uint8, 3),
    "mono16": (np.uint16, 1),
    "16UC1": (np.uint16, 1),
    "32FC1": (np.float32, 1),
}


def image_msg(kit: MessageKit, image: np.ndarray, ns: int, frame_id: str, encoding: str) -> Any:
    """``sensor_msgs/Image`` from an (H, W) or (H, W, C) array, little-endian, no row padding."""
    if encoding not in _ENCODINGS:
        raise MessageError(f"image encoding {encoding!r} is not one of {', '.join(_ENCODINGS)}")
    dtype, ch = _ENCODINGS[encoding]
    a = np.asarray(image)
    if a.dtype != dtype or (a.shape[2] if a.ndim == 3 else 1) != ch or a.ndim not in (2, 3):
        raise MessageError(
            f"a {encoding} image needs a {np.dtype(dtype)} array with {ch} channel(s), "
            f"got {a.dtype} {a.shape}"
        )
    a = np.ascontiguousarray(a.astype(a.dtype.newbyteorder("<"), copy=False))
    h, w = a.shape[:2]
    return kit.new(
        "sensor_msgs/msg/Image",
        header=header(kit, ns, frame_id),
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=0,
        step=w * ch * a.itemsize,
        data=kit.seq(a.view(np.uint8).ravel()),
    )


def image_from_msg(msg: Any) -> tuple[np.ndarray, str]:
    """(array, encoding); colour images come back as RGB (bgr8/bgra8 are converted)."""
    enc = msg.encoding
    if enc not in _ENCODINGS:
        raise MessageError(
            f"image encoding {enc!r} is not supported: expected one of {', '.join(_ENCODINGS)}"
        )
    dtype, ch = _ENCODINGS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    item = np.dtype(dtype).itemsize
    raw = np.frombuffer(memoryview(msg.data).cast("B"), dtype=np.uint8)
    if h <= 0 or w <= 0 or step < w * ch * item or raw.size < h * step:
        raise MessageError(f"image {w}x{h} {enc}: step {step} and {raw.size} data bytes do not fit")
    rows = raw[: h * step].reshape(h, step)[:, : w * ch * item]
    dt = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    a = np.ascontiguousarray(rows).view(dt).reshape((h, w, ch) if ch > 1 else (h, w)).astype(dtype)
    if enc in ("bgr8", "bgra8"):
        a = np.ascontiguousarray(a[..., [2, 1, 0]])
    elif enc == "rgba8":
        a = np.ascontiguousarray(a[..., :3])
    return a, enc


def depth_from_msg(msg: Any) -> np.ndarray:
    """Depth in metres (float32, 0 = no return) from 16UC1/mono16 millimetres or 32FC1 metres."""
    a, enc = image_from_msg(msg)
    if enc in ("16UC1", "mono16"):
        return a.astype(np.float32) * np.float32(0.001)
    if enc == "32FC1":
        return np.where(np.isfinite(a), a, 0.0).astype(np.float32)
    raise MessageError(f"depth image encoding {enc!r}: expected 16UC1 (mm), mono16 (mm) or 32FC1 (m)")


def camera_info_msg(kit: MessageKit, intr: Intrinsics, ns: int, frame_id: str) -> Any:
    k = np.array([intr.fx, 0.0, intr.cx, 0.0, intr.fy, intr.cy, 0.0, 0.0, 1.0])
    p = np.array([intr.fx, 0.0, intr.cx, 0.0, 0.0, intr.fy, intr.cy, 0.0, 0.0, 0.0, 1.0, 0.0])
    return kit.new(
        "sensor_msgs/msg/CameraInfo",
        header=header(kit, ns, frame_id),
        height=intr.height,
        width=intr.width,
        distortion_model="plumb_bob",
        d=kit.seq(np.zeros(5)),
        k=k,
        r=np.eye(3).ravel(),
        p=p,
        binning_x=0,
        binning_y=0,
        roi=kit.new(
            "sensor_msgs/msg/RegionOfInterest", x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        ),
    )


def intrinsics_from_camera_info(msg: Any) -> Intrinsics:
    k = np.asarray(msg.k, dtype=np.float64)
    try:
        return Intrinsics.from_realsense(msg.width, msg.height, k[0], k[4], k[2], k[5])
    except ValueError as exc:
        raise MessageError(f"camera_info: {exc}") from None


# --- goal-finding overlays -----------------------------------------------------------------


def _color(kit: MessageKit, r: float, g: float, b: float, a: float = 1.0) -> Any:
    return kit.new("std_msgs/msg/ColorRGBA", r=float(r), g=float(g), b=float(b), a=float(a))


def _vec(kit: MessageKit, x: float, y: float, z: float) -> Any:
    return kit.new("geometry_msgs/msg/Vector3", x=float(x), y=float(y), z=float(z))


def _point(kit: MessageKit, x: float, y: float, z: float) -> Any:
    return kit.new("geometry_msgs/msg/Point", x=float(x), y=float(y), z=float(z))


def _marker(kit: MessageKit, hdr: Any, ns: str, mid: int, mtype: int, action: int = 0, **kw: Any) -> Any:
    empty = kit.seq(np.zeros(0, np.uint8))
    fields = {
        "header": hdr,
        "ns": ns,
        "id": mid,
        "type": mtype,
        "action": action,
        "pose": pose_msg(kit, 0.0, 0.0),
        "scale": _vec(kit, 1.0, 1.0, 1.0),
        "color": _color(kit, 1, 1, 1),
        "lifetime": kit.new("builtin_interfaces/msg/Duration", sec=0, nanosec=0),
        "frame_locked": False,
        "points": [],
        "colors": [],
        "texture_resource": "",
        "texture": kit.new("sensor_msgs/msg/CompressedImage", header=hdr, format="", data=empty),
        "uv_coordinates": [],
        "text": "",
        "mesh_resource": "",
        "mesh_file": kit.new(
            "visualization_msgs/msg/MeshFile", filename="", data=kit.seq(np.zeros(0, np.uint8))
        ),
        "mesh_use_embedded_materials": False,
    }
    fields.update(kw)
    return kit.new("visualization_msgs/msg/Marker", **fields)


# visualization_msgs/Marker constants
SPHERE, CUBE_LIST, SPHERE_LIST, TEXT_VIEW_FACING, DELETEALL = 2, 6, 7, 9, 3


def targets_marker_array(kit: MessageKit, snap: Any, ns: int, frame_id: str) -> Any:
    """``/map/targets`` from a ``MapSnapshot``: a DELETEALL, then the frontier anchors (ns
    "frontiers", blue spheres), the current target (ns "target": a green sphere and its kind as
    text) and the goal candidates (ns "goal_candidates", one yellow cube per cell)."""
    hdr = header(kit, ns, frame_id)
    markers = [_marker(kit, hdr, "", 0, SPHERE, action=DELETEALL)]
    if snap.frontiers:
        markers.append(
            _marker(
                kit,
                hdr,
                "frontiers",
                0,
                SPHERE_LIST,
                scale=_vec(kit, 0.25, 0.25, 0.25),
                color=_color(kit, 0.2, 0.4, 1.0),
                points=[_point(kit, x, y, 0.1) for x, y in snap.frontiers],
            )
        )
    if snap.target is not None:
        x, y = snap.target
        markers.append(
            _marker(
                kit,
                hdr,
                "target",
                0,
                SPHERE,
                pose=pose_msg(kit, x, y, z=0.2),
                scale=_vec(kit, 0.45, 0.45, 0.45),
                color=_color(kit, 0.1, 0.9, 0.1, 0.8),
            )
        )
        markers.append(
            _marker(
                kit,
                hdr,
                "target",
                1,
                TEXT_VIEW_FACING,
                pose=pose_msg(kit, x, y, z=0.6),
                scale=_vec(kit, 0.0, 0.0, 0.25),
                text=snap.target_kind or "target",
            )
        )
    if snap.goal_candidates:
        r = snap.resolution_m
        markers.append(
            _marker(
                kit,
                hdr,
                "goal_candidates",
                0,
                CUBE_LIST,
                scale=_vec(kit, r, r, 0.05),
                color=_color(kit, 1.0, 0.85, 0.0, 0.9),
                points=[_point(kit, x, y, 0.0) for x, y in snap.goal_candidates],
            )
        )
    return kit.new("visualization_msgs/msg/MarkerArray", markers=markers)


# --- status --------------------------------------------------------------------------------

OK, WARN, ERROR, STALE = 0, 1, 2, 3


def diagnostics_msg(
    kit: MessageKit,
    ns: int,
    name: str,
    level: int,
    message: str,
    values: dict[str, Any],
    hardware_id: str = "",
) -> Any:
    """``diagnostic_msgs/DiagnosticArray`` with one status; values are stringified (JSON for
    non-strings) so rqt_robot_monitor shows them as they are."""
    kvs = [
        kit.new(
            "diagnostic_msgs/msg/KeyValue",
            key=str(k),
            value=v if isinstance(v, str) else json.dumps(v, sort_keys=True),
        )
        for k, v in values.items()
    ]
    status = kit.new(
        "diagnostic_msgs/msg/DiagnosticStatus",
        level=kit.byte(level),
        name=name,
        message=message,
        hardware_id=hardware_id,
        values=kvs,
    )
    return kit.new("diagnostic_msgs/msg/DiagnosticArray", header=header(kit, ns, ""), status=[status])
