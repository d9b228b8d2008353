"""Benchmark: CPU latency of the onboard models and of one whole perception step; memory.

    python bench/perception.py --manifest out/models-random/manifest.yaml [--reps 10] [--threads 0]

Median latency of YOLO-World-s at 640 and 320 (letterbox + session + decoding), the MobileSAM
encoder (preprocessing + session) and decoder (per box), the CLIP image tower (one 224 px image)
and text tower (one prompt, uncached); one whole perception step on a 424 x 240 frame with 3 boxes
(CLIP relevance of the view, YOLO-World at ``--step-size``, SAM encoder, 3 decoder passes, one
batched CLIP pass over the 3 crops); and the peak resident memory with every session loaded.

Random-init models give arbitrary boxes, so the step runs the detector for real and then hands
SAM and CLIP three fixed boxes (goal, goal, vocabulary). The in-process baseline is one skfmm
distance on 240 x 240 (``bench/_baseline.py``). Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
from _baseline import skfmm_240_ms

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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--manifest", default="out/models-random/manifest.yaml")
    ap.add_argument("--reps", type=int, default=10)
    ap.add_argument("--threads", type=int, default=0, help="onnxruntime intra-op threads (0: its default)")
    ap.add_argument("--step-size", type=int, default=320, help="YOLO-World input size inside the step")
    args = ap.parse_args(argv)

    rss0 = _rss_mb()
    base = skfmm_240_ms(50)
    over = {
        "perception": {"manifest": args.manifest, "input_size": 640},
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
    real_detect = yolo.detect
    fixed = Detections(
        Boxes(
            np.array([[100, 60, 220, 200], [250, 80, 330, 180], [20, 120, 90, 230]], np.float64),
            np.array([0.9, 0.8, 0.7], np.float32),
            np.array([0, 0, 1]),
        ),
        ("chair", "chair", "couch"),
    )

    def detect_three(image):
        real_detect(image)
        return fixed

    yolo.detect = detect_three
    frame = PerceptionInput(rgb, depth, 0.0)
    out["step_ms"] = round(_median_ms(lambda: p.perceive(frame, goal, True), args.reps), 1)
    out["step_no_detect_ms"] = round(_median_ms(lambda: p.perceive(frame, goal, False), args.reps), 1)
    last = p.perceive(frame, goal, True)
    assert len(last.goal_detections) + len(last.object_detections) == 3
    out["step_input_size"] = args.step_size
    out["peak_rss_mb"] = round(_rss_mb(), 1)
    out["rss_before_load_mb"] = round(rss0, 1)
    out["load_s"] = round(load_s, 2)
    out["baseline_skfmm_240_ms"] = round(base, 2)
    out["step_vs_baseline"] = round(float(out["step_ms"]) / base, 1)
    out["threads"] = args.threads
    out["models"] = "RANDOM INIT" if "random" in args.manifest else args.manifest
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
