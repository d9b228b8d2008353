"""Benchmark: the client-side cost of one VLM decision, server time excluded.

Marker selection and drawing, image downscaling and JPEG/base64 encoding, request building
(``VLMJudge.prepare``), and parsing the four stage answers from canned responses. The baseline
in the same process is one JPEG encode of the full camera frame. Prints one JSON line.
"""

from __future__ import annotations

import json
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import cv2
import numpy as np
from fake_vlm_server import GOOD

from edge.config.loader import load_profile
from edge.decision.goals import Goal
from edge.vlm.check import sample_request
from edge.vlm.judge import VLMJudge
from edge.vlm.protocol import letter_probabilities, message_text, yes_probability


def main(reps: int = 100) -> None:
    cv2.setNumThreads(1)
    cfg = load_profile("sim_goat")
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (cfg.camera.height, cfg.camera.width, 3), dtype=np.uint8)
    req = sample_request(cfg, rgb, Goal("object", "stove"))
    judge = VLMJudge(cfg)
    times, base = [], []
    for _ in range(reps + 5):
        t0 = time.perf_counter()
        prep = judge.prepare(req)
        message_text(GOOD["caption"])
        yes_probability(GOOD["gate"])
        yes_probability(GOOD["frontier"])
        letter_probabilities(GOOD["select"], prep.letters)
        times.append((time.perf_counter() - t0) * 1e3)
        t0 = time.perf_counter()
        cv2.imencode(".jpg", rgb, [cv2.IMWRITE_JPEG_QUALITY, cfg.vlm.jpeg_quality])
        base.append((time.perf_counter() - t0) * 1e3)
    judge.close()
    med, b = statistics.median(times[5:]), statistics.median(base[5:])
    print(
        json.dumps(
            {
                "decision_overhead_ms_median": round(med, 3),
                "baseline_jpeg_frame_ms_median": round(b, 3),
                "ratio_to_jpeg": round(med / b, 2),
                "reps": reps,
            }
        )
    )


if __name__ == "__main__":
    main()
