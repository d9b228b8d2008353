"""Record a short simulated episode to MCAP through the real runtime (tests of replay and of the
calibration tool's robot-log reader)."""

from __future__ import annotations

import asyncio
import dataclasses
import json
from pathlib import Path

import numpy as np

from edge.config.loader import load_file
from edge.decision.judge import JudgeAnswer
from edge.runtime.clock import ManualClock
from edge.runtime.pipeline import Runtime
from edge.runtime.recording_mcap import McapRecorder
from sim_harness.backend import BuiltinBackend
from sim_harness.episodes import load_episodes
from sim_harness.paths import BUNDLED_EPISODES, BUNDLED_SCENES
from sim_harness.runner import EpisodeSim, RunOptions
from sim_harness.runtime_source import SimEpisodeIO

DATA = Path(__file__).parent / "data"


class SeededJudge:
    """A stand-in for the remote VLM whose answers are arbitrary but fixed by a seed."""

    name = "seeded"
    last_status = "ok"

    def __init__(self, seed: int):
        self.rng = np.random.default_rng(seed)

    def judge(self, request):
        if request.purpose == "confirm":  # vlm.confirm_stops: P(Yes), no frontiers
            return JudgeAnswer(request.decision_id, (), float(self.rng.uniform(0.2, 1.0)))
        p = self.rng.dirichlet(np.ones(len(request.frontiers)))
        return JudgeAnswer(request.decision_id, tuple(float(v) for v in p), float(self.rng.uniform(0.6, 1.0)))


def record_sim(path: Path, judge=None, max_steps: int = 20, confirm: bool = False) -> None:
    cfg = load_file(DATA / "sim_replay.yaml")
    vlm = dataclasses.replace(
        cfg.vlm, enabled=judge is not None, confirm_stops=confirm, confirm_min_budget_left=0.0
    )
    cfg = dataclasses.replace(cfg, vlm=vlm)
    episode = load_episodes(str(BUNDLED_EPISODES))[0]
    episode = dataclasses.replace(episode, subtasks=episode.subtasks[:2])
    sim = EpisodeSim(episode, BuiltinBackend(cfg, str(BUNDLED_SCENES)), cfg, RunOptions(max_steps=max_steps))
    clock = ManualClock(sim.stamp)
    io = SimEpisodeIO(sim, clock)
    rec = McapRecorder(path, cfg)
    rt = Runtime(cfg, io, io, io.perception, clock=clock, lockstep=True, events=[rec], judge=judge)
    io.submit = rt.submit
    asyncio.run(rt.run())
    rec.close()


def rewrite_msgs(src: Path, dst: Path, topic: str, edit, drop: bool = False) -> None:
    """Copy a recording, passing the ``i``-th message of ``topic`` through ``edit(i, msg)`` (the
    ROS message; it returns the message to write), or leaving the topic out (``drop``)."""
    from rosbags.rosbag2 import Reader, Writer
    from rosbags.rosbag2.enums import StoragePlugin

    from edge.ros.kit import RosbagsKit

    kit = RosbagsKit()
    i = 0
    with Reader(src) as r, Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {c.id: w.add_connection(c.topic, c.msgtype, typestore=kit.typestore) for c in r.connections}
        for c, ns, raw in r.messages():
            if c.topic == topic:
                if drop:
                    continue
                raw = kit.serialize(edit(i, kit.deserialize(raw, c.msgtype)))
                i += 1
            w.write(conns[c.id], ns, raw)


def rewrite(src: Path, dst: Path, topic: str, edit) -> None:
    """Copy a recording, passing each ``topic`` message's JSON through ``edit``."""

    def on_json(i, msg):
        msg.data = json.dumps(edit(json.loads(msg.data)))
        return msg

    rewrite_msgs(src, dst, topic, on_json)
