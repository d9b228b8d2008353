"""The one place onnxruntime sessions are built: providers, threads, signature check, warm-up.

Providers come from ``onnx.providers`` in order of preference. One this onnxruntime build does
not have is skipped, and the log says why; one that is present but fails to initialise (no GPU,
missing CUDA libraries) is caught the same way by comparing what the session actually got.
TensorRT gets, per model, the manifest's precision (FP16 only where the model's entry says fp16
and ``onnx.trt_fp16`` allows it) and an explicit optimisation profile for every dynamic input (the
manifest's ``dims`` ranges), so each engine is built once and never rebuilt at run time. Each model
has a cache folder of its own keyed by its sha256, precision and profile: a new file, precision or
profile builds a new engine instead of onnxruntime rebuilding (or wrongly reusing) a shared cache.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Callable
from typing import Any

import numpy as np
import onnxruntime as ort

from edge.config.paths import expand_home
from edge.config.schema import OnnxConfig
from edge.perception.errors import ModelError
from edge.perception.manifest import ModelSpec, check_signature

log = logging.getLogger("edge.perception")

PROVIDERS = {
    "tensorrt": "TensorrtExecutionProvider",
    "cuda": "CUDAExecutionProvider",
    "cpu": "CPUExecutionProvider",
}


def parse_providers(text: str) -> list[str]:
    names = [p.strip().lower() for p in text.split(",") if p.strip()]
    bad = [p for p in names if p not in PROVIDERS]
    if bad or not names:
        raise ModelError(
            f"config onnx.providers = {text!r}: expected a comma-separated list of {', '.join(PROVIDERS)}"
        )
    return names


def profile_shapes(spec: ModelSpec) -> tuple[str, str, str] | None:
    """TensorRT's ``trt_profile_min_shapes`` / ``opt`` / ``max`` strings for ``spec``'s dynamic inputs
    (``name:1x3x320x320,...``), or None when every input is static. ModelError names a dynamic
    dimension without a range in the manifest."""
    parts: list[list[str]] = [[], [], []]
    for t in spec.inputs:
        if all(isinstance(d, int) for d in t.shape):
            continue
        dims: list[tuple[int, int, int]] = []
        for d in t.shape:
            if isinstance(d, int):
                dims.append((d, d, d))
            elif d in spec.dims:
                dims.append(spec.dims[d])
            else:
                raise ModelError(
                    f"{spec.path}: input {t.name} dimension {d!r} has no range (models.{spec.role}.dims."
                    f"{d}: [min, opt, max]); TensorRT needs one to build the engine once"
                )
        for k in range(3):
            parts[k].append(f"{t.name}:" + "x".join(str(r[k]) for r in dims))
    if not parts[0]:
        return None
    return ",".join(parts[0]), ",".join(parts[1]), ",".join(parts[2])


def tensorrt_options(cfg: OnnxConfig, spec: ModelSpec | None) -> dict[str, Any]:
    """The TensorRT provider options of one model's session."""
    fp16 = cfg.trt_fp16 and (spec is None or spec.precision == "fp16")
    try:
        root = expand_home(cfg.trt_cache_dir, "onnx.trt_cache_dir")
    except ValueError as exc:
        raise ModelError(str(exc)) from None
    opts: dict[str, Any] = {"device_id": cfg.cuda_device, "trt_fp16_enable": fp16}
    cache = root
    if spec is not None:
        shapes = profile_shapes(spec)
        if shapes is not None:
            opts["trt_profile_min_shapes"], opts["trt_profile_opt_shapes"], opts["trt_profile_max_shapes"] = (
                shapes
            )
        digest = hashlib.sha256(repr((spec.sha256, "fp16" if fp16 else "fp32", shapes)).encode()).hexdigest()
        cache = root / f"{spec.role}-{digest[:16]}"
    cache.mkdir(parents=True, exist_ok=True)
    opts.update(
        trt_engine_cache_enable=True,
        trt_engine_cache_path=str(cache),
        trt_timing_cache_enable=True,
        trt_timing_cache_path=str(root),
    )
    return opts


def provider_chain(
    cfg: OnnxConfig, available: list[str] | None = None, spec: ModelSpec | None = None
) -> list[tuple[str, dict[str, Any]]]:
    """The providers to ask for, with their options (per model with ``spec``), after dropping the
    unavailable ones (logged). CPU always closes the chain, so a GPU build on a machine without
    a GPU still runs.
    """
    available = ort.get_available_providers() if available is None else available
    chain: list[tuple[str, dict[str, Any]]] = []
    for short in parse_providers(cfg.providers):
        name = PROVIDERS[short]
        if name not in available:
            log.warning(
                "onnxruntime provider %s unavailable (this onnxruntime build has %s); falling back",
                short,
                ", ".join(available),
            )
            continue
        opts: dict[str, Any] = {}
        if short == "tensorrt":
            opts = tensorrt_options(cfg, spec)
        elif short == "cuda":
            opts = {"device_id": cfg.cuda_device}
        chain.append((name, opts))
    if not any(n == PROVIDERS["cpu"] for n, _ in chain):
        chain.append((PROVIDERS["cpu"], {}))
    return chain


def session_options(cfg: OnnxConfig) -> ort.SessionOptions:
    so = ort.SessionOptions()
    so.intra_op_num_threads = cfg.intra_op_threads
    so.inter_op_num_threads = cfg.inter_op_threads
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.log_severity_level = 3  # errors only: provider fallbacks are logged by us, with the reason
    return so


def load_session(spec: ModelSpec, cfg: OnnxConfig) -> ort.InferenceSession:
    """Open ``spec.path`` with the configured providers and check its signature against the manifest."""
    path = spec.path
    if not path.is_file():
        raise ModelError(f"{path}: missing (manifest models.{spec.role}.file)")
    chain = provider_chain(cfg, spec=spec)
    try:
        sess = ort.InferenceSession(
            str(path),
            sess_options=session_options(cfg),
            providers=[n for n, _ in chain],
            provider_options=[o for _, o in chain],
        )
    except Exception as exc:  # onnxruntime raises its own exception types (InvalidProtobuf, Fail, ...)
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ModelError(f"{path}: not a loadable ONNX model (models.{spec.role}): {first}") from None
    got = sess.get_providers()
    asked = [n for n, _ in chain]
    if got and asked and got[0] != asked[0]:
        log.warning("%s: provider %s did not initialise; running on %s", path.name, asked[0], ", ".join(got))
    problems = check_signature(spec, sess)
    if problems:
        raise ModelError(problems)
    log.info("%s: loaded on %s", path.name, got[0] if got else "?")
    return sess


def warm_up(
    sess: ort.InferenceSession, feeds: dict[str, np.ndarray], runs: int, run: Callable | None = None
) -> None:
    """``runs`` dummy inferences (TensorRT builds or loads its engine on the first)."""
    for _ in range(runs):
        (run or sess.run)(None, feeds)
