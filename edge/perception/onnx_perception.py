"""The robot's perception: YOLO-World boxes -> MobileSAM masks -> CLIP match scores and relevance.

Per goal (``prepare_goal``): the vocabulary is the goal's category plus the standing vocabulary
(``perception.vocabulary``), embedded once by the CLIP text tower (cached per name) as bare names,
as YOLO-World's text slots expect, so a new goal costs text passes, never a new model. The goal
itself is embedded (text for object and description goals, the photo for image goals) into
``Goal.embedding``.

Per frame (``perceive``):
- relevance: CLIP image embedding of the whole view against the goal embedding, cosine mapped to
  [0, 1] by a linear ramp between two configured cosines (``relevance_*_cos``). CLIP cosines
  live in narrow, modality-specific bands (text-image about 0.1-0.35, image-image about 0.4-1),
  so each modality has its own ramp. ``perception.relevance: false`` returns None (the value map
  then behaves as with no semantic source).
- on detector frames: boxes (goal's category first, then the vocabulary, at most
  ``max_detections``), the SAM encoder once, the decoder per box, masks under
  ``min_mask_area_px`` dropped; one batched CLIP pass over the box crops gives each detection an
  embedding (object memory) and, for image and description goals, a match score (same ramps,
  ``match_*_cos``). Image and description candidates under ``match_threshold`` are dropped;
  description candidates are ranked by their match.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import cv2
import numpy as np

from edge.config.schema import EdgeConfig
from edge.decision.goals import Goal
from edge.mapping.goal_projector import GoalDetection
from edge.perception.depth_mask import DepthBoxMasks
from edge.perception.errors import InputError
from edge.perception.interface import PerceptionInput, PerceptionOutput
from edge.perception.manifest import Manifest
from edge.perception.models import Clip, MobileSam, YoloWorld
from edge.perception.preprocess import crop


def ramp(cos: float, bounds: tuple[float, float]) -> float:
    """Linear calibration of a cosine: ``bounds[0]`` -> 0, ``bounds[1]`` -> 1, clipped."""
    lo, hi = bounds
    if hi <= lo:
        return 1.0 if cos >= hi else 0.0
    return float(np.clip((cos - lo) / (hi - lo), 0.0, 1.0))


def vocabulary_names(text: str) -> list[str]:
    return list(dict.fromkeys(n.strip().lower() for n in text.split(",") if n.strip()))


def check_frame(frame: PerceptionInput, height: int, width: int) -> None:
    """The frame contract: RGB (H, W, 3) uint8 and depth (H, W) float32 at the camera's size."""
    rgb, depth = frame.rgb, frame.depth
    if rgb is None:
        raise InputError("frame.rgb: missing (ONNX perception needs the colour image)")
    if not isinstance(rgb, np.ndarray) or rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise InputError(
            f"frame.rgb: expected (H, W, 3) uint8 RGB, got {getattr(rgb, 'shape', None)} "
            f"{getattr(rgb, 'dtype', type(rgb).__name__)}"
        )
    if rgb.shape[:2] != (height, width):
        raise InputError(
            f"frame.rgb: {rgb.shape[1]}x{rgb.shape[0]} but camera.width x camera.height is {width}x{height}"
        )
    if not isinstance(depth, np.ndarray) or depth.dtype != np.float32 or depth.ndim != 2:
        raise InputError(
            f"frame.depth: expected (H, W) float32 metres, got {getattr(depth, 'shape', None)} "
            f"{getattr(depth, 'dtype', type(depth).__name__)}"
        )
    if depth.shape != rgb.shape[:2]:
        raise InputError(
            f"frame.depth: {depth.shape[1]}x{depth.shape[0]} does not match frame.rgb "
            f"{rgb.shape[1]}x{rgb.shape[0]} (masks must align with depth)"
        )


def goal_image(goal: Goal) -> np.ndarray:
    img = goal.image
    if isinstance(img, str):
        img = load_goal_image(img)
    if not isinstance(img, np.ndarray) or img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise InputError(
            f"goal.image: expected an (H, W, 3) uint8 RGB photo, got {getattr(img, 'shape', None)} "
            f"{getattr(img, 'dtype', type(img).__name__)} (category {goal.category!r})"
        )
    if min(img.shape[:2]) < 8:
        raise InputError(
            f"goal.image: {img.shape[1]}x{img.shape[0]} is too small to match (category {goal.category!r})"
        )
    return img


