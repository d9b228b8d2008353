"""Evaluation past one core: ``--workers K`` gives a serial run's files byte for byte; ``--shard i/n``
then ``merge`` gives a single run's; Ctrl-C with workers keeps what finished and ``--resume`` ends
as a straight run; merge refuses shards that do not make one run, with one line."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sim_harness.cli import main
from sim_harness.paths import BUNDLED_SCENES
from tests.sim_helpers import small_profile

FILES = (
    "subtasks.csv",
    "metrics.json",
    "run.json",
    "decisions.jsonl",
    "detections.jsonl",
    "confirms.jsonl",
    "funnel.jsonl",
    "sim_vlm_counts.jsonl",
)
ROOT = Path(__file__).resolve().parents[1]
EP2 = "episode 2 of apt_0000.scene.json.gz"


def _same_files(a: Path, b: Path) -> None:
    for name in FILES:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    pics = sorted(p.name for p in (a / "episodes").glob("*.png"))
    assert pics == sorted(p.name for p in (b / "episodes").glob("*.png")) and pics
    for name in pics:
        assert (a / "episodes" / name).read_bytes() == (b / "episodes" / name).read_bytes(), name


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Four episodes with the simulated VLM judging; the scene of episode 3 is missing, so that episode
    fails (in every process)."""
    tmp = tmp_path_factory.mktemp("parallel")
    scenes = tmp / "scenes"
    scenes.mkdir()
    for p in BUNDLED_SCENES.glob("*.scene.json.gz"):
        if p.name != "apt_0001.scene.json.gz":
            shutil.copyfile(p, scenes / p.name)
    args = ["run", "--limit", "4", "--max-steps", "5", "--profile", str(small_profile(tmp))]
    args += ["--scenes", str(scenes), "--vlm", "sim"]  # every worker starts its own simulated VLM
    rc = {
        "serial": main([*args, "--out", str(tmp / "serial")]),
        "workers": main([*args, "--out", str(tmp / "workers"), "--workers", "2", "--record"]),
        "shard0": main([*args, "--out", str(tmp / "shard0"), "--shard", "0/2"]),
        "shard1": main([*args, "--out", str(tmp / "shard1"), "--shard", "1/2"]),
    }
    rc["merge"] = main(["merge", str(tmp / "shard1"), str(tmp / "shard0"), "--out", str(tmp / "merged")])
    return {"tmp": tmp, "args": args, "rc": rc}


def test_workers_give_the_serial_run_byte_for_byte(runs):
    tmp = runs["tmp"]
    assert runs["rc"]["serial"] == runs["rc"]["workers"] == 1  # episode 3 failed, the run went on
    _same_files(tmp / "serial", tmp / "workers")
    m = json.loads((tmp / "workers" / "metrics.json").read_text())
    assert m["n_episodes"] == 4 and m["n_errored_episodes"] == 1 and m["n_subtasks"] == 5 + 6 + 7 + 8
    assert [e["episode_id"] for e in m["errors"]] == ["0"] and "apt_0001" in m["errors"][0]["scene_id"]
    judged = m["vlm_decisions"]  # counted in the workers, summed here
    assert judged["asked_judge"] > 0 and judged["sim_vlm"]["counts"]["gate:requests"] == judged["asked_judge"]
    with (tmp / "workers" / "subtasks.csv").open(newline="") as f:
        eps = [(r["scene_id"][:8], r["episode_id"]) for r in csv.DictReader(f)]
    assert (
        eps
        == [("apt_0000", "0")] * 5
        + [("apt_0000", "1")] * 6
        + [("apt_0000", "2")] * 7
        + [("apt_0001", "0")] * 8
    )
    # --record with workers records episode 0 in the parent process.
    assert (tmp / "workers" / "recording" / "manifest.json").is_file()
    assert "apt_0001.scene.json.gz episode 0: " in (tmp / "workers" / "errors.log").read_text()


def test_shards_merge_into_the_single_run(runs):
    tmp = runs["tmp"]
    assert runs["rc"]["shard0"] == 0 and runs["rc"]["shard1"] == 1  # episode 3 is shard 1's
    assert runs["rc"]["merge"] == 0
    shard0 = json.loads((tmp / "shard0" / "run.json").read_text())
    assert shard0["shard"]["index"] == 0 and shard0["shard"]["of_episodes"] == 4
    assert [e[1] for e in shard0["shard_episodes"]] == ["0", "2"]  # round-robin: episodes 0 and 2
    _same_files(tmp / "serial", tmp / "merged")


