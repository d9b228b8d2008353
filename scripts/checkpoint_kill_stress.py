#!/usr/bin/env python3
"""SIGKILL a checkpointing process at random moments, again and again; after every kill, every
checkpoint left behind must load and at most one checkpoint interval of work may be lost.

Two modes:

- ``--mode writer`` (CI: ``tests/test_checkpoint_kill.py`` runs 30): a forked child restores the
  last checkpoint, then keeps updating a real Mapper (depth frames) and ObjectMemory and writes
  a real checkpoint (``edge.runtime.checkpoint.Checkpointer``, the runtime's code) every
  ``--interval`` seconds. Half of the kills are aimed at a write in progress. Shared memory
  tells the parent what the child had completed when it died, so the loss is measured exactly.
- ``--mode runtime`` (the stress run: ``--kills 100``): the real ``edge run --source sim --realtime``
  process, killed at a random moment after its READY=1 (sd_notify); its checkpoint must load, and
  the work since the later of READY and the newest checkpoint may not exceed one interval (plus
  0.5 s for the write in flight).

Prints one JSON report; exit status 1 if any kill broke the rules.
"""

from __future__ import annotations

import argparse
import json
import math
import mmap
import os
import random
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

# shared slots (float64): started (when this life's work began), completed_seq,
# completed_snapshot_t, inflight_start_t, last_work_t, restored_seq, saves, longest work step
SLOTS = 8
STARTED, DONE_SEQ, DONE_SNAP, INFLIGHT, LAST_WORK, RESTORED, SAVES, STEP = range(SLOTS)


class Shared:
    def __init__(self):
        self.mm = mmap.mmap(-1, 8 * SLOTS)

    def __getitem__(self, i: int) -> float:
        return struct.unpack_from("d", self.mm, 8 * i)[0]

    def __setitem__(self, i: int, v: float) -> None:
        struct.pack_into("d", self.mm, 8 * i, float(v))

    def reset(self) -> None:
        for i in range(SLOTS):
            self[i] = 0.0


