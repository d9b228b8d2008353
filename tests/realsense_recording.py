"""Make librealsense recordings without a camera: rs.software_device frames through rs.recorder.

The recorder writes what the SDK would have written for a real device (librealsense 2.59: a ROS 2
sqlite ``.db3``), so playback in the tests goes through the real ``rs.pipeline``.
"""

from __future__ import annotations

import gc
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from edge.runtime.sources.realsense import import_pyrealsense2

rs = import_pyrealsense2()  # after rclpy, never before it


@dataclass(frozen=True)
class StreamSpec:
    width: int
    height: int
    fx: float
    fy: float
    ppx: float
    ppy: float


def _intrinsics(s: StreamSpec) -> rs.intrinsics:
    i = rs.intrinsics()
    i.width, i.height, i.fx, i.fy, i.ppx, i.ppy = s.width, s.height, s.fx, s.fy, s.ppx, s.ppy
    i.model = rs.distortion.none
    i.coeffs = [0.0] * 5
    return i


def record(
    path: Path,
    depth_mm: list[np.ndarray],
    rgb: list[np.ndarray],
    depth_spec: StreamSpec,
    color_spec: StreamSpec,
    fps: int = 15,
    t0_ms: float = 1000.0,
    translation: tuple[float, float, float] = (0.0, 0.0, 0.0),
    domain=rs.timestamp_domain.hardware_clock,
    pace_s: float = 0.005,
) -> list[float]:
    """Record one (depth, colour) frameset per entry; return the stamps (ms) given to the SDK."""
    dev = rs.software_device()
    dev.register_info(rs.camera_info.name, "Software D455")
    dev.register_info(rs.camera_info.serial_number, "000000000001")
    ds, cs = dev.add_sensor("Stereo Module"), dev.add_sensor("RGB Camera")
    vs = rs.video_stream()
    vs.type, vs.index, vs.uid, vs.fps, vs.bpp, vs.fmt = rs.stream.depth, 0, 0, fps, 2, rs.format.z16
    vs.width, vs.height, vs.intrinsics = depth_spec.width, depth_spec.height, _intrinsics(depth_spec)
    dprof = ds.add_video_stream(vs)
    ds.add_read_only_option(rs.option.depth_units, 0.001)
    cv = rs.video_stream()
    cv.type, cv.index, cv.uid, cv.fps, cv.bpp, cv.fmt = rs.stream.color, 0, 1, fps, 3, rs.format.rgb8
    cv.width, cv.height, cv.intrinsics = color_spec.width, color_spec.height, _intrinsics(color_spec)
    cprof = cs.add_video_stream(cv)
    ext = rs.extrinsics()
    ext.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    ext.translation = list(translation)
    dprof.register_extrinsics_to(cprof, ext)
    dev.create_matcher(rs.matchers.dlr_c)
    recorder = rs.recorder(str(path), dev)
    queue = rs.frame_queue(len(depth_mm) * 2 + 2)
    ds.open(dprof)
    cs.open(cprof)
    ds.start(queue)
    cs.start(queue)
    stamps = []
    for i, (d, c) in enumerate(zip(depth_mm, rgb, strict=True)):
        t = t0_ms + i * 1000.0 / fps
        stamps.append(t)
        for sensor, prof, pixels, bpp in ((ds, dprof, d, 2), (cs, cprof, c, 3)):
            f = rs.software_video_frame()
            f.pixels = np.ascontiguousarray(pixels)
            f.bpp = bpp
            f.stride = bpp * pixels.shape[1]
            f.timestamp = t
            f.domain = domain
            f.frame_number = i
            f.profile = prof.as_video_stream_profile()
            if sensor is ds:
                f.depth_units = 0.001
            sensor.on_video_frame(f)
        time.sleep(pace_s)
    for s in (ds, cs):
        s.stop()
        s.close()
    # The file is complete only once the recorder is destroyed; nothing else may keep it alive.
    del recorder, f, queue, ds, cs, dprof, cprof, dev
    gc.collect()
    return stamps
