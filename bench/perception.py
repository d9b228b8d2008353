"""Benchmark: CPU latency of the onboard models and of one whole perception step; memory.

    python bench/perception.py --manifest out/models-random/manifest.yaml [--reps 10] [--threads 0]
    python bench/perception.py --test-graphs   # no full-size models: the tests' small graphs, labelled

Median latency of YOLO-World-s at 640 and 320 (letterbox + session + decoding), the MobileSAM
encoder (preprocessing + session) and decoder (per box), the CLIP image tower (one 224 px image)
and text tower (one prompt, uncached); one whole perception step on a 424 x 240 frame with 3 boxes
(CLIP relevance of the view, YOLO-World at ``--step-size``, SAM encoder, 3 decoder passes, one
batched CLIP pass over the 3 crops); and the peak resident memory with every session loaded.

Random-init models give arbitrary boxes, so the step runs the detector for real and then hands
SAM and CLIP three fixed boxes (goal, goal, vocabulary). The in-process baseline is one skfmm
distance on 240 x 240 (``bench/_baseline.py``). Prints one JSON line.

The CPU chain (the ``go1_cpu`` profile, issue 24): ``cpu_chain_step_ms`` is one synchronous step of
it (CLIP relevance, YOLO-World at 320, depth_box masks for the same three boxes, one batched CLIP
pass over the 3 crops), i.e. what the async detector's worker and the tick together spend on a
detector frame; ``cpu_chain_tick_ms`` is what the 2 Hz tick itself waits for with the async
detector (the relevance alone); ``cpu_chain_over_skfmm`` is the step's median over the skfmm
baseline sampled between the same repetitions. ``loadavg`` (1, 5, 15 min) is printed at the start
and the end.

Full-size models (even random-init) come only from ``python -m models.export`` in the export venv
(torch, ultralytics). Without that manifest (or with ``--test-graphs``) the bench says so on stderr
and runs the tests' graphs (``tests/perception_graphs.py``: the real signatures, trivial compute);
``models`` then reads "TEST GRAPHS ..." and the timings measure the chain's own work (preprocessing,
decoding, masks, crops), not the networks.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
from _baseline import Baseline, skfmm_240_ms
from _test_graphs import TEST_GRAPHS, say_missing, test_graph_models

from edge.config.loader import apply_overrides, load_profile
from edge.decision.goals import Goal
from edge.perception import PerceptionInput, build_perception
from edge.perception.decode import Boxes
from edge.perception.models import Detections


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _median_ms(fn, reps: int, warm: int = 2) -> float:
    for _ in range(warm):
        fn()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def _models(args) -> tuple[str, dict, str]:
    """(manifest, config overrides the models need, what to call them in the output)."""
    path = Path(args.manifest)
    if not args.test_graphs and path.is_file():
        return str(path), {}, "RANDOM INIT" if "random" in args.manifest else args.manifest
    if not args.test_graphs:
        say_missing("bench/perception.py", path)
    manifest, need = test_graph_models("bench-perception-graphs-")
    return manifest, {"perception": need}, TEST_GRAPHS


def _loadavg() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


def _fixed_boxes(yolo, boxes: Detections) -> None:
    """The detector runs for real, then hands on ``boxes`` (random-init weights box nothing useful)."""
    real_detect = yolo.detect

    def detect_three(image):
        real_detect(image)
        return boxes

    yolo.detect = detect_three


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--manifest", default="out/models-random/manifest.yaml")
    ap.add_argument("--reps", type=int, default=10)
    ap.add_argument("--threads", type=int, default=0, help="onnxruntime intra-op threads (0: its default)")
    ap.add_argument("--step-size", type=int, default=320, help="YOLO-World input size inside the step")
    ap.add_argument("--test-graphs", action="store_true", help="the tests' small graphs, not --manifest")
    args = ap.parse_args(argv)

    load0 = _loadavg()
    manifest, need, models = _models(args)
    rss0 = _rss_mb()
    base = skfmm_240_ms(50)
    over = {
        "perception": {**need.get("perception", {}), "manifest": manifest, "input_size": 640},
        "onnx": {"providers": "cpu", "intra_op_threads": args.threads},
    }
    cfg = apply_overrides(load_profile("go1"), over)
    t0 = time.perf_counter()
    p = build_perception(cfg)
    load_s = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (cfg.camera.height, cfg.camera.width, 3), dtype=np.uint8)
    depth = np.full((cfg.camera.height, cfg.camera.width), 2.0, np.float32)
    goal = p.prepare_goal(Goal("object", "chair"))
    out: dict[str, float | int | str] = {}

    yolo = p.yolo
    for size in (640, 320):
        yolo.size = size
        out[f"yolo_world_{size}_ms"] = round(_median_ms(lambda: yolo.detect(rgb), args.reps), 1)

    out["sam_encoder_ms"] = round(_median_ms(lambda: p.sam.set_image(rgb), args.reps), 1)
    box = (100.0, 60.0, 220.0, 200.0)
    out["sam_decoder_ms"] = round(_median_ms(lambda: p.sam.segment(box), args.reps), 2)
    crop = rgb[60:200, 100:220]
    out["clip_image_ms"] = round(_median_ms(lambda: p.clip.embed_images([crop]), args.reps), 1)
    texts = iter(f"a photo of a thing number {i}" for i in range(10**6))  # never cached
    out["clip_text_ms"] = round(_median_ms(lambda: p.clip._run_text([next(texts)]), args.reps), 1)

    # The whole step: the detector runs for real, then three fixed boxes go to SAM and CLIP.
    yolo.size = args.step_size
    fixed = Detections(
        Boxes(
            np.array([[100, 60, 220, 200], [250, 80, 330, 180], [20, 120, 90, 230]], np.float64),
            np.array([0.9, 0.8, 0.7], np.float32),
            np.array([0, 0, 1]),
        ),
        ("chair", "chair", "couch"),
    )

    _fixed_boxes(yolo, fixed)
    frame = PerceptionInput(rgb, depth, 0.0)
    out["step_ms"] = round(_median_ms(lambda: p.perceive(frame, goal, True), args.reps), 1)
    out["step_no_detect_ms"] = round(_median_ms(lambda: p.perceive(frame, goal, False), args.reps), 1)
    last = p.perceive(frame, goal, True)
    assert len(last.goal_detections) + len(last.object_detections) == 3
    out["step_input_size"] = args.step_size

    # The CPU chain: go1_cpu (YOLO-World at 320, depth_box masks), measured synchronously.
    cpu_over = {"perception": {**need.get("perception", {}), "manifest": manifest}, "onnx": over["onnx"]}
    cpu = build_perception(apply_overrides(load_profile("go1_cpu"), cpu_over))
    assert cpu.sam is None and cpu.yolo.size == 320
    _fixed_boxes(cpu.yolo, fixed)
    near = np.full((cfg.camera.height, cfg.camera.width), 3.5, np.float32)  # a wall behind ...
    for x1, y1, x2, y2 in fixed.boxes.xyxy.astype(int):  # ... an object filling the middle of each box
        near[(y1 + y2) // 2 - (y2 - y1) // 3 : y2, x1 + (x2 - x1) // 5 : x2 - (x2 - x1) // 5] = 1.6
    cpu_frame = PerceptionInput(rgb, near, 0.0)
    cpu_goal = cpu.prepare_goal(Goal("object", "chair"))
    chain = Baseline()
    times = []
    for k in range(args.reps + 2):
        chain.sample()
        t0 = time.perf_counter()
        last = cpu.perceive(cpu_frame, cpu_goal, True)
        if k >= 2:  # two warm-up steps
            times.append((time.perf_counter() - t0) * 1e3)
    assert len(last.goal_detections) + len(last.object_detections) == 3 and "depth_box_ms" in last.timings_ms
    out["cpu_chain_step_ms"] = round(statistics.median(times), 1)
    out["cpu_chain_over_skfmm"] = round(statistics.median(times) / chain.median_ms(), 2)
    out["cpu_chain_tick_ms"] = round(
        _median_ms(lambda: cpu.perceive(cpu_frame, cpu_goal, False), args.reps), 1
    )
    out["cpu_chain_skfmm_240_ms"] = round(chain.median_ms(), 2)
    out["cpu_chain_last_timings_ms"] = {k: round(v, 2) for k, v in last.timings_ms.items()}
    out["peak_rss_mb"] = round(_rss_mb(), 1)
    out["rss_before_load_mb"] = round(rss0, 1)
    out["load_s"] = round(load_s, 2)
    out["baseline_skfmm_240_ms"] = round(base, 2)
    out["step_vs_baseline"] = round(float(out["step_ms"]) / base, 1)
    out["threads"] = args.threads
    out["models"] = models
    out["loadavg"] = {"start": load0, "end": _loadavg()}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
