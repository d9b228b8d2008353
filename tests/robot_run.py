"""``edge run`` with a stand-in camera, in this process (the ``FakeCamera`` class) or as a script
(``python tests/robot_run.py MODE ARGS...``: ``edge run ARGS`` with the camera in MODE, no ROS),
so a test can run the real command line as another user or kill it.

Modes: ``ok`` (frames without pose), ``with_pose`` (each frame carries a pose at the origin),
``other_clock`` (frames stamped on the Unix clock, their poses on a recording's time from 0),
``silent`` (opens, sends nothing), ``absent`` (no device)."""

from __future__ import annotations

import asyncio
import sys
import types
from pathlib import Path

import numpy as np

from edge.geometry.intrinsics import Intrinsics
from edge.geometry.transforms import Pose2D
from edge.runtime import errors
from edge.runtime.interfaces import CameraFrame, PoseSample


class FakeCamera:
    """Stands in for the RealSense source: ``mode`` decides how it fails."""

    mode = "ok"
    name = "fake-realsense"

    def __init__(self, cfg, recording=None, real_time=False):
        self.cfg = cfg

    async def start(self):
        if self.mode == "absent":
            raise errors.SourceError("no camera: no RealSense device connected")

    async def frames(self):
        intr = Intrinsics.from_hfov(self.cfg.camera.width, self.cfg.camera.height, 87.0)
        depth = np.full((intr.height, intr.width), 2.0, np.float32)
        for seq in range(10_000):
            await asyncio.sleep(0.02)
            if self.mode == "silent":
                continue
            stamp = seq * 0.02 + (1.7e9 if self.mode == "other_clock" else 0.0)
            pose = PoseSample(Pose2D(0, 0, 0), seq * 0.02 + 5.2) if self.mode != "ok" else None
            if self.mode == "with_pose":
                pose = PoseSample(Pose2D(0, 0, 0), stamp)
            yield CameraFrame(None, depth, stamp, intr, seq, pose=pose)

    async def stop(self):
        pass


def install(modules: dict) -> None:
    """Put the fake camera in place of the RealSense source and hide ROS, in ``modules``."""
    mod = types.ModuleType("edge.runtime.sources.realsense")
    mod.RealSenseSource = FakeCamera
    modules["edge.runtime.sources.realsense"] = mod
    modules["edge.runtime.ros"] = None


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from edge.cli import main

    FakeCamera.mode = sys.argv[1]
    install(sys.modules)
    sys.exit(main(["run", *sys.argv[2:]]))
