"""A run rebuilt from its parsed arguments: the episodes, config, run options, backend, perception and
VLM endpoint that ``sim_harness run``'s options describe. The serial run (``cli``), each ``--workers``
process (``parallel``) and each ``--distributed`` robot process (``distributed``) build theirs with
these, from the same arguments; this module imports none of them."""

from __future__ import annotations

import argparse
import dataclasses

from edge.config.loader import load
from sim_harness.episodes import load_episodes
from sim_harness.perception_models import make_preset


def select_episodes(args) -> list:
    """The episodes the run's arguments select (before ``--shard``)."""
    episodes = load_episodes(args.episodes)
    if args.per_scene is not None:
        episodes = first_per_scene(episodes, args.per_scene)
    return episodes if args.limit is None else episodes[: args.limit]


def setup_run(args, intra_op_threads: int | None = None):
    """The config, run options, backend, perception and VLM endpoint the run's arguments describe.
    Each ``--workers`` process builds its own with this, from the same arguments; it passes
    ``intra_op_threads=1`` so that onnxruntime's default pool (every core) does not run in each worker."""
    from sim_harness.runner import RunOptions

    cfg = run_config(args)
    preset = run_preset(args)
    vlm = None
    if args.vlm:
        from sim_harness.sim_vlm import open_vlm

        vlm = open_vlm(args.vlm)
        cfg = vlm.configure(cfg)
    perception = None
    if args.perception == "onnx":  # the real models on rendered RGB (random weights: plumbing + latency)
        from edge.perception import build_perception

        cfg = dataclasses.replace(cfg, perception=dataclasses.replace(cfg.perception, backend="onnx"))
        if intra_op_threads is not None and cfg.onnx.intra_op_threads == 0:
            onnx = dataclasses.replace(cfg.onnx, intra_op_threads=intra_op_threads)
            cfg = dataclasses.replace(cfg, onnx=onnx)
        perception = build_perception(cfg)
    backend = run_backend(args, cfg)
    opts = RunOptions(
        agents=args.agents, rule=args.rule, seed=args.seed, max_steps=args.max_steps, perception=preset
    )
    return cfg, opts, backend, perception, vlm


def run_config(args: argparse.Namespace):
    """The profile with the run's policy and memory switches."""
    cfg = load(args.profile)
    cfg = dataclasses.replace(cfg, decision=dataclasses.replace(cfg.decision, policy=args.policy))
    if args.no_memory:
        cfg = dataclasses.replace(cfg, memory=dataclasses.replace(cfg.memory, enabled=False))
    return cfg


def first_per_scene(episodes: list, k: int) -> list:
    """The first ``k`` episodes of every scene, in file order."""
    seen: dict[str, int] = {}
    out = []
    for e in episodes:
        if seen.get(e.scene_id, 0) < k:
            out.append(e)
            seen[e.scene_id] = seen.get(e.scene_id, 0) + 1
    return out


def run_preset(args):
    overrides = list(args.perception_param or [])
    for flag in ("miss_rate", "false_positive_rate"):
        value = getattr(args, flag)
        if value is not None:
            if args.perception_model != "ideal":
                raise ValueError(
                    f"--{flag.replace('_', '-')} applies to --perception-model ideal; the simulated "
                    "models set recall and false positives through --perception-param detector.KEY=VALUE"
                )
            overrides.append(f"{flag}={value}")
    return make_preset(args.perception_model, overrides, args.relevance)


def run_backend(args, cfg):
    if args.backend == "habitat":
        from sim_harness.habitat_backend import HabitatBackend

        return HabitatBackend(cfg, args.scenes)
    from sim_harness.backend import BuiltinBackend

    return BuiltinBackend(cfg, args.scenes)
