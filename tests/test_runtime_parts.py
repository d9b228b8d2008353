"""The runtime's small parts, by hand and by property: time association, the safety rules on a
fake clock, newest-wins hand-offs, pacing, the thread bridge."""

from __future__ import annotations

import asyncio
import math
import threading

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from edge.geometry.transforms import Pose2D
from edge.runtime.clock import ManualClock, Pacer
from edge.runtime.interfaces import ThreadBridge
from edge.runtime.mailbox import Mailbox
from edge.runtime.poses import PoseBuffer
from edge.runtime.safety import SafetyMonitor
from tests.runtime_fakes import async_test


def sample(t, x=0.0, y=0.0, yaw=0.0):
    from edge.runtime.interfaces import PoseSample

    return PoseSample(Pose2D(x, y, yaw), t)


# --- time association ----------------------------------------------------------------------


def test_exact_stamp_returns_that_sample_itself():
    buf = PoseBuffer(5.0, 0.1)
    s = sample(10.0, 1.0, 2.0, 0.3)
    buf.add(sample(9.9, 0.0))
    buf.add(s)
    assert buf.at(10.0) is s


def test_interpolation_between_neighbours_by_hand():
    buf = PoseBuffer(5.0, 0.1)
    buf.add(sample(10.00, 1.0, 2.0, math.radians(170)))
    buf.add(sample(10.10, 2.0, 0.0, math.radians(-170)))  # +20 degrees across the wrap
    got = buf.at(10.025)
    assert got.stamp == 10.025
    assert got.pose.x == pytest.approx(1.25) and got.pose.y == pytest.approx(1.5)
    assert math.degrees(got.pose.yaw) == pytest.approx(175.0)


def test_nearest_within_tolerance_else_none():
    buf = PoseBuffer(5.0, 0.1)
    buf.add(sample(10.0, 1.0))
    buf.add(sample(11.0, 5.0))  # 1 s gap: too far apart to interpolate
    assert buf.at(10.08).pose.x == 1.0
    assert buf.at(10.92).pose.x == 5.0
    assert buf.at(10.5) is None
    assert buf.at(11.2) is None and buf.at(9.7) is None


def test_out_of_order_duplicates_invalid_and_history_window():
    buf = PoseBuffer(1.0, 0.1)
    assert buf.add(sample(10.0)) and buf.add(sample(9.95)) and not buf.add(sample(10.0))
    assert not buf.add(sample(float("nan")))
    assert not buf.add(sample(10.2, x=float("inf")))
    buf.add(sample(11.5))
    assert len(buf) == 1 and buf.newest.stamp == 11.5


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(0, 100, allow_nan=False), min_size=2, max_size=30, unique=True),
    st.floats(0, 100, allow_nan=False),
)
def test_association_never_invents_a_pose_outside_its_neighbours(stamps, t):
    buf = PoseBuffer(1000.0, 0.1)
    for s in stamps:
        buf.add(sample(s, x=s))  # x encodes the stamp
    got = buf.at(t)
    lo = max((s for s in stamps if s <= t), default=None)
    hi = min((s for s in stamps if s >= t), default=None)
    bracketed = lo is not None and hi is not None and hi - lo <= 0.2
    if got is None:
        assert not bracketed and all(abs(s - t) > 0.1 for s in stamps)
    elif got.stamp == t:  # exact or interpolated: x lies between the bracketing samples
        assert bracketed and lo - 1e-9 <= got.pose.x <= hi + 1e-9
    else:  # the nearest sample, within the tolerance
        assert not bracketed and got.pose.x == got.stamp
        assert abs(got.stamp - t) == min(abs(s - t) for s in stamps) <= 0.1


# --- safety on a fake clock ----------------------------------------------------------------


def test_hold_only_after_more_than_the_staleness_limit():
    m = SafetyMonitor(0.5)
    assert m.evaluate(0.0).reason == "no frame yet; no pose yet"
    m.frame(0.0, 0.0)
    m.pose(0.0, 0.0)
    assert not m.evaluate(0.5).hold  # exactly 0.5 s: not *more* than the limit
    state = m.evaluate(0.51)
    assert state.hold and state.causes == ("frame", "pose")
    assert state.reason == "no fresh frame for 0.51 s; no fresh pose for 0.51 s"
    m.frame(0.6, 0.6)
    assert m.evaluate(0.7).causes == ("pose",)
    m.pose(0.7, 0.7)
    assert not m.evaluate(0.7).hold