def _writer_state():
    """A go1-sized map, object memory and goal queue, and a way to change them a little."""
    import numpy as np

    from edge.config.loader import load_profile
    from edge.decision.memory import ObjectMemory
    from edge.geometry.transforms import Pose2D
    from edge.mapping.mapper import Mapper

    cfg = load_profile("go1")
    mapper = Mapper(cfg)
    memory = ObjectMemory(cfg.memory)
    rng = np.random.default_rng(0)
    h, w = cfg.camera.height, cfg.camera.width
    depth = np.full((h, w), 2.5, np.float32)
    depth[: h // 3] = 4.0

    def work(k: int) -> None:
        a = 0.3 * k
        mapper.update(depth, Pose2D(math.cos(a), math.sin(a), a), relevance=float(rng.uniform()))
        memory.remember("chair", float(rng.uniform(-2, 2)), float(rng.uniform(-2, 2)), 0.9, k)

    return cfg, mapper, memory, work


def _child(directory: Path, interval: float, shm: Shared) -> None:
    """Restore, then work and checkpoint forever (until SIGKILL)."""
    from edge.runtime.checkpoint import Checkpointer

    _, mapper, memory, work = _writer_state()
    ck = Checkpointer(directory)
    ck.prepare()
    restored = ck.load()
    k = 0
    if restored is not None:
        mapper.import_state(*restored.sections["map"])
        memory.import_state(*restored.sections["memory"])
        k = int(restored.sections["work"][0]["k"])
        shm[RESTORED] = restored.seq
    shm[STARTED] = time.monotonic()  # work before this is in the restored checkpoint
    next_save = time.monotonic() + interval
    while True:
        t0 = time.monotonic()
        work(k)
        k += 1
        t1 = time.monotonic()
        shm[STEP] = max(shm[STEP], t1 - t0)  # before LAST_WORK: a kill between them stays in bounds
        shm[LAST_WORK] = t1
        if time.monotonic() >= next_save:
            snap = time.monotonic()
            shm[INFLIGHT] = snap
            sections = {"map": mapper.export_state(), "memory": memory.export_state(), "work": ({"k": k}, {})}
            ck.save(sections, {"snapshot_t": snap, "k": k})
            shm[DONE_SEQ], shm[DONE_SNAP], shm[INFLIGHT] = ck.seq, snap, 0.0
            shm[SAVES] += 1
            next_save = snap + interval


def _check_folder(folder: Path, problems: list[str]):
    """Every checkpoint file left in ``folder`` must load (current and previous); nothing may
    have been moved aside. Returns what the runtime would restore."""
    from edge.runtime.checkpoint import Checkpointer, decode

    problems += [f"moved aside: {p}" for p in folder.glob("*.corrupt-*")]
    problems += [f"moved aside: {p}" for p in folder.glob("*.incompatible-*")]
    ck = Checkpointer(folder)
    for path in (ck.current, ck.previous):
        if path.exists():
            try:
                decode(path.read_bytes(), path)
            except ValueError as exc:
                problems.append(f"{path} does not load: {exc}")
    return ck.load()


def run_writer(directory: Path, kills: int, interval: float, seed: int) -> dict:
    from edge.config.loader import load_profile
    from edge.decision.memory import ObjectMemory
    from edge.mapping.mapper import Mapper

    rng = random.Random(seed)
    shm = Shared()
    cfg = load_profile("go1")
    rows, failures, mid_write, saves = [], [], 0, []
    for n in range(kills):
        shm.reset()
        pid = os.fork()
        if pid == 0:  # the child never returns
            try:
                _child(directory, interval, shm)
            finally:
                os._exit(3)
        deadline = time.monotonic() + 30
        while shm[STARTED] == 0 and time.monotonic() < deadline:
            time.sleep(0.001)
        aim_at_write = n % 2 == 1
        if aim_at_write:  # wait for a write to begin, then kill somewhere inside it
            while shm[INFLIGHT] == 0 and time.monotonic() < deadline:
                time.sleep(0.0002)
            time.sleep(rng.uniform(0, 0.004))
        else:
            time.sleep(rng.uniform(0.0, 5 * interval))
        inflight = shm[INFLIGHT]
        os.kill(pid, signal.SIGKILL)
        _, status = os.waitpid(pid, 0)
        t_kill = time.monotonic()
        killed = os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL
        done_seq, last_work, step = int(shm[DONE_SEQ]), shm[LAST_WORK], shm[STEP]
        saves.append(shm[SAVES])
        mid_write += inflight != 0.0
        # every checkpoint left behind must load: the current one, and the previous one if present
        problems = [] if killed else [f"child exited with status {status} instead of dying"]
        loaded = _check_folder(directory, problems)
        lost = None
        if loaded is None:
            if done_seq or shm[RESTORED]:
                problems.append("no checkpoint loads although one was completed")
        else:
            Mapper(cfg).import_state(*loaded.sections["map"])
            ObjectMemory(cfg.memory).import_state(*loaded.sections["memory"])
            if loaded.seq < max(done_seq, int(shm[RESTORED])):
                problems.append(f"checkpoint {done_seq} was completed but {loaded.seq} loads")
            # work since the later of the loaded snapshot and this life's start is lost
            # (a step still running at the kill was never completed, so it is not counted)
            lost = max(0.0, last_work - max(loaded.header["snapshot_t"], shm[STARTED])) if last_work else 0.0
            allowed = interval + step + (t_kill - inflight if inflight else 0.0) + 0.002
            if lost > allowed:
                problems.append(f"lost {lost:.3f} s of work, allowed {allowed:.3f} s")
        rows.append(
            {
                "kill": n,
                "seq": None if loaded is None else loaded.seq,
                "lost_s": lost,
                "mid_write": bool(inflight),
            }
        )
        if problems:
            failures.append({"kill": n, "problems": problems})
    lost = [r["lost_s"] for r in rows if r["lost_s"] is not None]
    return {
        "mode": "writer",
        "kills": kills,
        "interval_s": interval,
        "mid_write_kills": mid_write,
        "checkpoints_completed": int(sum(saves)),
        "final_seq": rows[-1]["seq"] if rows else None,
        "max_lost_s": max(lost) if lost else None,
        "failures": failures,
    }


def run_runtime(directory: Path, kills: int, interval: float, seed: int) -> dict:
    rng = random.Random(seed)
    cmd = [
        sys.executable,
        "-m",
        "edge",
        "run",
        "--source",
        "sim",
        "--realtime",
        "--limit",
        "1",
        "--checkpoint-dir",
        str(directory),
        "--checkpoint-interval",
        str(interval),
        "--out",
        str(directory / "out"),
        "--log-level",
        "ERROR",
    ]
    rows, failures = [], []
    for n in range(kills):
        sock_path = directory / f".notify-{n}.sock"
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        sock.bind(str(sock_path))
        sock.settimeout(180)
        env = {**os.environ, "NOTIFY_SOCKET": str(sock_path)}
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
        problems = []
        try:  # the pipeline runs from READY=1 on: kill at a random moment after it
            while not sock.recv(4096).startswith(b"READY=1"):
                pass
            t_ready = time.time()
        except TimeoutError:
            problems.append("no READY=1 within 180 s")
            t_ready = time.time()
        finally:
            sock.close()
            sock_path.unlink()
        time.sleep(rng.uniform(0.0, 4 * interval + 1.0))
        proc.kill()
        err = proc.communicate()[1].decode(errors="replace")
        t_kill = time.time()
        if proc.returncode != -signal.SIGKILL:
            problems.append(f"exit {proc.returncode}: {err[-300:]}")
        lost = None
        for sub in sorted(p for p in directory.iterdir() if p.is_dir() and p.name != "out"):
            loaded = _check_folder(sub, problems)
            if loaded is not None:
                # work before this life's READY is in the checkpoint it restored
                lost = t_kill - max(loaded.header["saved_at"], t_ready)
                if lost > interval + 0.5:
                    problems.append(f"lost {lost:.2f} s of work (interval {interval} s)")
        rows.append({"kill": n, "lost_s": lost})
        if problems:
            failures.append({"kill": n, "problems": problems})
        print(f"kill {n + 1}/{kills}: lost {lost if lost is None else round(lost, 3)} s", file=sys.stderr)
    lost = [r["lost_s"] for r in rows if r["lost_s"] is not None]
    return {
        "mode": "runtime",
        "kills": kills,
        "interval_s": interval,
        "checkpoints_found": len(lost),
        "max_lost_s": max(lost) if lost else None,
        "failures": failures,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mode", choices=("writer", "runtime"), default="writer")
    p.add_argument("--kills", type=int, default=100)
    p.add_argument(
        "--interval", type=float, default=None, help="checkpoint interval, s (writer 0.05, runtime 1.0)"
    )
    p.add_argument("--dir", default=None, help="checkpoint folder (default: a fresh temporary one)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    directory = Path(args.dir or tempfile.mkdtemp(prefix="anygoal-kill-"))
    directory.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    if args.mode == "writer":
        report = run_writer(directory, args.kills, args.interval or 0.05, args.seed)
    else:
        report = run_runtime(directory, args.kills, args.interval or 1.0, args.seed)
    report["seconds"] = round(time.monotonic() - t0, 2)
    report["dir"] = str(directory)
    print(json.dumps(report))
    return 1 if report["failures"] else 0


if __name__ == "__main__":
    sys.exit(main())
