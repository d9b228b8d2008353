"""The sd_notify client against a real AF_UNIX datagram socket (path and abstract namespace), and
the watchdog: fed while mapping steps complete, not fed while a stage hangs."""

from __future__ import annotations

import asyncio
import os
import socket
import threading
import uuid

import pytest

from edge.runtime.clock import ManualClock
from edge.runtime.pipeline import Runtime
from edge.service.sdnotify import SdNotifier
from tests.helpers import make_cfg
from tests.runtime_fakes import BoxRobot, advance, async_test, settle


@pytest.fixture
def notify_socket(tmp_path):
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.setblocking(False)
    yield path, sock
    sock.close()


def drain(sock) -> list[str]:
    out = []
    while True:
        try:
            out.append(sock.recv(4096).decode())
        except BlockingIOError:
            return out


def test_messages_arrive_on_the_socket(notify_socket):
    path, sock = notify_socket
    n = SdNotifier.from_env({"NOTIFY_SOCKET": path})
    assert n.enabled and n.watchdog_interval_s is None
    assert n.ready("running") and n.watchdog() and n.status("goal chair\nline two") and n.stopping()
    assert drain(sock) == [
        "READY=1\nSTATUS=running",
        "WATCHDOG=1",
        "STATUS=goal chair line two",
        "STOPPING=1",
    ]
    with pytest.raises(ValueError, match="must be one line"):
        n.notify(READY="1\nX=2")


def test_abstract_namespace_socket():
    name = f"anygoal-test-{uuid.uuid4().hex}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    try:
        assert SdNotifier(f"@{name}").ready()
        assert sock.recv(100) == b"READY=1"
    finally:
        sock.close()


def test_watchdog_interval_from_the_environment():
    assert (
        SdNotifier.from_env({"NOTIFY_SOCKET": "/x", "WATCHDOG_USEC": "20000000"}).watchdog_interval_s == 10.0
    )
    other = {"NOTIFY_SOCKET": "/x", "WATCHDOG_USEC": "20000000", "WATCHDOG_PID": str(os.getpid() + 1)}
    assert SdNotifier.from_env(other).watchdog_interval_s is None  # meant for another process
    assert SdNotifier.from_env({"WATCHDOG_USEC": "junk"}).watchdog_interval_s is None


def test_outside_systemd_and_unreachable_sockets_are_harmless(tmp_path, caplog):
    assert not SdNotifier.from_env({}).ready()
    gone = SdNotifier(str(tmp_path / "missing.sock"))
    assert not gone.ready() and not gone.watchdog()
    assert sum("sd_notify to" in r.message for r in caplog.records) == 1  # warned once


class HangingPerception:
    """Perception that blocks on an event the test controls (a stuck model session)."""

    name = "hanging"

    def __init__(self):
        self.release = threading.Event()
        self.release.set()
        self.hung = threading.Event()

    def describe(self):
        return {"name": "hanging"}

    def prepare_goal(self, goal):
        return goal

    def perceive(self, frame, goal, detect):
        from edge.perception.interface import PerceptionOutput

        if not self.release.is_set():
            self.hung.set()
            self.release.wait(30)
        return PerceptionOutput(goal_detections=None)


@async_test
async def test_a_hung_stage_stops_the_watchdog_and_recovery_resumes_it(notify_socket):
    path, sock = notify_socket
    cfg = make_cfg("go1", **{"runtime.progress_timeout_s": 2.0})
    clock = ManualClock(0.0)
    robot = BoxRobot(cfg, clock)
    perception = HangingPerception()
    notifier = SdNotifier(path, watchdog_usec=1_000_000)  # fed every 0.5 s
    rt = Runtime(cfg, robot, robot, perception, pose_source=robot, clock=clock, notifier=notifier)
    task = asyncio.create_task(rt.run())
    await settle(rt)
    rt.submit("chair")
    await advance(clock, rt, 3.0)
    first = drain(sock)
    assert "READY=1\nSTATUS=running" in first and any(
        m.startswith("STATUS=running; object: chair") for m in first
    )
    assert first.count("WATCHDOG=1") >= 5  # every 0.5 s of the 3 s
    perception.release.clear()  # the next perceive blocks
    while not perception.hung.is_set():
        clock.advance(1 / 60)
        await asyncio.sleep(0.005)
    t_hang = clock.now()
    for _ in range(300):  # 5 s of fake time with perception stuck (the loop itself keeps running)
        clock.advance(1 / 60)
        await asyncio.sleep(0)
    msgs = drain(sock)
    fed_after = len([m for m in msgs if m == "WATCHDOG=1"])
    # fed at most until progress_timeout_s after the last completed step (2 s / 0.5 s = 4 ticks)
    assert fed_after <= 5, msgs
    assert "busy on one item" in rt.healthy() or "no mapping step" in rt.healthy()
    assert rt.status()["watchdog"]["unhealthy"]
    assert clock.now() - t_hang >= 4.9
    perception.release.set()
    await advance(clock, rt, 2.0)
    rt.request_stop("test over")
    await asyncio.wait_for(task, 30)
    msgs = drain(sock)
    assert msgs.count("WATCHDOG=1") >= 2 and msgs[-1] == "STOPPING=1"
