"""The harness end to end: the CLI on the bundled set, multi-agent runs, parity replay, Habitat guard."""

from __future__ import annotations

import csv
import itertools
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import reseal

from edge.config.loader import load_profile
from edge.decision.shared_map import SharedMap
from sim_harness.cli import main
from sim_harness.habitat_backend import INSTALL_HINT, HabitatBackend, habitat_sim, stretch_spec
from sim_harness.recording import replay

KEYS = {
    "subtask_sr",
    "spl",
    "soft_spl",
    "dtg",
    "episode_sr",
    "per_modality",
    "false_stop_share",
    "budget_exhausted_share",
    "n_subtasks",
    "n_episodes",
    "dtg_at_stop",
    "dtg_at_end",
    "n_unreachable",
    "n_measured",
    "n_errored_episodes",
    "false_stops",
}


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    assert main(["run", "--limit", "1", "--max-steps", "40", "--out", str(out), "--record"]) == 0
    return out


def test_run_writes_metrics_csv_and_pictures(recorded_run):
    m = json.loads((recorded_run / "metrics.json").read_text())
    assert set(m) >= KEYS
    assert set(m["per_modality"]) == {"object", "image", "description"}
    assert m["run"]["perception"]["name"] == "sam3_like"  # honest by default
    assert m["run"]["perception"]["params"]["relevance"]["mode"] == "clip_like"
    rows = list(csv.DictReader((recorded_run / "subtasks.csv").open()))
    assert len(rows) == m["n_subtasks"] >= 5
    assert {r["outcome"] for r in rows} <= {"success", "false_stop", "budget_exhausted"}
    assert m["n_errored_episodes"] == 0 and m["errors"] == []
    pics = list((recorded_run / "episodes").glob("*.png"))
    assert len(pics) == 1 and cv2.imread(str(pics[0])) is not None


def test_parity_replay_is_identical(recorded_run):
    report = replay(recorded_run / "recording")
    assert report.identical, report.mismatches
    assert report.steps > 40


def test_parity_replay_catches_a_changed_action(recorded_run, tmp_path):
    copy = tmp_path / "rec"
    shutil.copytree(recorded_run / "recording", copy)
    lines = (copy / "events.jsonl").read_text().splitlines()
    k = next(i for i, line in enumerate(lines) if '"type": "step"' in line and '"FORWARD"' in line)
    lines[k] = lines[k].replace('"FORWARD"', '"TURN_LEFT"', 1)
    (copy / "events.jsonl").write_text("\n".join(lines) + "\n")
    assert "content differs from the manifest's digest" in replay(copy).problem
    reseal(copy)  # as if another version of the code had recorded it
    report = replay(copy)
    assert report.problem is None and "actions" in report.mismatches[0]


