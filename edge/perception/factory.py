"""Build the configured perception, and check the model files (``edge models check``).

``build_perception`` runs every check ``edge models check`` runs (manifest structure, files,
hashes, each session's signature) before it returns, and raises ``ModelError`` (one line naming
the file and the manifest field) on the first problem, so a robot never starts half-blind.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import Any

from edge.config.schema import EdgeConfig, OnnxConfig
from edge.decision.goals import Goal
from edge.perception.errors import ModelError, PerceptionError
from edge.perception.interface import Perception, PerceptionInput, PerceptionOutput
from edge.perception.manifest import Manifest, check_clip_sources, check_files, load_manifest
from edge.perception.session import load_session

log = logging.getLogger("edge.perception")


class NoPerception:
    """``perception.backend: none``: nothing is detected and there is no relevance (explore only)."""

    name = "none"

    def describe(self) -> dict[str, Any]:
        return {"name": "NONE", "summary": "no perception (no detections, no relevance)", "params": {}}

    def prepare_goal(self, goal: Goal) -> Goal:
        return goal

    def perceive(self, frame: PerceptionInput, goal: Goal, detect: bool) -> PerceptionOutput:
        return PerceptionOutput(None, (), None)


def build_perception(cfg: EdgeConfig, manifest_path: str | Path | None = None) -> Perception:
    """The perception ``cfg.perception.backend`` names, with its models loaded, checked and warm.

    Raises ModelError for any model problem; ``sim`` exists only inside the simulation harness.
    """
    backend = cfg.perception.backend
    if backend == "none":
        return NoPerception()
    if backend == "sim":
        raise PerceptionError(
            "perception.backend = 'sim': the simulated perception reads the simulator's scene and is built "
            "by the simulation harness; a robot needs 'onnx'"
        )
    from edge.perception.models import Clip, MobileSam, YoloWorld
    from edge.perception.onnx_perception import OnnxPerception

    manifest = load_manifest(manifest_path or cfg.perception.manifest)
    manifest = used_models(manifest, cfg)
    problems = check_files(manifest)
    refused, warnings = check_clip_sources(manifest)
    if problems or refused:
        raise ModelError(refused + problems)
    for line in warnings:
        log.warning("%s", line)
    m = manifest.models
    yolo = YoloWorld(m["yolo_world"], cfg.perception, cfg.onnx)
    sam = (
        MobileSam(m["sam_encoder"], m["sam_decoder"], cfg.perception, cfg.onnx)
        if "sam_encoder" in m
        else None
    )
    clip = Clip(m["clip_image"], m["clip_text"], cfg.onnx)
    return OnnxPerception(cfg, manifest, yolo, sam, clip)


def used_models(manifest: Manifest, cfg: EdgeConfig) -> Manifest:
    """The manifest's models this config runs: with ``perception.mask: depth_box`` the SAM entries
    stay in the file (the format lists five roles) but their files are neither checked nor loaded,
    so a CPU-only robot need not carry them."""
    if cfg.perception.mask != "depth_box":
        return manifest
    keep = {role: spec for role, spec in manifest.models.items() if not role.startswith("sam_")}
    return dataclasses.replace(manifest, models=keep)


def check_models(manifest_path: str | Path, onnx_cfg: OnnxConfig | None = None) -> list[str]:
    """Every problem with the manifest and its files, one line each (empty: all good).

    Sessions open on the CPU provider only: a signature does not depend on the provider, and a
    check should not build TensorRT engines.
    """
    try:
        manifest = load_manifest(manifest_path)
    except ModelError as exc:
        return exc.problems
    problems = check_clip_sources(manifest)[0] + check_files(manifest)
    cpu = OnnxConfig(providers="cpu", warmup_runs=0) if onnx_cfg is None else onnx_cfg
    for spec in manifest.models.values():
        if not spec.path.is_file():
            continue
        try:
            load_session(spec, cpu)
        except ModelError as exc:
            problems.extend(exc.problems)
    return problems
