"""``edge run --source sim``: the robot runtime on the harness's episodes, one ``runtime_source``
episode after another through ``serial.run`` (the same files as ``python -m sim_harness run``).

edge never imports the harness: ``edge run`` finds ``run_sim`` as the entry point ``sim`` of the
group ``anygoal_edge.sources`` (pyproject.toml). Per episode: a checkpoint folder of its own under
``--checkpoint-dir`` (``--fresh-map`` moves the old files aside), SIGTERM/SIGINT stop the run after
the episode's clean shutdown (``Terminated``), and a start-up failure ends the run with its exit
code (``edge/runtime/errors.py``)."""

from __future__ import annotations

import argparse
import json
import logging
from functools import partial
from pathlib import Path

from edge.config.schema import EdgeConfig
from edge.runtime.app import checkpoint_dir, record_events, usable_checkpoint_root
from edge.runtime.checkpoint import Checkpointer
from edge.runtime.errors import EXIT_OK, SourceError
from edge.service.sdnotify import SdNotifier
from sim_harness.backend import BuiltinBackend
from sim_harness.episodes import load_episodes
from sim_harness.paths import BUNDLED_EPISODES, BUNDLED_SCENES
from sim_harness.runner import RunOptions
from sim_harness.runtime_source import run_episode
from sim_harness.serial import run

log = logging.getLogger("edge.runtime")


class Terminated(Exception):
    """SIGTERM/SIGINT during a simulated run: stop after this episode's clean shutdown."""


def run_sim(cfg: EdgeConfig, args: argparse.Namespace) -> int:
    """``edge run --source sim`` (the entry point ``sim`` of ``anygoal_edge.sources``): ``args`` are
    ``edge run``'s (``edge.runtime.app.add_run_arguments``), ``cfg`` the profile with its overrides."""
    episodes = load_episodes(args.episodes or str(BUNDLED_EPISODES))
    if args.limit is not None:
        episodes = episodes[: args.limit]
    if not episodes:
        raise SourceError(f"no episodes in {args.episodes or BUNDLED_EPISODES}")
    backend = BuiltinBackend(cfg, args.scenes or str(BUNDLED_SCENES))
    opts = RunOptions(agents=1, rule=args.rule, seed=args.seed, max_steps=args.max_steps)
    events = record_events(cfg, args)
    ck_root = (
        checkpoint_dir(cfg, args.checkpoint_dir) if args.checkpoint_dir and cfg.runtime.checkpoints else None
    )
    if ck_root is not None:
        usable_checkpoint_root(ck_root)
    runner = partial(
        _sim_episode,
        events=events,
        realtime=args.realtime,
        fps=args.fps,
        ck_root=ck_root,
        fresh=args.fresh_map,
        notifier=SdNotifier.from_env(),
    )
    out = Path(args.out)
    info = {  # the same run description as the harness's, so the two metrics.json files compare
        "episodes": str(args.episodes or BUNDLED_EPISODES),
        "scenes": str(args.scenes or BUNDLED_SCENES),
        "profile": args.profile or "sim_goat",
        "per_scene": None,
        "backend": "builtin",
    }
    try:
        metrics = run(episodes, backend, cfg, opts, out, episode_runner=runner, info=info)
    except Terminated as exc:
        log.info("%s: stopped cleanly", exc)
        return EXIT_OK
    finally:
        for ev in events:
            close = getattr(ev, "close", None)
            if close is not None:
                close()
    keys = ("subtask_sr", "spl", "soft_spl", "episode_sr", "n_subtasks", "n_episodes")
    print(json.dumps({k: metrics[k] for k in keys}))
    print(f"results: {out / 'metrics.json'}, {out / 'subtasks.csv'}, pictures in {out / 'episodes'}")
    return EXIT_OK


def _sim_episode(
    episode,
    backend,
    cfg,
    opts,
    recorder=None,
    perception=None,
    *,
    observer=None,
    on_subtask=None,
    record_errors=False,
    events,
    realtime,
    fps,
    ck_root,
    fresh,
    notifier,
):
    checkpointer = None
    if ck_root is not None:  # one folder per episode: a restart resumes this episode's own map
        checkpointer = Checkpointer(
            ck_root / f"{Path(episode.scene_id).name.split('.')[0]}_ep{episode.episode_id}", fresh=fresh
        )
    stopped = []
    log_ = run_episode(
        episode,
        backend,
        cfg,
        opts,
        recorder,
        perception,
        observer=observer,
        on_subtask=on_subtask,
        record_errors=record_errors,
        events=events,
        realtime=realtime,
        fps=fps,
        checkpointer=checkpointer,
        notifier=notifier,
        signals=True,
        on_end=stopped.append,
    )
    if stopped and stopped[0].startswith("SIG"):
        raise Terminated(stopped[0])
    return log_