def load_goal_image(path: str) -> np.ndarray:
    """A goal photo from disk as RGB uint8; InputError naming the file when it cannot be read."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InputError(f"{path}: unreadable goal image (missing, or not a JPEG/PNG/... file)")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


@dataclasses.dataclass
class _Prepared:
    key: tuple
    detector_label: str
    embedding: np.ndarray  # the goal's CLIP embedding (text or image)
    image_goal: bool


class OnnxPerception:
    """Implements ``edge.perception.Perception`` on onnxruntime (built by ``build_perception``)."""

    name = "onnx"

    def __init__(
        self, cfg: EdgeConfig, manifest: Manifest, yolo: YoloWorld, sam: MobileSam | None, clip: Clip
    ):
        """``sam`` None: ``perception.mask: depth_box`` (edge/perception/depth_mask.py)."""
        self.cfg, self.pcfg = cfg, cfg.perception
        self.manifest = manifest
        self.yolo, self.sam, self.clip = yolo, sam, clip
        self.depth_box = DepthBoxMasks(cfg.camera) if sam is None else None
        self.vocabulary = vocabulary_names(self.pcfg.vocabulary)
        self._prepared: _Prepared | None = None

    def describe(self) -> dict[str, Any]:
        models = {
            role: {"file": str(spec.path), "sha256": spec.sha256}
            for role, spec in self.manifest.models.items()
        }
        provider = self.yolo.session.get_providers()[0]
        return {
            "name": "ONNX",
            "summary": (
                f"ONNX YOLO-World@{self.yolo.size} + {'MobileSAM' if self.sam else 'depth-box masks'} + "
                f"CLIP ({provider}; weights: "
                f"{self.manifest.weights}; manifest {self.manifest.path})"
            ),
            "params": {
                k: getattr(self.pcfg, k)
                for k in ("input_size", "yolo_confidence", "yolo_iou", "min_mask_area_px", "match_threshold")
            },
            "models": models,
            "weights": self.manifest.weights,
        }

    # --- goals -------------------------------------------------------------------------------

    def _prompt(self, name: str) -> str:
        return self.pcfg.text_prompt.format(name) if "{}" in self.pcfg.text_prompt else name

    def _key(self, goal: Goal) -> tuple:
        img = None if goal.image is None else (id(goal.image), getattr(goal.image, "shape", None))
        return (goal.modality, goal.label, goal.text, img)

    def prepare_goal(self, goal: Goal) -> Goal:
        label = goal.label
        names = [label, *(n for n in self.vocabulary if n != label)]
        if not self.yolo.open_vocab:  # the standing vocabulary is a wish list; the goal is not
            names = [n for n in names if n == label or n in self.yolo.names]
        self.yolo.validate_vocabulary(names)
        # The detector's slots get the bare names (what Ultralytics' set_classes embeds, and what
        # YOLO-World's confidence threshold assumes); the prompt template is CLIP's own matching.
        feats = self.clip.embed_texts(names) if self.yolo.open_vocab else None
        self.yolo.set_vocabulary(names, feats)
        if goal.modality == "image":
            emb = self.clip.embed_images([goal_image(goal)])[0]
        elif goal.modality == "description":
            emb = self.clip.embed_texts([goal.text])[0]
        else:
            emb = self.clip.embed_texts([self._prompt(label)])[0]
        self._prepared = _Prepared(self._key(goal), label, emb, goal.modality == "image")
        return dataclasses.replace(goal, embedding=tuple(float(v) for v in emb))

    # --- frames ------------------------------------------------------------------------------

    def perceive(self, frame: PerceptionInput, goal: Goal, detect: bool) -> PerceptionOutput:
        cam = self.cfg.camera
        check_frame(frame, cam.height, cam.width)
        if self._prepared is None or self._prepared.key != self._key(goal):
            self.prepare_goal(goal)
        prep = self._prepared
        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        relevance = None
        if self.pcfg.relevance:
            view = self.clip.embed_images([frame.rgb])[0]
            bounds = self.pcfg.relevance_image_cos if prep.image_goal else self.pcfg.relevance_text_cos
            relevance = ramp(float(view @ prep.embedding), bounds)
            timings["clip_view_ms"] = (time.perf_counter() - t0) * 1e3
        if not detect:
            timings["total_ms"] = (time.perf_counter() - t0) * 1e3
            return PerceptionOutput(None, (), relevance, timings_ms=timings)
        goal_dets, others = self._detect(frame.rgb, goal, prep, timings, frame.depth)
        timings["total_ms"] = (time.perf_counter() - t0) * 1e3
        return PerceptionOutput(tuple(goal_dets), tuple(others), relevance, timings_ms=timings)

    def detect_only(self, frame: PerceptionInput, goal: Goal) -> PerceptionOutput:
        """The detector alone (boxes, masks, crop CLIP), no relevance: the work of
        ``perception.async_detector``'s worker (edge/perception/async_detector.py)."""
        cam = self.cfg.camera
        check_frame(frame, cam.height, cam.width)
        if self._prepared is None or self._prepared.key != self._key(goal):
            self.prepare_goal(goal)
        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        goal_dets, others = self._detect(frame.rgb, goal, self._prepared, timings, frame.depth)
        timings["detector_ms"] = (time.perf_counter() - t0) * 1e3
        return PerceptionOutput(tuple(goal_dets), tuple(others), None, timings_ms=timings)

    def _masks(self, rgb: np.ndarray, depth: np.ndarray, boxes: list, timings: dict[str, float]):
        t = time.perf_counter()
        if self.depth_box is not None:
            masks = self.depth_box.masks(depth, boxes)
            timings["depth_box_ms"] = (time.perf_counter() - t) * 1e3
            return masks
        self.sam.set_image(rgb)
        timings["sam_encoder_ms"] = (time.perf_counter() - t) * 1e3
        t = time.perf_counter()
        masks = [self.sam.segment(box)[0] for box in boxes]
        timings["sam_decoder_ms"] = (time.perf_counter() - t) * 1e3
        return masks

    def _detect(
        self, rgb: np.ndarray, goal: Goal, prep: _Prepared, timings: dict[str, float], depth: np.ndarray
    ):
        t = time.perf_counter()
        dets = self.yolo.detect(rgb)
        timings["yolo_ms"] = (time.perf_counter() - t) * 1e3
        order = sorted(
            range(len(dets.labels)),
            key=lambda i: (dets.labels[i] != prep.detector_label, -float(dets.boxes.scores[i])),
        )[: self.pcfg.max_detections]
        if not order:
            return [], []
        masks = self._masks(rgb, depth, [dets.boxes.xyxy[i] for i in order], timings)
        kept = [
            (i, m) for i, m in zip(order, masks, strict=True) if int(m.sum()) >= self.pcfg.min_mask_area_px
        ]
        if not kept:
            return [], []
        t = time.perf_counter()
        crops = [crop(rgb, dets.boxes.xyxy[i], self.pcfg.crop_padding) for i, _ in kept]
        embs = self.clip.embed_images(crops)
        timings["clip_crops_ms"] = (time.perf_counter() - t) * 1e3
        goal_dets, others = [], []
        for (i, mask), emb in zip(kept, embs, strict=True):
            label = dets.labels[i]
            match = None
            if label == prep.detector_label and goal.modality != "object":
                bounds = self.pcfg.match_image_cos if prep.image_goal else self.pcfg.match_text_cos
                match = ramp(float(emb @ prep.embedding), bounds)
            det = GoalDetection(
                mask=mask,
                confidence=float(dets.boxes.scores[i]),
                label=label,
                embedding=emb,
                match_score=match,
                box=tuple(float(v) for v in dets.boxes.xyxy[i]),
            )
            if label != prep.detector_label:
                others.append(det)
            elif match is None or match >= self.pcfg.match_threshold:
                goal_dets.append(det)
        goal_dets.sort(key=lambda d: -(d.match_score if d.match_score is not None else d.confidence))
        return goal_dets, others
