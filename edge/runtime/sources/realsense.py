"""Intel RealSense frames: a live camera, or a librealsense recording played back through the same SDK path.

Both go through one ``rs.pipeline``: the only difference is whether the config names a device
(and its streams) or a file (``enable_device_from_file``). Per frameset: the enabled depth
filters in the SDK's recommended order (threshold, spatial and temporal in the disparity domain,
hole filling), depth
aligned to colour (``rs.align``), depth scaled to metres with the device's depth units, and the
colour stream's intrinsics as the device reports them (after alignment they describe depth too).

Stamps. Live, the sensors' ``global_time_enabled`` maps device time onto the host clock, so
stamps are Unix seconds like ROS time. A recording keeps the stamps it was recorded with.

librealsense 2.59 records ROS 2 sqlite files (``.db3``). Its playback drops the first frameset.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import datetime
import logging
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import numpy as np

from edge.config.names import REALSENSE_FILTERS
from edge.config.schema import EdgeConfig
from edge.geometry.intrinsics import Intrinsics
from edge.runtime.errors import SourceError
from edge.runtime.interfaces import CameraFrame
from edge.runtime.sources.db3_index import RecordedFrames, damaged_index, read_recorded_frames

log = logging.getLogger("edge.runtime.realsense")
PLAYBACK_POLL_MS = 50  # how often a playback that may have stopped is looked at
END_SLACK_NS = 300_000_000  # real time: a stop this close to the last frame is the end

FILTERS = REALSENSE_FILTERS


def import_pyrealsense2():
    """pyrealsense2, imported after the ROS 2 middleware when that is installed.

    The wheel links its own Fast DDS (librealsense's DDS devices) and exports its unique symbols; if
    it is loaded first, the ROS 2 node's Fast DDS binds to them and the process crashes at exit
    (reproduced: import pyrealsense2, then an rclpy node -> SIGSEGV on exit). Loading rclpy first
    keeps the two apart.
    """
    with contextlib.suppress(ImportError):
        import rclpy  # noqa: F401
    import pyrealsense2

    return pyrealsense2


def _rs():
    try:
        rs = import_pyrealsense2()
    except ImportError as exc:  # the extra is missing, or libusb-1.0 is not installed
        raise SourceError(
            f"RealSense: pyrealsense2 does not import ({exc}); install the 'realsense' extra and libusb-1.0-0"
        ) from None
    return rs


def parse_filters(spec: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in spec.split(",") if n.strip())
    for n in names:
        if n not in FILTERS:
            raise SourceError(
                f"config error: realsense.filters = {spec!r}: unknown filter {n!r}; expected some of "
                + ", ".join(FILTERS)
            )
    if len(set(names)) != len(names):
        raise SourceError(f"config error: realsense.filters = {spec!r}: a filter is listed twice")
    return names


class RealSenseCamera:
    """Blocking SDK side: ``open`` -> ``read`` ... -> ``close``. ``read`` returns None at the end
    of a recording."""

    def __init__(self, cfg: EdgeConfig, playback: str | Path | None = None, real_time: bool = False):
        self.cfg = cfg
        self.playback = None if playback is None else Path(playback)
        self.real_time = real_time
        self.filter_names = parse_filters(cfg.realsense.filters)
        self.intrinsics: Intrinsics | None = None
        self.device_name = ""
        self._pipe: Any = None
        self._seq = 0
        self._last_depth: int | None = None
        self._playback: Any = None
        self._rcfg: Any = None
        # Playback: the file's depth frames, the last one delivered, where (file ns) and when
        # (monotonic s) the playback last started, and the damaged frames skipped.
        self._recorded: RecordedFrames | None = None
        self._last_index: int | None = None
        self._last_stamp: float | None = None
        self._started: tuple[int, float] = (0, 0.0)
        self._damaged: set[int] = set()  # frames skipped, by index in the file
        self._damage_events = 0
        self._skipped_after: int | None = None  # the last delivered frame at the previous skip

    # --- set-up ----------------------------------------------------------------------------

    def open(self) -> Intrinsics:
        rs = _rs()
        rcfg = rs.config()
        if self.playback is not None:
            if not self.playback.is_file():
                raise SourceError(f"RealSense playback: {self.playback} does not exist")
            rcfg.enable_device_from_file(str(self.playback), repeat_playback=False)
            self._recorded = read_recorded_frames(self.playback)
        else:
            self._configure_live(rs, rcfg)
        self._rcfg = rcfg
        self._pipe = rs.pipeline()
        try:
            profile = self._pipe.start(rcfg)
        except RuntimeError as exc:
            self._pipe = None
            what = f"playback of {self.playback}" if self.playback else "camera"
            raise SourceError(f"RealSense {what} did not start: {exc}") from None
        device = profile.get_device()
        self.device_name = (
            device.get_info(rs.camera_info.name) if device.supports(rs.camera_info.name) else ""
        )
        if self.playback is not None:
            self._playback = device.as_playback()
            self._playback.set_real_time(self.real_time)
            self._started = (0, time.monotonic())
        else:
            for sensor in device.query_sensors():
                if sensor.supports(rs.option.global_time_enabled):
                    sensor.set_option(rs.option.global_time_enabled, 1)
        try:
            color = profile.get_stream(rs.stream.color).as_video_stream_profile()
            profile.get_stream(rs.stream.depth)
        except RuntimeError:
            self.close()
            raise SourceError(
                f"RealSense {self.playback or 'camera'}: needs both a depth and a colour stream"
            ) from None
        ci = color.get_intrinsics()
        self.intrinsics = Intrinsics.from_realsense(ci.width, ci.height, ci.fx, ci.fy, ci.ppx, ci.ppy)
        self._align = rs.align(rs.stream.color)
        self._filters = self._build_filters(rs)
        return self.intrinsics

    def _configure_live(self, rs, rcfg) -> None:
        devices = rs.context().query_devices()
        serials = [d.get_info(rs.camera_info.serial_number) for d in devices]
        if not serials:
            raise SourceError(
                "RealSense: no camera connected (check the USB 3 cable and `rs-enumerate-devices`)"
            )
        want = self.cfg.realsense.serial
        if want and want not in serials:
            raise SourceError(f"RealSense: no camera with serial {want!r}; connected: {', '.join(serials)}")
        if want:
            rcfg.enable_device(want)
        cam, fps = self.cfg.camera, self.cfg.realsense.fps
        rcfg.enable_stream(rs.stream.depth, cam.width, cam.height, rs.format.z16, fps)
        rcfg.enable_stream(rs.stream.color, cam.width, cam.height, rs.format.rgb8, fps)

    def _build_filters(self, rs) -> list:
        """The enabled filters in the SDK's recommended order, whatever order the config lists."""
        c, on = self.cfg.realsense, set(self.filter_names)
        out = []
        if "threshold" in on:
            out.append(rs.threshold_filter(self.cfg.camera.min_depth_m, c.max_range_m))
        if on & {"spatial", "temporal"}:
            out.append(rs.disparity_transform(True))
            if "spatial" in on:
                f = rs.spatial_filter()
                f.set_option(rs.option.filter_smooth_alpha, c.spatial_alpha)
                f.set_option(rs.option.filter_smooth_delta, c.spatial_delta)
                out.append(f)
            if "temporal" in on:
                f = rs.temporal_filter()
                f.set_option(rs.option.filter_smooth_alpha, c.temporal_alpha)
                f.set_option(rs.option.filter_smooth_delta, c.temporal_delta)
                out.append(f)
            out.append(rs.disparity_transform(False))
        if "hole_filling" in on:
            out.append(rs.hole_filling_filter(c.hole_filling_mode))
        return out

    # --- frames ----------------------------------------------------------------------------

    def read(self) -> CameraFrame | None:
        """The next frameset whose depth and colour were taken together (stamps within half a
        frame period), each depth frame once: the SDK's syncer also emits a set whenever either
        stream alone has a new frame, pairing it with the other stream's previous one."""
        if self._pipe is None:
            raise RuntimeError("RealSenseCamera.read before open")
        timeout_ms = int(self.cfg.realsense.frame_timeout_s * 1000)
        if self._playback is not None:  # poll: a stopped playback is seen within one poll
            timeout_ms = min(timeout_ms, PLAYBACK_POLL_MS)
        patience = 10 * max(1, int(self.cfg.realsense.frame_timeout_s * 1000) // timeout_ms)
        half_period_ms = 500.0 / self.cfg.realsense.fps
        waits = 0
        while True:
            ok, frames = self._pipe.try_wait_for_frames(timeout_ms)
            if not ok:
                waits += 1
                if self._playback is not None and (self._played_out() or waits >= patience):
                    if self._played_out() and self._skip_damage():
                        waits = 0
                        continue
                    return None
                if self._playback is not None:
                    continue  # a busy machine, not the end of the file
                raise SourceError(f"RealSense: no frameset for {self.cfg.realsense.frame_timeout_s:g} s")
            depth, color = frames.get_depth_frame(), frames.get_color_frame()
            if not depth or not color or depth.get_frame_number() == self._last_depth:
                continue
            if abs(depth.get_timestamp() - color.get_timestamp()) > half_period_ms:
                continue
            if self._last_stamp is not None and depth.get_timestamp() <= self._last_stamp:
                continue  # after a skip: never a frame twice, never one out of order
            self._last_depth = depth.get_frame_number()
            self._last_stamp = depth.get_timestamp()
            if self._recorded is not None:
                self._last_index = self._recorded.index_of(self._last_stamp)
            break
        for f in self._filters:
            frames = f.process(frames).as_frameset()
        frames = self._align.process(frames)
        depth, color = frames.get_depth_frame(), frames.get_color_frame()
        units = depth.get_units()
        d = np.asanyarray(depth.get_data()).astype(np.float32) * np.float32(units)
        rgb = np.array(np.asanyarray(color.get_data()), dtype=np.uint8, copy=True)
        if rgb.shape[:2] != d.shape:
            raise SourceError(f"RealSense: colour {rgb.shape[:2]} and aligned depth {d.shape} differ")
        intr = self.intrinsics
        if d.shape != (intr.height, intr.width):
            raise SourceError(
                f"RealSense: frame {d.shape[::-1]} does not match intrinsics {intr.width}x{intr.height}"
            )
        frame = CameraFrame(
            rgb=rgb, depth=d, stamp=depth.get_timestamp() / 1000.0, intrinsics=intr, seq=self._seq
        )
        self._seq += 1
        return frame

    @property
    def bad_frames(self) -> int:
        """Damaged places a playback skipped: a run of frames the SDK could not get past counts
        once (each restart that delivered nothing moved one frame further on)."""
        return self._damage_events

    def _skip_damage(self) -> bool:
        """The SDK stops a playback at the first frame it cannot decode. Before the end of the
        file, count that frame (``damaged_index``), restart the playback past it and go on (True);
        at the end, False. Frames are only ever delivered in order, none twice; the frame after a
        damaged one is lost with it (the SDK resumes one frame after the place sought)."""
        rec, last = self._recorded, self._last_index
        if rec is None or last is None:
            return False
        reached = None
        if self.real_time:  # the playback kept the recorded pace from where it last started
            at, since = self._started
            reached = at + (time.monotonic() - since - PLAYBACK_POLL_MS / 1000) * 1e9
            if reached >= rec.at_ns[-1] - END_SLACK_NS:
                return False  # it reached the end (frames nobody took in time were dropped)
        elif last >= len(rec) - 1:
            return False
        k = damaged_index(rec, last, reached, self._damaged)
        if k >= len(rec):
            return False
        self._damaged.add(k)
        if self._skipped_after != last:  # a new damaged place, not a retry past the same one
            self._skipped_after = last
            self._damage_events += 1
            log.warning(
                "RealSense playback %s: frame %d of %d (%.3f s into the file) is damaged: skipped (%d)",
                self.playback.name,
                k,
                len(rec),
                rec.at_ns[k] / 1e9,
                self._damage_events,
            )
        if k + 1 >= len(rec):
            return False
        # The SDK resumes with the frame after the one sought (measured: any earlier place plays the
        # damaged frame again), so frame k + 1 is lost with it: the price of going on.
        target = rec.at_ns[k + 1]
        with contextlib.suppress(RuntimeError):
            self._pipe.stop()
        profile = self._pipe.start(self._rcfg)
        self._playback = profile.get_device().as_playback()
        self._playback.set_real_time(self.real_time)
        self._playback.pause()
        self._playback.seek(datetime.timedelta(microseconds=target / 1000))
        self._playback.resume()
        rs, deadline = _rs(), time.monotonic() + 1.0
        while self._playback.current_status() != rs.playback_status.playing and time.monotonic() < deadline:
            time.sleep(0.005)  # a restarted playback reads 'stopped' until it plays again
        self._started = (target, time.monotonic())
        return True

    def _played_out(self) -> bool:
        rs = _rs()
        return self._playback.current_status() == rs.playback_status.stopped

    def close(self) -> None:
        if self._pipe is not None:
            with contextlib.suppress(RuntimeError):  # already stopped by the SDK
                self._pipe.stop()
            self._pipe = None


class RealSenseSource:
    """The FrameSource: a live camera (``recording=None``) or a ``.db3`` recording.

    The SDK blocks, so reads run on a thread of the source's own. A recording plays at its recorded
    rate by default, as the camera would deliver it (frames the pipeline does not take in time are
    superseded); ``real_time=False`` plays it without drops as fast as the pipeline takes frames.
    """

    def __init__(self, cfg: EdgeConfig, recording: str | Path | None = None, real_time: bool = True):
        self.camera = RealSenseCamera(cfg, recording, real_time)
        self.name = "realsense" if recording is None else f"playback:{Path(recording).name}"
        self._pool: concurrent.futures.ThreadPoolExecutor | None = None
        self._first: CameraFrame | None = None

    @property
    def intrinsics(self) -> Intrinsics | None:
        return self.camera.intrinsics

    @property
    def bad_frames(self) -> int:
        """Damaged frames a playback skipped (0 live)."""
        return self.camera.bad_frames

    async def start(self) -> None:
        self._pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="realsense")
        loop = asyncio.get_running_loop()
        await loop.run_in_executor(self._pool, self.camera.open)
        # "No camera" includes a camera that opens but sends nothing: wait for the first frame here.
        self._first = await loop.run_in_executor(self._pool, self.camera.read)
        if self._first is None:
            raise SourceError(f"RealSense {self.camera.playback}: the recording holds no frames")

    async def frames(self) -> AsyncIterator[CameraFrame]:
        if self._pool is None:
            raise RuntimeError("RealSenseSource.frames before start")
        loop = asyncio.get_running_loop()
        if self._first is not None:
            first, self._first = self._first, None
            yield first
        while True:
            frame = await loop.run_in_executor(self._pool, self.camera.read)
            if frame is None:
                return
            yield frame

    async def stop(self) -> None:
        if self._pool is not None:
            await asyncio.get_running_loop().run_in_executor(self._pool, self.camera.close)
            self._pool.shutdown(wait=True)
            self._pool = None
