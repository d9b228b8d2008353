"""``bench/sim.py``'s measurements of what the judge and a large floor cost per step (issue 26).

Both compare like with like in one process, interleaved so that a busy machine slows both sides:
the same episode with the simulated VLM judge on and off (and on with eager colour, the renderer's
old behaviour); and the same kind of object-goal episode on a generated floor and on the bundled
flat. Step times are taken between consecutive steps of a subtask (the first step of each, which
carries the subtask's set-up, is left out), so they are the loop's cost: render, perception, agent.
"""

from __future__ import annotations

import gzip
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from edge.config.schema import EdgeConfig
from sim_harness.backend import BuiltinBackend
from sim_harness.episodes import Episode, GoalInstance, Subtask
from sim_harness.frames import map_to_hab_xz, yaw_to_quat
from sim_harness.paths import BUNDLED_SCENES
from sim_harness.runner import RunOptions, run_episode
from sim_harness.scene import Scene, scene_from_dict


def _steps(log) -> int:
    return sum(o.steps + 1 for o in log.outcomes)  # +1: the final STOP or budget step is rendered too


def _logged_run(episode: Episode, cfg: EdgeConfig, opts: RunOptions, vlm=None, eager: bool = False) -> float:
    """Steps per second of one episode as ``sim_harness run`` runs it (its decision and detection
    logs written), with the judge ``vlm`` or without one."""
    from sim_harness.decision_log import RunLog

    backend = BuiltinBackend(cfg, str(BUNDLED_SCENES))
    backend.eager_rgb = eager
    with tempfile.TemporaryDirectory() as out:
        runlog = RunLog(Path(out), cfg, vlm)
        t0 = time.perf_counter()
        log = run_episode(episode, backend, cfg, opts, observer=runlog)
        wall = time.perf_counter() - t0
        runlog.close()
    return _steps(log) / wall


def _judged_run(spec: str, episode: Episode, cfg: EdgeConfig, opts: RunOptions, eager: bool) -> float:
    from sim_harness.sim_vlm import open_vlm

    vlm = open_vlm(spec)
    try:
        return _logged_run(episode, vlm.configure(cfg), opts, vlm, eager)
    finally:
        vlm.close()


def judge_steps_per_s(
    spec: str, episode: Episode, cfg: EdgeConfig, preset, max_steps: int, repeats: int
) -> dict:
    """Medians over ``repeats`` rounds of (judge off, judge on, judge on with eager colour), each run
    writing the run's logs as ``sim_harness run`` does with or without a judge."""
    opts = RunOptions(agents=1, max_steps=max_steps, perception=preset)
    off, lazy, eager = [], [], []
    for _ in range(repeats):
        off.append(_logged_run(episode, cfg, opts))
        lazy.append(_judged_run(spec, episode, cfg, opts, eager=False))
        eager.append(_judged_run(spec, episode, cfg, opts, eager=True))
    m_off, m_lazy, m_eager = (statistics.median(v) for v in (off, lazy, eager))
    return {
        "vlm": spec,
        "judge_repeats": repeats,
        "steps_per_s_vlm_off": round(m_off, 2),
        "steps_per_s_vlm": round(m_lazy, 2),
        "steps_per_s_vlm_eager_rgb": round(m_eager, 2),
        "vlm_over_off_steps_per_s": round(m_lazy / m_off, 3),
        "vlm_eager_rgb_over_off_steps_per_s": round(m_eager / m_off, 3),
    }


def object_episode(scene: Scene, name: str, seed: int, n_subtasks: int = 3) -> Episode:
    """Object-goal subtasks for ``n_subtasks`` categories of the scene (every instance counts), from
    the navigable point nearest the floor's centre; view points come from the scene (the harness's
    construction for episodes without them)."""
    rng = np.random.default_rng(seed)
    nav, x0, y0, res = scene.nav_grid(0.17, 1.41)
    rows, cols = np.nonzero(nav)
    bx0, by0, bx1, by1 = scene.bounds
    k = int(np.argmin(np.hypot(x0 + cols * res - (bx0 + bx1) / 2, y0 + rows * res - (by0 + by1) / 2)))
    hx, hz = map_to_hab_xz(x0 + cols[k] * res, y0 + rows[k] * res)
    cats = sorted({o.category for o in scene.objects})
    subtasks = []
    for i, cat in enumerate(rng.choice(cats, min(n_subtasks, len(cats)), replace=False)):
        insts = []
        for o in scene.objects:
            if o.category == cat:
                ox, oz = map_to_hab_xz(*o.xy)
                insts.append(GoalInstance(str(cat), o.id, (ox, (o.prism.z0 + o.prism.z1) / 2, oz), ()))
        subtasks.append(Subtask(i, str(cat), "object", None, 0, tuple(insts)))
    start_yaw = tuple(yaw_to_quat(float(rng.uniform(-np.pi, np.pi))))
    return Episode("0", f"{name}.scene.json.gz", (hx, 0.0, hz), start_yaw, tuple(subtasks))


class _StepTimer:
    """Run observer: wall time between consecutive steps of a subtask."""

    def __init__(self):
        self.ms: list[float] = []
        self._t: float | None = None

    def begin_subtask(self, sim, subtask) -> None:
        self._t = None

    def step(self, sim, team, observations, results) -> None:
        now = time.perf_counter()
        if self._t is not None:
            self.ms.append((now - self._t) * 1e3)
        self._t = now


def floor_step_ms(style: str, seed: int, tile: int, cfg: EdgeConfig, preset, max_steps: int, rounds: int = 3):
    """Median step time on ``generate_scene(seed, style=style)`` (tiled ``tile`` x ``tile``) over that
    on the bundled flat apt_0000, the same kind of episode on each, ``rounds`` interleaved runs."""
    from sim_harness.generator import generate_scene
    from sim_harness.tiling import tile_doc

    doc = generate_scene(seed, style=style)
    if tile > 1:
        doc = tile_doc(doc, tile, tile)
    flat = json.loads(gzip.decompress((BUNDLED_SCENES / "apt_0000.scene.json.gz").read_bytes()))
    opts = RunOptions(agents=1, max_steps=max_steps, perception=preset)
    ms: dict[str, list[float]] = {"flat": [], "floor": []}
    with tempfile.TemporaryDirectory() as scenes:
        runs = {}
        for key, d in (("flat", flat), ("floor", doc)):
            Path(scenes, f"{d['name']}.scene.json.gz").write_bytes(gzip.compress(json.dumps(d).encode()))
            scene = scene_from_dict(d, d["name"])
            runs[key] = (object_episode(scene, d["name"], seed), len(scene.prisms), scene.bounds)
        backend = BuiltinBackend(cfg, scenes)  # one backend: each scene is loaded once, as in a run
        for _ in range(rounds):
            for key in ("flat", "floor"):
                timer = _StepTimer()
                run_episode(runs[key][0], backend, cfg, opts, observer=timer)
                ms[key] += timer.ms
    flat_ms, floor_ms = statistics.median(ms["flat"]), statistics.median(ms["floor"])
    x0, y0, x1, y1 = runs["floor"][2]
    return {
        "floor_style": style if tile == 1 else f"{style} x{tile}x{tile}",
        "floor_size_m": [round(x1 - x0, 1), round(y1 - y0, 1)],
        "floor_prisms": runs["floor"][1],
        "flat_prisms": runs["flat"][1],
        "floor_steps": len(ms["floor"]),
        "flat_step_ms_median": round(flat_ms, 3),
        f"{style}_step_ms_median": round(floor_ms, 3),
        f"{style}_over_flat_step_ms": round(floor_ms / flat_ms, 3),
    }