def _merge_err(capsys, *argv) -> str:
    assert main(["merge", *map(str, argv)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sim_harness merge: ")
    return lines[0]


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def test_merge_refuses_shards_of_different_runs(runs, capsys, tmp_path):
    tmp = runs["tmp"]
    other = _copy(tmp / "shard1", tmp_path / "other")
    doc = json.loads((other / "run.json").read_text())
    doc["max_steps"] = 6  # as a shard run with --max-steps 6 records it
    (other / "run.json").write_text(json.dumps(doc))
    line = _merge_err(capsys, tmp / "shard0", other, "--out", tmp_path / "m")
    assert "differs in max_steps (6 against 5)" in line
    doc["max_steps"], doc["shard"]["count"] = 5, 3
    (other / "run.json").write_text(json.dumps(doc))
    assert "differs in shard.count" in _merge_err(capsys, tmp / "shard0", other, "--out", tmp_path / "m")
    assert "not a shard" in _merge_err(capsys, tmp / "serial", tmp / "shard0", "--out", tmp_path / "m")
    assert not (tmp_path / "m").exists()


def test_merge_refuses_a_missing_or_repeated_shard(runs, capsys, tmp_path):
    tmp = runs["tmp"]
    line = _merge_err(capsys, tmp / "shard0", "--out", tmp_path / "m")
    assert "shard 1/2 missing" in line
    again = _copy(tmp / "shard0", tmp_path / "again")
    line = _merge_err(capsys, tmp / "shard0", again, "--out", tmp_path / "m")
    assert "shard 0/2 given twice" in line
    line = _merge_err(capsys, tmp / "shard0", tmp / "shard1", "--out", tmp / "merged")
    assert "already holds results" in line


def _edit_rows(shard: Path, keep) -> None:
    path = shard / "subtasks.csv"
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        fields, rows = reader.fieldnames, list(reader)
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(keep(rows))


@pytest.mark.parametrize(
    ("edit", "says"),
    [
        (lambda rows: rows + [r for r in rows if r["episode_id"] == "2"], f"{EP2} appears twice"),
        (lambda rows: [r for r in rows if r["episode_id"] != "2"], f"{EP2} missing (shard 0/2 did not"),
        (lambda rows: rows[:-1], f"{EP2} has 6 of its 7 subtasks (cut short: run it again with --resume"),
    ],
    ids=["repeated", "missing", "cut"],
)
def test_merge_refuses_a_missing_cut_or_repeated_episode(runs, capsys, tmp_path, edit, says):
    tmp = runs["tmp"]
    shard = _copy(tmp / "shard0", tmp_path / "s0")
    _edit_rows(shard, edit)
    line = _merge_err(capsys, shard, tmp / "shard1", "--out", tmp_path / "m")
    assert says in line


@pytest.mark.parametrize("bad", ["2/2", "-1/2", "0/0", "1", "a/b", "1/2/3"])
def test_bad_shard_values_give_one_line(runs, capsys, bad):
    assert main([*runs["args"], "--out", str(runs["tmp"] / "never"), f"--shard={bad}"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines == [f"sim_harness: --shard: expected i/n with 0 <= i < n (e.g. 0/4), got {bad!r}"]


def test_bad_worker_count_gives_one_line(runs, capsys):
    assert main([*runs["args"], "--out", str(runs["tmp"] / "never"), "--workers", "0"]) == 2
    assert capsys.readouterr().err.strip() == "sim_harness: --workers must be 1 or more, got 0"


def test_ctrl_c_with_workers_keeps_finished_episodes_and_resume_ends_as_a_straight_run(runs):
    tmp = runs["tmp"]
    cut = tmp / "cut"
    cmd = [sys.executable, "-m", "sim_harness", *runs["args"], "--out", str(cut), "--workers", "2"]
    cmd[cmd.index("--max-steps") + 1] = "5"
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 240  # a guard against a hang, not a measurement
        while not (cut / "metrics.json").is_file() and proc.poll() is None:
            assert time.monotonic() < deadline, "no episode finished"
            time.sleep(0.02)
        os.kill(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert f"continue with --resume {cut}" in err
    m = json.loads((cut / "metrics.json").read_text())
    assert 1 <= m["n_episodes"] < 4
    with (cut / "subtasks.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == m["n_subtasks"]  # only whole episodes come back from workers
    assert main([*runs["args"], "--resume", str(cut), "--workers", "2"]) == 1
    _same_files(tmp / "serial", cut)