def test_replay_cli_exit_codes(recorded_run):
    proc = subprocess.run(
        [sys.executable, "-m", "sim_harness", "replay", str(recorded_run / "recording")],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0 and "replay identical" in proc.stdout


def test_two_agents_each_drive_and_share_one_map():
    from sim_harness.backend import BuiltinBackend
    from sim_harness.episodes import load_episodes
    from sim_harness.paths import BUNDLED_EPISODES, BUNDLED_SCENES
    from sim_harness.runner import EpisodeSim, RunOptions
    from sim_harness.team import Team

    cfg = load_profile("sim_goat")
    ep = load_episodes(BUNDLED_EPISODES)[0]
    sim = EpisodeSim(ep, BuiltinBackend(cfg, str(BUNDLED_SCENES)), cfg, RunOptions(agents=2, max_steps=15))
    team = Team(cfg, 2)
    team.start_goal(sim.begin(ep.subtasks[0]), sim.stamp, sim.max_steps)
    while not sim.apply(team.step(sim.observe())):
        pass
    paths = sim.log.paths
    lengths = [sum(math.dist(p, q) for p, q in itertools.pairwise(path)) for path in paths]
    assert all(n >= 1.0 for n in lengths), lengths  # each agent drove (4+ forward steps)
    assert paths[0] != paths[1]
    fused = SharedMap.from_mappers([a.mapper for a in team.agents])
    rect = fused.bounds
    own = [a.mapper.window(rect).explored for a in team.agents]
    shared = fused.window(rect).explored
    np.testing.assert_array_equal(shared, own[0] | own[1])  # one map: the union of both
    assert shared.sum() > max(o.sum() for o in own)  # each agent sees what the other mapped


def test_nearest_frontier_baseline_takes_the_nearest_frontier(tmp_path):
    args = ["run", "--limit", "1", "--max-steps", "10", "--policy", "nearest_frontier", "--record"]
    assert main([*args, "--out", str(tmp_path)]) == 0
    assert json.loads((tmp_path / "metrics.json").read_text())["run"]["policy"] == "nearest_frontier"
    evals = [
        t["eval"]
        for line in (tmp_path / "recording" / "events.jsonl").read_text().splitlines()
        if json.loads(line)["type"] == "step"
        for t in json.loads(line)["traces"]
        if t and "eval" in t and t["eval"].get("frontiers")
    ]
    assert evals, "the baseline never chose a frontier"
    for ev in evals:
        dists = [f["dist"] for f in ev["frontiers"]]
        assert ev["policy"] == "nearest_frontier" and ev["choice"] == dists.index(min(dists))
        assert "s" not in ev["frontiers"][0]  # no UCB/VLM scoring on the baseline


def test_bad_episode_file_exits_2_with_one_line(tmp_path):
    bad = tmp_path / "bad.json.gz"
    bad.write_bytes(b"nope")
    proc = subprocess.run(
        [sys.executable, "-m", "sim_harness", "run", "--episodes", str(bad), "--out", str(tmp_path)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and str(bad) in proc.stderr and "cannot read" in proc.stderr


def test_stretch_spec_matches_goat_bench():
    spec = stretch_spec(load_profile("sim_goat"))
    assert (spec.height_m, spec.radius_m, spec.forward_m, spec.turn_deg, spec.allow_sliding) == (
        1.41,
        0.17,
        0.25,
        30.0,
        False,
    )
    assert [s.kind for s in spec.sensors] == ["color", "depth", "semantic"]
    for s in spec.sensors:  # depth and semantics at the RGB sensor's pose
        assert s.resolution_hw == (640, 360) and s.hfov_deg == 42.0 and s.position == (0.0, 1.31, 0.0)


@pytest.mark.skipif(habitat_sim is not None, reason="habitat-sim is installed here")
def test_habitat_backend_says_how_to_get_it():
    with pytest.raises(RuntimeError) as exc:
        HabitatBackend(load_profile("sim_goat"), "/data/hm3d")
    assert str(exc.value) == INSTALL_HINT
    assert "--backend builtin" in INSTALL_HINT


def test_bench_sim_prints_steps_per_s():
    root = Path(__file__).resolve().parents[1]
    proc = subprocess.run(
        [sys.executable, str(root / "bench" / "sim.py"), "--max-steps", "10", "--pool-episodes", "2"],
        capture_output=True,
        text=True,
        check=True,
        cwd=root,
    )
    line = json.loads(proc.stdout.strip().splitlines()[-1])
    assert line["frame"] == "360x640" and line["render_ms_median"] > 0
    # Episode 0 has 5 subtasks; each ends after at most 10 actions plus its last rendered step.
    assert 5 <= line["steps"] <= 5 * 11
    assert line["steps_per_s"] == pytest.approx(line["steps"] / line["wall_s"], rel=0.05)
    # The harness run of episodes 0 and 1 (5 + 6 subtasks), serially and with two workers.
    assert 11 <= line["pool_steps"] <= 11 * 11
    for k in (1, 2):
        assert line[f"steps_per_s_workers_{k}"] == pytest.approx(
            line["pool_steps"] / line[f"wall_s_workers_{k}"], rel=0.05
        )


def test_view_point_distances_recompute_missing_view_points():
    import dataclasses

    from sim_harness.backend import BuiltinBackend
    from sim_harness.episodes import load_episodes
    from sim_harness.paths import BUNDLED_EPISODES, BUNDLED_SCENES

    cfg = load_profile("sim_goat")
    ep = load_episodes(BUNDLED_EPISODES)[0]
    be = BuiltinBackend(cfg, str(BUNDLED_SCENES))
    be.load(ep, 1)
    inst = ep.subtasks[0].instances[0]
    bare = dataclasses.replace(inst, view_points=())
    with_vp = be.view_point_field((inst,))
    recomputed = be.view_point_field((bare,))
    vx, vy = inst.view_points[0][0][0], inst.view_points[0][0][2]
    from sim_harness.frames import hab_to_map_xy

    x, y = hab_to_map_xy(vx, vy)
    assert be.geodesic(with_vp, x, y) == 0.0
    assert be.geodesic(recomputed, x, y) < 0.3  # the generator's view points are the same construction


def test_ideal_preset_is_reported_as_oracle(tmp_path):
    assert (
        main(
            ["run", "--limit", "1", "--max-steps", "3", "--perception-model", "ideal", "--out", str(tmp_path)]
        )
        == 0
    )
    p = json.loads((tmp_path / "metrics.json").read_text())["run"]["perception"]
    assert p["name"] == "ORACLE" and p["summary"].startswith("ORACLE") and p["short"] == "ORACLE (ideal)"


def test_oracle_noise_flags_belong_to_the_ideal_preset(tmp_path, capsys):
    assert main(["run", "--limit", "1", "--miss-rate", "0.5", "--out", str(tmp_path)]) == 2
    assert "--miss-rate applies to --perception-model ideal" in capsys.readouterr().err


def test_results_table_row_matches_metrics(recorded_run):
    root = Path(__file__).resolve().parents[1]
    proc = subprocess.run(
        [sys.executable, str(root / "bench" / "sim_table.py"), str(recorded_run)],
        capture_output=True,
        text=True,
        check=True,
        cwd=root,
    )
    m = json.loads((recorded_run / "metrics.json").read_text())
    cells = [c.strip() for c in proc.stdout.strip().splitlines()[-1].strip("|").split("|")]
    assert cells[:5] == ["sam3_like", "none", "anygoal", "1", f"{m['n_measured']}/{m['n_subtasks']}"]
    assert cells[5] == f"{m['subtask_sr']:.3f}" and cells[6] == f"{m['spl']:.3f}"


def test_per_scene_takes_the_first_episodes_of_every_scene():
    from sim_harness.episodes import load_episodes
    from sim_harness.paths import BUNDLED_EPISODES
    from sim_harness.run_setup import first_per_scene

    eps = load_episodes(BUNDLED_EPISODES)
    one = first_per_scene(eps, 1)
    assert len(one) == len({e.scene_id for e in eps}) == 10
    assert all(e.episode_id == "0" for e in one)
    assert len(first_per_scene(eps, 2)) == 20
