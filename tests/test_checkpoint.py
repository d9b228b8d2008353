"""Lifelong checkpoints: the format (versioned, checksummed, no pickle), atomic replacement,
damaged or incompatible files moved aside with a clear message, and the runtime restoring the
map, object memory and goal queue at start."""

from __future__ import annotations

import asyncio
import io
import json
import logging
import os
import zipfile

import numpy as np
import pytest

from edge.config.loader import load_profile
from edge.decision.memory import ObjectMemory
from edge.geometry.transforms import Pose2D
from edge.mapping.mapper import Mapper
from edge.runtime.checkpoint import (
    CURRENT,
    HEADER_KEY,
    CheckpointCorrupt,
    Checkpointer,
    CheckpointIncompatible,
    decode,
    encode,
)
from edge.runtime.clock import ManualClock
from edge.runtime.errors import EXIT_CHECKPOINT, CheckpointStorageError
from edge.runtime.perception import NullPerception
from edge.runtime.pipeline import Runtime
from tests.helpers import make_cfg
from tests.runtime_fakes import BoxRobot, advance, async_test, settle


def mapped():
    cfg = load_profile("go1")
    m = Mapper(cfg)
    depth = np.full((cfg.camera.height, cfg.camera.width), 2.0, np.float32)
    m.update(depth, Pose2D(0.0, 0.0, 0.3), relevance=0.8)
    mem = ObjectMemory(cfg.memory)
    mem.remember("chair", 1.0, 2.0, 0.9, 3, np.array([0.6, 0.8]))
    mem.remember("bed", -1.0, 0.5, 0.7, 4)
    return cfg, m, mem


def sections(m, mem):
    return {"map": m.export_state(), "memory": mem.export_state()}


def test_map_and_memory_roundtrip_exactly(tmp_path):
    cfg, m, mem = mapped()
    ck = Checkpointer(tmp_path)
    ck.prepare()
    ck.save(sections(m, mem), {"clock": 12.5})
    got = ck.load()
    assert got.seq == 1 and got.header["version"] == 1 and got.header["clock"] == 12.5
    m2, mem2 = Mapper(cfg), ObjectMemory(cfg.memory)
    m2.import_state(*got.sections["map"])
    mem2.import_state(*got.sections["memory"])
    (meta1, a1), (meta2, a2) = m.export_state(), m2.export_state()
    meta1.pop("version"), meta2.pop("version")  # the change clock only moves forward
    assert meta1 == meta2 and a1.keys() == a2.keys()
    for k in a1:
        assert np.array_equal(a1[k], a2[k]) and a1[k].dtype == a2[k].dtype, k
    assert (
        m.occupancy.explored_cells() > 100 and m2.occupancy.explored_cells() == m.occupancy.explored_cells()
    )
    assert [(e.label, e.x, e.sightings) for e in mem2.entries] == [("chair", 1.0, 1), ("bed", -1.0, 1)]
    assert np.array_equal(mem2.entries[0].embedding, [0.6, 0.8]) and mem2.entries[1].embedding is None


def test_incompatible_map_states_name_what_differs():
    cfg, m, _ = mapped()
    meta, arrays = m.export_state()
    other = Mapper(make_cfg("go1", **{"map.tile_cells": 32}))
    with pytest.raises(ValueError, match=r"written with map\.tile_cells = 64, this config has 32"):
        other.import_state(meta, arrays)
    with pytest.raises(ValueError, match="format 'tiled/1' is not 'anygoal-map/1'"):
        m.import_state({**meta, "format": "tiled/1"}, arrays)
    bad = {k: v for k, v in arrays.items() if k != "value_map.mu"}
    with pytest.raises(ValueError, match=r"array 'value_map\.mu' is missing"):
        m.import_state(meta, bad)
    mem_meta, mem_arrays = ObjectMemory(cfg.memory).export_state()
    mem_meta["entries"] = [
        {"label": "chair", "x": 0, "y": 0, "confidence": 1, "step": 0, "sightings": 1, "embedding_row": 0}
    ]
    with pytest.raises(ValueError, match="entry 0 \\('chair'\\) names embedding row 0 of 0"):
        ObjectMemory(cfg.memory).import_state(mem_meta, mem_arrays)


