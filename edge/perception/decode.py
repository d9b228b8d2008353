"""YOLOv8-format decoding: (1, 4 + nc, anchors) -> boxes, scores, classes after class-wise NMS.

Rows are (cx, cy, w, h) in input pixels followed by one (already sigmoid-ed) score per class.
Each anchor keeps its best class among the active ones (YOLO-World's unused vocabulary slots are
masked out here); anchors under the confidence threshold are dropped; NMS then runs per class.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Boxes:
    xyxy: np.ndarray  # (K, 4) float
    scores: np.ndarray  # (K,)
    classes: np.ndarray  # (K,) int

    def __len__(self) -> int:
        return int(self.scores.shape[0])


def iou_one_to_many(box: np.ndarray, others: np.ndarray) -> np.ndarray:
    x1 = np.maximum(box[0], others[:, 0])
    y1 = np.maximum(box[1], others[:, 1])
    x2 = np.minimum(box[2], others[:, 2])
    y2 = np.minimum(box[3], others[:, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    area = (box[2] - box[0]) * (box[3] - box[1])
    areas = (others[:, 2] - others[:, 0]) * (others[:, 3] - others[:, 1])
    return inter / np.maximum(area + areas - inter, 1e-9)


def nms(xyxy: np.ndarray, scores: np.ndarray, iou: float) -> np.ndarray:
    """Greedy NMS: indices kept, highest score first; a box is suppressed when its IoU with a kept
    box exceeds ``iou``."""
    order = np.argsort(-scores, kind="stable")
    keep = []
    while order.size:
        i = int(order[0])
        keep.append(i)
        if order.size == 1:
            break
        rest = order[1:]
        order = rest[iou_one_to_many(xyxy[i], xyxy[rest]) <= iou]
    return np.asarray(keep, dtype=np.int64)


def decode(
    output: np.ndarray,
    active: list[int] | np.ndarray,
    confidence: float,
    iou: float,
    max_det: int = 300,
) -> Boxes:
    """``output``: (1, 4 + nc, A) or (4 + nc, A). Only the classes in ``active`` (indices into
    the score rows) count; the returned ``classes`` are positions in ``active``."""
    pred = np.asarray(output, dtype=np.float32)
    if pred.ndim == 3:
        pred = pred[0]
    active = np.asarray(active, dtype=np.int64)
    if pred.ndim != 2 or (active.size and pred.shape[0] < 5 + int(active.max())):
        raise ValueError(
            f"detector output of shape {np.shape(output)} has no score row for class {active.max()}"
        )
    if active.size == 0:
        return Boxes(np.zeros((0, 4)), np.zeros(0, np.float32), np.zeros(0, np.int64))
    scores_all = pred[4 + active]
    cls = scores_all.argmax(axis=0)
    best = scores_all[cls, np.arange(pred.shape[1])]
    sel = np.flatnonzero(best >= confidence)
    if sel.size == 0:
        empty = np.zeros((0, 4), dtype=np.float64)
        return Boxes(empty, np.zeros(0, np.float32), np.zeros(0, np.int64))
    cx, cy, w, h = pred[0, sel], pred[1, sel], pred[2, sel], pred[3, sel]
    xyxy = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1).astype(np.float64)
    scores, classes = best[sel], cls[sel].astype(np.int64)
    kept = []
    for c in np.unique(classes):
        idx = np.flatnonzero(classes == c)
        kept.extend(idx[nms(xyxy[idx], scores[idx], iou)])
    kept = np.asarray(kept, dtype=np.int64)
    kept = kept[np.argsort(-scores[kept], kind="stable")][:max_det]
    return Boxes(xyxy[kept], scores[kept], classes[kept])
