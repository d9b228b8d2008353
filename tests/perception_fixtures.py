"""Shared pieces of the perception tests: the real test data and a ready model set of test graphs.

Real data (``scripts/test_data.sh`` puts it in ``.cache/testdata``): Debian darknet's photos and
nudenet 3.4.2's trained YOLOv8n detector. Where it is missing the tests that need it skip; under
``CI=true`` they fail instead, so CI cannot pass without having run them.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort
import perception_graphs as graphs
import pytest

from edge.perception.tokenizer import default_tokenizer

ROOT = Path(__file__).resolve().parents[1]
TESTDATA = Path(os.environ.get("ANYGOAL_TESTDATA", ROOT / ".cache" / "testdata"))
NUDENET = TESTDATA / "nudenet" / "320n.onnx"
PHOTOS = TESTDATA / "darknet"

# The test detector's anchors at input size 320 for a 424 x 240 frame (gain 320/424, top pad 69).
INPUT_SIZE = 320
ANCHOR_BOXES = np.array(
    [
        [160.0, 160.0, 64.0, 64.0],  # "chair"
        [80.0, 200.0, 40.0, 40.0],  # "sofa"
        [260.0, 130.0, 48.0, 40.0],  # "chair" (a second instance)
        [300.0, 240.0, 6.0, 6.0],  # "lamp", tiny: its mask is under min_mask_area_px
    ],
    dtype=np.float32,
)
ANCHOR_NAMES = ("chair", "sofa", "chair", "lamp")


def require(path: Path, what: str) -> Path:
    if path.exists():
        return path
    msg = f"{what} missing at {path} (run scripts/test_data.sh)"
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(msg)
    pytest.skip(msg)


def photo(name: str) -> np.ndarray:
    """An RGB uint8 photo from Debian's darknet package."""
    path = require(PHOTOS / name, f"darknet photo {name}")
    return cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)


def text_embeddings(names, workdir: Path) -> np.ndarray:
    """What the test CLIP text graph gives ``names`` (the graph is deterministic)."""
    path = graphs.clip_text(workdir / "clip_text_probe.onnx")
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    e = sess.run(None, {"tokens": default_tokenizer().tokenize(list(names))})[0]
    return e / np.linalg.norm(e, axis=1, keepdims=True)


def build_model_set(workdir: Path, slots: int | None = None, clip_source: str = "openai") -> Path:
    """The five test graphs (anchors as above, embeddings of their names) and their manifest."""
    workdir.mkdir(parents=True, exist_ok=True)
    embeddings = text_embeddings(ANCHOR_NAMES, workdir)
    return graphs.model_set(workdir, ANCHOR_BOXES, embeddings, slots, clip_source)


def frame_box(k: int) -> tuple[float, float, float, float]:
    """Anchor k's box in 424 x 240 frame pixels (undoing the letterbox by hand)."""
    gain, top = INPUT_SIZE / 424, 69
    cx, cy, w, h = ANCHOR_BOXES[k]
    return ((cx - w / 2) / gain, (cy - h / 2 - top) / gain, (cx + w / 2) / gain, (cy + h / 2 - top) / gain)


def overrides(**extra) -> dict:
    base = {
        "perception.text_prompt": "{}",
        "perception.vocabulary": "sofa,lamp",
        "perception.input_size": INPUT_SIZE,
        "onnx.providers": "cpu",
        "onnx.warmup_runs": 0,  # the tests' first call is the warm-up (one fixture keeps the real one)
    }
    base.update(extra)
    return base