def test_repeated_stamps_are_not_fresh():
    m = SafetyMonitor(0.5)
    m.frame(0.0, 5.0)
    m.pose(0.0, 5.0)
    assert not m.frame(0.4, 5.0)  # a driver repeating its last frame
    assert m.evaluate(0.6).causes == ("frame", "pose")


def test_estop_holds_regardless_of_data():
    m = SafetyMonitor(0.5)
    m.frame(0.0, 0.0)
    m.pose(0.0, 0.0)
    m.estop(True, "button")
    assert m.evaluate(0.1) == m.evaluate(0.1) and m.evaluate(0.1).reason == "e-stop (button)"
    m.estop(False)
    assert not m.evaluate(0.1).hold


def test_estop_heartbeat_holds_while_the_estop_is_silent_and_names_why():
    m = SafetyMonitor(1.0, estop_heartbeat_s=0.25)
    m.frame(0.0, 0.0)
    m.pose(0.0, 0.0)
    state = m.evaluate(0.125)  # before the first e-stop message: held as if engaged
    assert state.hold and state.causes == ("estop_heartbeat",)
    assert state.reason == "no e-stop message yet (ros.estop_heartbeat_s 0.25)"
    m.estop_heard(0.25)  # a 'released' message: the heartbeat is alive
    assert not m.evaluate(0.5).hold  # 0.25 s after it: not *more* than the heartbeat
    state = m.evaluate(0.75)
    assert state.hold and state.reason == "no e-stop message for 0.50 s (ros.estop_heartbeat_s 0.25)"
    m.estop_heard(0.75)
    m.estop(True, "radio")
    assert m.evaluate(0.875).causes == ("estop",)  # engaged and alive: the e-stop alone
    assert SafetyMonitor(0.5).evaluate(0.0).causes == ("frame", "pose")  # off by default


@settings(max_examples=80, deadline=None)
@given(st.lists(st.floats(0.001, 2.0), min_size=1, max_size=40), st.floats(0.05, 1.0))
def test_hold_iff_a_gap_exceeds_the_limit(gaps, limit):
    """Frames and poses arrive together after each gap: the robot is held at the end iff the
    last arrival is more than ``limit`` ago."""
    m = SafetyMonitor(limit)
    t = 0.0
    for g in gaps[:-1]:
        t += g
        m.frame(t, t)
        m.pose(t, t)
    now = t + gaps[-1]
    if len(gaps) == 1:
        assert m.evaluate(now).hold
    else:
        assert m.evaluate(now).hold == (now - t > limit)


# --- hand-offs and pacing --------------------------------------------------------------------


@async_test
async def test_mailbox_keeps_the_newest_and_counts_drops():
    box = Mailbox("x")
    for i in range(5):
        box.put(i)
    assert await box.get() == 4 and box.dropped == 4
    getter = asyncio.create_task(box.get())
    await asyncio.sleep(0)
    assert not getter.done()
    box.put("late")
    assert await getter == "late"


@async_test
async def test_manual_clock_wakes_sleepers_in_deadline_order_and_pacer_keeps_cadence():
    clock = ManualClock(0.0)
    woke = []

    async def sleeper(t):
        await clock.sleep_until(t)
        woke.append(t)

    tasks = [asyncio.create_task(sleeper(t)) for t in (0.3, 0.1, 0.2)]
    await asyncio.sleep(0)
    clock.set(0.25)
    await asyncio.sleep(0)
    assert woke == [0.1, 0.2]
    clock.set(1.0)
    await asyncio.gather(*tasks)
    with pytest.raises(ValueError, match="cannot go back"):
        clock.set(0.5)
    pacer = Pacer(clock, 2.0)
    ticks = []
    for _ in range(3):
        t = asyncio.create_task(pacer.wait())
        while not t.done():
            await asyncio.sleep(0)
            if not t.done():
                clock.advance(0.1)
        ticks.append(round(clock.now(), 6))
    assert ticks == [1.0, 1.5, 2.0]
    clock.advance(3.0)  # a stall: the next tick is now, not a burst of missed ones
    await pacer.wait()
    t = asyncio.create_task(pacer.wait())
    await asyncio.sleep(0)
    assert not t.done()
    clock.advance(0.5)
    await t


@async_test
async def test_thread_bridge_newest_wins_from_another_thread_and_ends_on_close():
    bridge = ThreadBridge(maxsize=2)

    def producer():
        for i in range(10):
            bridge.put(i)
        bridge.close()

    th = threading.Thread(target=producer)
    th.start()
    th.join()
    got = [x async for x in bridge]
    assert got == [8, 9] and bridge.dropped == 8
    with pytest.raises(ValueError):
        ThreadBridge(0)
