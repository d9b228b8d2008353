"""``edge run --source sim`` against the harness's direct run on the bundled set.

Clock: lockstep on the simulator's own clock (a ManualClock set to each frame's stamp, advancing
1 / map.update_hz per step, exactly as EpisodeSim does); with it every frame goes through
perception, mapping, decision and the sink before the next is rendered, so the actions, traces,
metrics.json and subtasks.csv must be identical to the harness's.
"""

from __future__ import annotations

import json

import pytest

from edge.cli import main as edge_main
from edge.config.loader import load_profile
from sim_harness.backend import BuiltinBackend
from sim_harness.cli import main as harness_main
from sim_harness.episodes import load_episodes
from sim_harness.paths import BUNDLED_EPISODES, BUNDLED_SCENES
from sim_harness.recording import Recorder
from sim_harness.runner import RunOptions
from sim_harness.runner import run_episode as harness_episode
from sim_harness.runtime_source import run_episode as runtime_episode
from tests.runtime_fakes import Recorder as Events


def _harness_actions(rec_dir):
    actions, traces = [], []
    for line in (rec_dir / "events.jsonl").read_text().splitlines():
        r = json.loads(line)
        if r["type"] == "step":
            actions += r["actions"]
            traces += r["traces"]
    return actions, traces


def test_same_actions_traces_and_outcomes_as_the_harness(tmp_path):
    cfg = load_profile("sim_goat")
    ep = load_episodes(str(BUNDLED_EPISODES))[1]  # image, description and object subtasks
    opts = RunOptions(max_steps=6)
    rec = Recorder(tmp_path / "h", cfg, 1)
    direct = harness_episode(ep, BuiltinBackend(cfg, str(BUNDLED_SCENES)), cfg, opts, rec)
    rec.close()
    events = Events()
    through = runtime_episode(ep, BuiltinBackend(cfg, str(BUNDLED_SCENES)), cfg, opts, events=[events])
    actions, traces = _harness_actions(tmp_path / "h")
    got = [None if c.action is None else c.action.name for c in events.actions]
    assert len(got) >= 20 and got == actions
    assert [json.loads(json.dumps(c.trace)) for c in events.actions] == traces
    assert through.outcomes == direct.outcomes and through.paths == direct.paths
    # one goal per subtask, started in order, each ended by a STOP or its budget
    started = [e.request.goal_id for e in events.goals if e.kind == "started"]
    assert started == [f"{ep.episode_id}/{s.index}" for s in ep.subtasks]


def test_edge_run_writes_the_harness_metrics(tmp_path, capsys):
    args = ["--limit", "1", "--max-steps", "4"]
    assert harness_main(["run", *args, "--out", str(tmp_path / "h")]) == 0
    assert edge_main(["run", "--source", "sim", *args, "--out", str(tmp_path / "r")]) == 0
    for name in ("metrics.json", "subtasks.csv"):
        assert (tmp_path / "r" / name).read_text() == (tmp_path / "h" / name).read_text()
    assert len(list((tmp_path / "r" / "episodes").glob("*.png"))) == 1
    assert "subtask_sr" in capsys.readouterr().out


def test_one_robot_per_process():
    cfg = load_profile("sim_goat")
    ep = load_episodes(str(BUNDLED_EPISODES))[0]
    with pytest.raises(ValueError, match="edge run drives one robot, got agents=2"):
        runtime_episode(ep, BuiltinBackend(cfg, str(BUNDLED_SCENES)), cfg, RunOptions(agents=2))


def test_realtime_mode_runs_the_free_pipeline_on_the_wall_clock(tmp_path):
    """Not lockstep: frames at 30 fps from a render thread, stages at their own rates; the
    episode completes through the same bookkeeping (timing decides the actions, so no parity)."""
    from edge.config.loader import apply_overrides

    cfg = apply_overrides(load_profile("sim_goat"), {"map": {"update_hz": 20.0}})
    ep = load_episodes(str(BUNDLED_EPISODES))[0]
    events = Events()
    log = runtime_episode(
        ep,
        BuiltinBackend(cfg, str(BUNDLED_SCENES)),
        cfg,
        RunOptions(max_steps=2),
        events=[events],
        realtime=True,
        fps=30,
    )
    assert len(log.outcomes) == len(ep.subtasks)
    assert events.actions and events.frames >= len(events.actions)
