"""Lifelong checkpoints under SIGKILL: 30 kills at random moments (half aimed inside a write) of a
process that checkpoints a real map every 50 ms, and the real ``edge run`` killed and restarted.
(``scripts/checkpoint_kill_stress.py --kills 100`` is the long version.)"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from edge.runtime.checkpoint import Checkpointer, decode

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "checkpoint_kill_stress.py"


def test_thirty_kills_every_checkpoint_loads_and_at_most_one_interval_is_lost(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            str(SCRIPT),
            "--mode",
            "writer",
            "--kills",
            "30",
            "--dir",
            str(tmp_path),
            "--seed",
            "1",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["failures"] == [] and proc.returncode == 0, report
    assert report["kills"] == 30
    assert report["mid_write_kills"] >= 15  # the aimed half at least: atomicity was exercised
    assert report["final_seq"] >= 5  # the map kept growing across restarts
    ck = Checkpointer(tmp_path).load()
    assert ck is not None and ck.seq == report["final_seq"]
    for p in (ck.path, tmp_path / "lifelong.prev.ckpt"):
        if p.exists():
            decode(p.read_bytes(), p)
    assert not list(tmp_path.glob("*.corrupt-*"))


def _edge_run(args, env=None):
    return subprocess.Popen(
        [sys.executable, "-m", "edge", "run", "--source", "sim", "--realtime", "--limit", "1", *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, **(env or {})},
    )


def _wait_for(path: Path, timeout: float) -> None:
    t0 = time.monotonic()
    while not path.exists():
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"{path} did not appear within {timeout} s")
        time.sleep(0.05)


def test_edge_run_killed_then_restarted_restores_its_map(tmp_path):
    args = ["--checkpoint-dir", str(tmp_path), "--checkpoint-interval", "0.5", "--out", str(tmp_path / "out")]
    args += ["--log-level", "INFO"]
    proc = _edge_run(args)
    ep_dir = None
    try:
        t0 = time.monotonic()
        while ep_dir is None:
            dirs = [p for p in tmp_path.iterdir() if p.is_dir() and p.name != "out"]
            if dirs and (dirs[0] / "lifelong.ckpt").exists():
                ep_dir = dirs[0]
            elif time.monotonic() - t0 > 120 or proc.poll() is not None:
                raise AssertionError(f"no checkpoint written: {proc.communicate()[1][-2000:]}")
            time.sleep(0.05)
        time.sleep(1.2)  # a few more intervals
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    before = Checkpointer(ep_dir).peek()
    explored = int(before.sections["map"][1]["occupancy.explored"].sum())
    assert explored > 100
    again = _edge_run(args)
    try:
        t0 = time.monotonic()
        while Checkpointer(ep_dir).peek().seq <= before.seq + 1:  # it restored, then kept saving
            assert again.poll() is None and time.monotonic() - t0 < 120
            time.sleep(0.1)
    finally:
        again.send_signal(signal.SIGTERM)
        _, err = again.communicate(timeout=60)
    assert f"restored checkpoint lifelong.ckpt (seq {before.seq}" in err, err[-2000:]
    assert again.returncode == 0, err[-2000:]
    after = Checkpointer(ep_dir).peek()
    assert int(after.sections["map"][1]["occupancy.explored"].sum()) >= explored  # nothing thrown away


def test_sigterm_ends_cleanly_with_stopping_and_a_final_checkpoint(tmp_path):
    sock_path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(sock_path)
    sock.settimeout(60)
    env = {"NOTIFY_SOCKET": sock_path, "WATCHDOG_USEC": "2000000"}
    args = [
        "--checkpoint-dir",
        str(tmp_path / "ck"),
        "--checkpoint-interval",
        "100",
        "--out",
        str(tmp_path / "o"),
        "--log-level",
        "INFO",
    ]
    proc = _edge_run(args, env)
    try:
        msgs = []
        while "WATCHDOG=1" not in msgs:
            msgs.append(sock.recv(4096).decode())
        assert "READY=1\nSTATUS=running" in msgs
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
        sock.settimeout(0.5)
        while True:
            try:
                msgs.append(sock.recv(4096).decode())
            except TimeoutError:
                break
    finally:
        if proc.poll() is None:
            proc.kill()
        sock.close()
    assert proc.returncode == 0, err[-2000:]
    assert msgs[-1] == "STOPPING=1"
    assert "stopping: SIGTERM" in err and "final checkpoint written" in err
    (ep,) = [p for p in (tmp_path / "ck").iterdir() if p.is_dir()]
    assert Checkpointer(ep).peek().seq == 1  # interval 100 s: the only one is the SIGTERM checkpoint
