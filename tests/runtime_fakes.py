"""A robot in a box world on a manual clock, for the runtime's tests: a camera (frames at ``fps``),
motion capture (poses at ``pose_hz``) and a base that executes discrete actions, each switchable
off to simulate a dropout; plus helpers that step the clock while the pipeline catches up."""

from __future__ import annotations

import asyncio
import math
import time

from edge.config.schema import EdgeConfig
from edge.decision.actions import Action
from edge.demo.boxworld import Box, move, render, room_walls
from edge.geometry.transforms import CameraMount, Pose2D
from edge.mapping.frame import intrinsics_from_config
from edge.runtime.clock import ManualClock
from edge.runtime.interfaces import ActionCommand, CameraFrame, EStopState, PoseSample, RuntimeEvents


def two_rooms() -> list[Box]:
    boxes = room_walls(-3.0, -3.0, 5.0, 3.0, 2.5)
    boxes.append(Box(1.0, -3.0, 0.0, 1.1, -0.5, 2.5, id=50, label="wall"))
    boxes.append(Box(1.0, 0.5, 0.0, 1.1, 3.0, 2.5, id=51, label="wall"))
    boxes.append(Box(3.5, 1.5, 0.0, 4.0, 2.0, 0.8, id=7, label="chair"))
    return boxes


class BoxRobot:
    """FrameSource + PoseSource + ActionSink in one, all on the same manual clock."""

    name = "box-robot"

    def __init__(self, cfg: EdgeConfig, clock: ManualClock, fps: float = 15.0, pose_hz: float = 50.0):
        self.cfg, self.clock, self.fps, self.pose_hz = cfg, clock, fps, pose_hz
        self.boxes = two_rooms()
        self.pose = Pose2D(-1.5, 0.0, 0.0)
        self.intr = intrinsics_from_config(cfg)
        self.mount = CameraMount.from_config(cfg.camera)
        self.camera_on = True
        self.mocap_on = True
        self.pose_offset_s = 0.0  # a clock offset between mocap and camera stamps
        self.attach_pose = False
        self.commands: list[ActionCommand] = []
        self.sent_at: list[float] = []
        self.holds: list[tuple[float, str]] = []
        self.closed = 0
        self.started = self.stopped = False
        self._cache = None
        self._seq = 0

    async def start(self) -> None:
        self.started = True

    async def stop(self) -> None:
        self.stopped = True

    def _depth(self):
        if self._cache is None or self._cache[0] != self.pose:
            depth, _ = render(
                self.boxes, self.intr, self.mount, self.pose, max_range=self.cfg.camera.max_depth_m + 3
            )
            self._cache = (self.pose, depth)
        return self._cache[1]

    async def frames(self):
        t = self.clock.now()
        while True:
            t += 1.0 / self.fps
            await self.clock.sleep_until(t)
            if not self.camera_on:
                continue
            self._seq += 1
            now = self.clock.now()
            pose = PoseSample(self.pose, now) if self.attach_pose else None
            yield CameraFrame(None, self._depth(), now, self.intr, self._seq, pose=pose)

    async def poses(self):
        t = self.clock.now()
        while True:
            t += 1.0 / self.pose_hz
            await self.clock.sleep_until(t)
            if self.mocap_on:
                yield PoseSample(self.pose, self.clock.now() + self.pose_offset_s)

    def send(self, command: ActionCommand) -> None:
        if self.closed:
            raise AssertionError("send after close")
        self.commands.append(command)
        self.sent_at.append(self.clock.now())
        if command.action in (Action.FORWARD, Action.TURN_LEFT, Action.TURN_RIGHT):
            nav = self.cfg.nav
            self.pose = move(
                self.boxes,
                self.pose,
                int(command.action),
                nav.forward_m,
                math.radians(nav.turn_deg),
                nav.robot_radius_m,
            )

    def hold(self, reason: str) -> None:
        self.holds.append((self.clock.now(), reason))

    def close(self) -> None:
        self.closed += 1


class ScriptedEStop:
    """An e-stop whose state the test sets."""

    name = "test-estop"

    def __init__(self):
        self.queue: asyncio.Queue[EStopState] = asyncio.Queue()

    def set(self, engaged: bool, reason: str = "") -> None:
        self.queue.put_nowait(EStopState(engaged, reason))

    async def states(self):
        while True:
            yield await self.queue.get()


class Recorder(RuntimeEvents):
    def __init__(self):
        self.goals, self.actions, self.maps, self.statuses, self.frames, self.poses = [], [], [], [], 0, 0
        self.perceptions = []

    def on_frame(self, frame):
        self.frames += 1

    def on_pose(self, sample):
        self.poses += 1

    def on_goal(self, event):
        self.goals.append(event)

    def on_perception(self, record):
        self.perceptions.append(record)

    def on_action(self, command):
        self.actions.append(command)

    def on_map(self, snapshot):
        self.maps.append(snapshot)

    def on_status(self, status):
        self.statuses.append(status)


async def settle(rt, timeout: float = 10.0) -> None:
    """Let every task run until no stage has work in flight (executor jobs finish in real time)."""
    t0 = time.monotonic()
    while True:
        for _ in range(8):
            await asyncio.sleep(0)
        if not any(rt.stats[n].busy_since is not None for n in ("perception", "mapping")):
            for _ in range(8):
                await asyncio.sleep(0)
            if not any(rt.stats[n].busy_since is not None for n in ("perception", "mapping")):
                return
        if time.monotonic() - t0 > timeout:
            raise AssertionError("the pipeline did not settle")
        await asyncio.sleep(0.002)


async def advance(clock: ManualClock, rt, seconds: float, dt: float = 1 / 60) -> None:
    """Move fake time forward in small steps, letting the pipeline catch up after each."""
    end = clock.now() + seconds
    while clock.now() < end - 1e-9:
        clock.set(min(end, clock.now() + dt))
        await settle(rt)


def async_test(fn):
    """Run an ``async def`` test on a fresh event loop (no pytest plugin needed)."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        return asyncio.run(fn(*args, **kwargs))

    return wrapper
