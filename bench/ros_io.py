"""Benchmark: what the ROS 2 node and the MCAP recorder cost the robot process per step (go1 sizes).

- ``record_hook_us``: an ``on_frame`` + ``on_pose`` + ``on_action`` call of McapRecorder (what the
  pipeline's loop thread pays: the hooks only queue);
- ``record_write_ms``: the writer thread's serialisation + zstd-chunked write of one 424x240 frame
  (rgb8 + 32FC1 depth + camera_info), i.e. how many frames per second a recording can keep up with;
- ``map_publish_ms``: ``RosEvents.on_map`` for the 240x240 grid and its markers (build + publish);
- ``action_send_us``: ``RosActionSink.send`` (discrete action + first twist);
- ``ros_to_pose_ms``: PoseStamped from a second participant to the runtime's pose source (DDS
  loopback latency), median of the ones received.

Medians over ``--reps``; baseline: copying the frame's arrays in numpy (``copy_frame_ms``), in the
same process. Prints one JSON line.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(20 + os.getpid() % 70))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=60)
    args = ap.parse_args()

    from edge.config.loader import load
    from edge.decision.actions import Action
    from edge.geometry.intrinsics import Intrinsics
    from edge.geometry.transforms import Pose2D
    from edge.ros import messages as m
    from edge.ros.node import open_ros
    from edge.runtime.interfaces import ActionCommand, CameraFrame, MapSnapshot, PoseSample
    from edge.runtime.recording_mcap import McapRecorder
    from tests.ros_peer import Peer, connected, isolated, wait_for

    cfg = isolated(load("go1"), "/bench")
    rng = np.random.default_rng(0)
    intr = Intrinsics(424, 240, 212.0, 212.0, 211.5, 119.5)
    depth = rng.uniform(0.3, 5.0, (240, 424)).astype(np.float32)
    rgb = rng.integers(0, 256, (240, 424, 3), dtype=np.uint8)

    copy = []
    for _ in range(args.reps):
        t0 = time.perf_counter()
        depth.copy(), rgb.copy()
        copy.append((time.perf_counter() - t0) * 1e3)

    out: dict = {}
    with tempfile.TemporaryDirectory() as d:
        rec = McapRecorder(Path(d) / "bench", cfg, frames="all")
        hook = []
        for i in range(args.reps):
            t = 1_765_620_000.0 + i / 15
            f = CameraFrame(rgb, depth, t, intr, i)
            cmd = ActionCommand(Action.FORWARD, "running", i, t, i, "g", 0.5, {"mode": "explore"})
            t0 = time.perf_counter()
            rec.on_frame(f)
            rec.on_pose(PoseSample(Pose2D(0.1 * i, 0.0, 0.2), t))
            rec.on_action(cmd)
            hook.append((time.perf_counter() - t0) * 1e6)
        t0 = time.perf_counter()
        rec.close()
        write_s = time.perf_counter() - t0
        out["record_hook_us"] = statistics.median(hook)
        # close() drains what the hooks queued: every frame was still waiting (hooks are faster)
        out["record_write_ms"] = 1e3 * write_s / args.reps
        out["record_mb_per_frame"] = (
            sum(p.stat().st_size for p in (Path(d) / "bench").iterdir()) / args.reps / 1e6
        )

    peer = Peer("bench_peer")
    io = open_ros(cfg, None, {"pose_type": "pose"})
    try:
        grid_box = peer.listen(cfg.ros.map_topic, "nav_msgs/msg/OccupancyGrid", latched=True)
        occ = np.full((240, 240), -1, np.int8)
        occ[100:140, 100:200] = 0
        frontiers = tuple((i * 0.5, 1.0) for i in range(8))
        cands = tuple((0.1 * i, 0.2) for i in range(50))
        snap = MapSnapshot(0.0, occ, 0.05, (-6.0, -6.0), frontiers, (1.0, 1.0), "frontier", cands)
        ev = io.events[0]
        connected(ev._map_pub)
        pub_ms = []
        for i in range(args.reps):
            ev._last_map = -1e9
            t0 = time.perf_counter()
            ev.on_map(MapSnapshot(**{**snap.__dict__, "stamp": 1.0 + i}))
            pub_ms.append((time.perf_counter() - t0) * 1e3)
        wait_for(lambda: len(grid_box) > 0, 5)
        out["map_publish_ms"] = statistics.median(pub_ms)
        sink = io.sink
        send = []
        for i in range(args.reps):
            t0 = time.perf_counter()
            sink.send(ActionCommand(Action.TURN_LEFT, "running", i, 0.0, i, "g", 0.5, None))
            send.append((time.perf_counter() - t0) * 1e6)
        out["action_send_us"] = statistics.median(send)
        pose_pub = peer.publisher(cfg.ros.pose_topic, "geometry_msgs/msg/PoseStamped")
        connected(pose_pub)

        async def latency():
            src = io.pose_source
            await src.start()
            it = src.poses().__aiter__()
            lat = []
            for _ in range(args.reps):
                now = time.time_ns()
                pose_pub.publish(m.pose_stamped_msg(peer.kit, Pose2D(0, 0, 0), now, "map"))
                try:
                    s = await asyncio.wait_for(it.__anext__(), 1.0)
                except TimeoutError:
                    continue
                lat.append((time.time() - s.stamp) * 1e3)
                await asyncio.sleep(0.01)
            await src.stop()
            return lat

        lat = asyncio.run(latency())
        out["ros_to_pose_ms"] = statistics.median(lat) if lat else None
        out["poses_received"] = len(lat)
    finally:
        io.sink.close()
        io.close()
        peer.close()
    out["copy_frame_ms"] = statistics.median(copy)
    out["record_write_over_copy"] = out["record_write_ms"] / max(out["copy_frame_ms"], 1e-9)
    print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in out.items()}))


if __name__ == "__main__":
    main()
