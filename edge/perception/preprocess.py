"""Image preprocessing for the three models, as the models were trained (pure numpy/OpenCV).

- YOLO-World (Ultralytics): letterbox to a square side, pad 114, RGB, /255, CHW.
- MobileSAM (SAM): longest side 1024 (bilinear), SAM mean/std, zero-pad bottom/right to 1024.
- CLIP: shortest side 224 (torchvision's truncation; bicubic, or area when shrinking), centre crop
  224, /255, CLIP mean/std, CHW.

Constants come from the manifest's ``preprocess`` block where it has them (a user's export that
normalises inside the graph sets mean 0 and std 1), else from these defaults.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

SAM_MEAN = (123.675, 116.28, 103.53)
SAM_STD = (58.395, 57.12, 57.375)
CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)


@dataclass(frozen=True)
class Letterbox:
    """How a frame was fitted into the square input: ``x_in = x_frame * gain + left``."""

    gain: float
    left: int
    top: int
    size: int

    def to_frame(self, boxes_xyxy: np.ndarray, width: int, height: int) -> np.ndarray:
        out = boxes_xyxy.astype(np.float64).copy()
        out[:, [0, 2]] = (out[:, [0, 2]] - self.left) / self.gain
        out[:, [1, 3]] = (out[:, [1, 3]] - self.top) / self.gain
        out[:, [0, 2]] = out[:, [0, 2]].clip(0, width)
        out[:, [1, 3]] = out[:, [1, 3]].clip(0, height)
        return out


def letterbox(rgb: np.ndarray, size: int, pad_value: int = 114, scale: float = 1 / 255.0):
    """(1, 3, size, size) float32 and the ``Letterbox`` that maps boxes back (Ultralytics' rule:
    one gain for both axes, the padding split evenly with its -0.1/+0.1 rounding)."""
    h, w = rgb.shape[:2]
    gain = min(size / h, size / w)
    new_w, new_h = round(w * gain), round(h * gain)
    dw, dh = (size - new_w) / 2, (size - new_h) / 2
    img = rgb if (new_w, new_h) == (w, h) else cv2.resize(rgb, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
    top, bottom = round(dh - 0.1), round(dh + 0.1)
    left, right = round(dw - 0.1), round(dw + 0.1)
    img = cv2.copyMakeBorder(img, top, bottom, left, right, cv2.BORDER_CONSTANT, value=(pad_value,) * 3)
    blob = (img.astype(np.float32) * np.float32(scale)).transpose(2, 0, 1)[None]
    return np.ascontiguousarray(blob), Letterbox(gain, left, top, size)


def sam_resize_shape(height: int, width: int, side: int = 1024) -> tuple[int, int]:
    """SAM's ResizeLongestSide target (h, w)."""
    scale = side / max(height, width)
    return int(height * scale + 0.5), int(width * scale + 0.5)


def sam_image(
    rgb: np.ndarray, side: int = 1024, mean=SAM_MEAN, std=SAM_STD
) -> tuple[np.ndarray, tuple[int, int]]:
    """(1, 3, side, side) float32 and the resized (h, w) before padding."""
    h, w = rgb.shape[:2]
    nh, nw = sam_resize_shape(h, w, side)
    img = cv2.resize(rgb, (nw, nh), interpolation=cv2.INTER_LINEAR).astype(np.float32)
    img = (img - np.asarray(mean, np.float32)) / np.asarray(std, np.float32)
    out = np.zeros((side, side, 3), dtype=np.float32)
    out[:nh, :nw] = img
    return np.ascontiguousarray(out.transpose(2, 0, 1)[None]), (nh, nw)


def sam_box_prompt(box_xyxy, height: int, width: int, side: int = 1024) -> tuple[np.ndarray, np.ndarray]:
    """A box as SAM's two corner points (labels 2 = top-left, 3 = bottom-right) in the resized frame."""
    nh, nw = sam_resize_shape(height, width, side)
    x1, y1, x2, y2 = (float(v) for v in box_xyxy)
    coords = np.array(
        [[[x1 * nw / width, y1 * nh / height], [x2 * nw / width, y2 * nh / height]]], np.float32
    )
    return coords, np.array([[2, 3]], dtype=np.float32)


def clip_resize_shape(height: int, width: int, side: int = 224) -> tuple[int, int]:
    """torchvision's ``Resize(side)`` target (h, w): the short side becomes ``side``, the long one
    ``int(side * long / short)`` (truncated, not rounded: 424x240 gives 395x224)."""
    if height <= width:
        return side, int(side * width / height)
    return int(side * height / width), side


# Shrinking by more than this, cv2's INTER_AREA is closer to PIL's antialiased bicubic than
# INTER_CUBIC is (mean |difference| per channel on the darknet photos, 0..255: 1.05 against 1.25
# at 1.2x, 0.96 against 2.3 at 1.5x, 1.2 against 4.6 at 3x; INTER_CUBIC is closer below 1.15x
# and when enlarging).
CLIP_AREA_ABOVE = 1.15


def clip_image(rgb: np.ndarray, side: int = 224, mean=CLIP_MEAN, std=CLIP_STD) -> np.ndarray:
    """(3, side, side) float32 (the caller stacks the batch): CLIP's ``Resize(side)`` (short side to
    ``side``, see ``clip_resize_shape``), ``CenterCrop(side)`` (offsets ``round((n - side) / 2)``),
    /255, CLIP mean/std.

    CLIP was trained on PIL's bicubic, which widens its kernel when it shrinks (antialiasing);
    cv2's INTER_CUBIC does not, and aliases fine detail. So a frame shrunk by more than
    ``CLIP_AREA_ABOVE`` is resized with INTER_AREA (a box filter over the source pixels), which is
    closer to PIL there; smaller changes and enlargements use INTER_CUBIC. Neither is PIL's
    result exactly (PIL's cubic uses a = -0.5, cv2's a = -0.75)."""
    h, w = rgb.shape[:2]
    nh, nw = clip_resize_shape(h, w, side)
    if (nh, nw) != (h, w):
        shrink = min(h, w) / side
        interp = cv2.INTER_AREA if shrink > CLIP_AREA_ABOVE else cv2.INTER_CUBIC
        rgb = cv2.resize(rgb, (nw, nh), interpolation=interp)
    top, left = round((nh - side) / 2), round((nw - side) / 2)
    img = rgb[top : top + side, left : left + side].astype(np.float32) / 255.0
    img = (img - np.asarray(mean, np.float32)) / np.asarray(std, np.float32)
    return np.ascontiguousarray(img.transpose(2, 0, 1))


def crop(rgb: np.ndarray, box_xyxy, padding: float) -> np.ndarray:
    """The box grown by ``padding`` of its size per side, clipped to the image (never empty)."""
    h, w = rgb.shape[:2]
    x1, y1, x2, y2 = (float(v) for v in box_xyxy)
    px, py = (x2 - x1) * padding, (y2 - y1) * padding
    c0, r0 = int(max(0, np.floor(x1 - px))), int(max(0, np.floor(y1 - py)))
    c1, r1 = int(min(w, np.ceil(x2 + px))), int(min(h, np.ceil(y2 + py)))
    c1, r1 = max(c1, min(w, c0 + 1)), max(r1, min(h, r0 + 1))
    return rgb[r0:r1, c0:c1]