def _rezip(data: bytes, edit) -> bytes:
    """Rewrite the npz with ``edit(name, array) -> array`` applied (the zip stays valid)."""
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        arrays = {k: edit(k, z[k]) for k in z.files}
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _header_edit(change):
    def edit(name, a):
        if name != HEADER_KEY:
            return a
        h = json.loads(a.tobytes())
        change(h)
        return np.frombuffer(json.dumps(h).encode(), np.uint8)

    return edit


def test_damage_is_detected_with_a_reason(tmp_path):
    _, m, mem = mapped()
    data = encode(sections(m, mem), 1)
    p = tmp_path / "x.ckpt"
    cases = {
        "bit flip": (
            bytes(data[:5000]) + bytes([data[5000] ^ 1]) + bytes(data[5001:]),
            CheckpointCorrupt,
            "unreadable",
        ),
        "truncated": (data[: len(data) // 2], CheckpointCorrupt, "unreadable"),
        "garbage": (b"hello", CheckpointCorrupt, "unreadable"),
        "array edited": (
            _rezip(data, lambda k, a: a + 1 if k == "map/value_map.mu" else a),
            CheckpointCorrupt,
            "checksum mismatch",
        ),
        "header edited": (
            _rezip(data, _header_edit(lambda h: h.update(seq=99))),
            CheckpointCorrupt,
            "checksum mismatch",
        ),
        "newer version": (
            _rezip(data, _header_edit(lambda h: h.update(version=2))),
            CheckpointIncompatible,
            "format version 2, this build reads 1",
        ),
        "other format": (
            _rezip(data, _header_edit(lambda h: h.update(format="other"))),
            CheckpointIncompatible,
            "not an AnyGoal Edge checkpoint",
        ),
    }
    for blob, exc, reason in cases.values():
        with pytest.raises(exc, match=reason):
            decode(blob, p)


def test_no_pickle_anywhere(tmp_path):
    with pytest.raises(ValueError, match="dtype object"):
        encode({"map": ({}, {"bad": np.array([{"a": 1}], dtype=object)})}, 1)
    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    buf = io.BytesIO()
    np.savez(buf, **{HEADER_KEY: np.frombuffer(b"{}", np.uint8), "map/x": np.array([Evil()], dtype=object)})
    with pytest.raises(CheckpointCorrupt, match="unreadable"):
        decode(buf.getvalue(), tmp_path / "evil.ckpt")
    assert not marker.exists()  # loading never executed the payload


def test_corrupt_current_is_moved_aside_and_the_previous_one_restores(tmp_path, caplog):
    _, m, mem = mapped()
    ck = Checkpointer(tmp_path)
    ck.prepare()
    ck.save(sections(m, mem))
    ck.save(sections(m, mem))
    (tmp_path / CURRENT).write_bytes(b"damaged")
    caplog.set_level(logging.INFO)
    got = ck.load()
    assert got.seq == 1 and got.path.name == "lifelong.prev.ckpt"
    aside = list(tmp_path.glob("lifelong.ckpt.corrupt-*"))
    assert len(aside) == 1 and aside[0].read_bytes() == b"damaged"
    assert any(
        "checkpoint" in r.message and "is corrupt (unreadable" in r.message and "moved aside to" in r.message
        for r in caplog.records
    )
    (tmp_path / "lifelong.prev.ckpt").write_bytes(b"also damaged")
    assert ck.load() is None
    assert "starting fresh" in caplog.records[-1].message


def test_folder_is_locked_and_stray_temporaries_are_removed(tmp_path):
    (tmp_path / f".{CURRENT}.12345.tmp").write_bytes(b"half a write")
    a = Checkpointer(tmp_path)
    a.prepare()
    assert not list(tmp_path.glob("*.tmp"))
    with pytest.raises(CheckpointStorageError, match="in use by another edge run") as info:
        Checkpointer(tmp_path).prepare()
    assert info.value.exit_code == EXIT_CHECKPOINT
    a.release()
    Checkpointer(tmp_path).prepare()
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(CheckpointStorageError, match="is not usable"):
        Checkpointer(blocker / "sub").prepare()


def test_written_files_are_complete_zips_with_only_plain_arrays(tmp_path):
    _, m, mem = mapped()
    ck = Checkpointer(tmp_path)
    ck.prepare()
    ck.save(sections(m, mem))
    with zipfile.ZipFile(tmp_path / CURRENT) as z:
        assert z.testzip() is None
        names = set(z.namelist())
    assert {f"{HEADER_KEY}.npy", "map/occupancy.logodds.npy", "memory/embeddings.npy"} <= names


# --- the runtime restores at start ------------------------------------------------------------


def _runtime(cfg, folder, clock, goal_sources=()):
    robot = BoxRobot(cfg, clock)
    rt = Runtime(
        cfg,
        robot,
        robot,
        NullPerception(),
        pose_source=robot,
        clock=clock,
        checkpointer=Checkpointer(folder),
        goal_sources=list(goal_sources),
    )
    return rt, robot


async def _run_for(rt, clock, seconds, before=None):
    task = asyncio.create_task(rt.run())
    await settle(rt)
    if before:
        before(rt)
    await advance(clock, rt, seconds)
    rt.request_stop("test over")
    return await asyncio.wait_for(task, 30)


@async_test
async def test_runtime_checkpoints_periodically_and_restores_map_and_goals(tmp_path):
    cfg = make_cfg("go1", **{"runtime.checkpoint_interval_s": 1.0})
    clock = ManualClock(0.0)
    rt, robot = _runtime(cfg, tmp_path, clock)

    def goals(rt):
        rt.submit({"object": "chair", "max_steps": 100})
        rt.submit({"description": "the blue sofa", "name": "sofa"})

    await _run_for(rt, clock, 3.2, goals)
    assert rt.checkpointer.saves == 4  # at 1, 2, 3 s and on shutdown
    spent = len(robot.commands)
    occ = rt.agent.mapper.occupancy
    rect = occ.bounds
    explored = occ.window(rect).explored
    assert explored.sum() > 100
    clock2 = ManualClock(50.0)
    rt2, _ = _runtime(cfg, tmp_path, clock2)
    task = asyncio.create_task(rt2.run())
    await settle(rt2)
    assert rt2.goals.current.request.name == "chair" and [r.name for r in rt2.goals.queue] == ["sofa"]
    elapsed = robot.commands[-1].stamp - robot.commands[0].stamp
    steps_left, wall_left = rt2.goals.current.budget(cfg)
    assert steps_left == 100 - spent and wall_left == pytest.approx(600.0 - elapsed)
    await advance(clock2, rt2, 0.2)  # the first frame creates the agent with the restored map
    assert (rt2.agent.mapper.occupancy.window(rect).explored >= explored).all()
    rt2.request_stop("done")
    await asyncio.wait_for(task, 30)
    assert rt2.status()["checkpoint"]["restored"] == 4


@async_test
async def test_incompatible_checkpoint_is_moved_aside_and_the_run_starts_fresh(tmp_path, caplog):
    small = make_cfg("go1", **{"map.tile_cells": 32})
    _, m, mem = mapped()
    ck = Checkpointer(tmp_path)
    ck.prepare()
    ck.save(sections(m, mem))  # a map in 64-cell tiles
    ck.release()
    clock = ManualClock(0.0)
    rt, _ = _runtime(small, tmp_path, clock)
    await _run_for(rt, clock, 0.5)
    assert list(tmp_path.glob("lifelong.ckpt.incompatible-*"))
    assert any("written with map.tile_cells = 64, this config has 32" in r.message for r in caplog.records)
    assert rt.status()["checkpoint"]["restored"] is None
    assert Checkpointer(tmp_path).peek().sections["map"][0]["tile_cells"] == 32  # its own, fresh


@async_test
async def test_a_restarted_goals_file_does_not_rerun_delivered_goals(tmp_path):
    from edge.runtime.goals import ScriptedGoalSource

    goals = tmp_path / "goals.yaml"
    goals.write_text("- chair\n- {object: bed, at_s: 100}\n")
    cfg = make_cfg("go1")
    clock = ManualClock(0.0)
    rt, _ = _runtime(cfg, tmp_path / "ck", clock, [ScriptedGoalSource(goals, clock)])
    await _run_for(rt, clock, 1.0)
    clock = ManualClock(0.0)
    rt, _ = _runtime(cfg, tmp_path / "ck", clock, [ScriptedGoalSource(goals, clock)])
    events = []
    rt.goals.emit = events.append
    await _run_for(rt, clock, 1.0)
    assert not [e for e in events if e.kind == "accepted"]  # "chair" came back from the checkpoint only
    assert rt.goals.current.request.name == "chair"
