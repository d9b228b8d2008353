"""``perception.mask: depth_box``: a detection's mask cut from its box by depth, without SAM.

On a CPU the MobileSAM encoder alone takes over a second per frame (issue 24), more than the 2 Hz
tick. The box and the aligned depth image already say most of what the map needs: the pixels of
the box that lie at the object's depth.

The rule, per box (``depth_box_mask``):

1. The box is clipped to the image (a box past an edge keeps its part inside; nothing inside: an
   empty mask).
2. Valid depths: finite and inside the camera's band (``camera.min_depth_m`` .. ``max_depth_m``;
   0 is "no return"). None in the box: an empty mask (the projector would drop it anyway).
3. A histogram of the valid depths, bins of ``BIN_M`` = 0.10 m (several times a D455's depth
   noise at 2-4 m, well under an object's depth extent), smoothed by summing each bin with its two
   neighbours, so one surface split across a bin edge counts as one mode.
4. The mode: the *nearest* bin whose smoothed count holds at least ``MIN_FRACTION`` = 0.15 of the
   valid depths, then climbed to the local peak of the smoothed counts. A detector's box is drawn
   around the object, and what the box shows besides the object lies mostly behind it (a wall, the
   room seen past a chair's legs), so the object is the nearest mode that is not a sliver. The
   share keeps a thin thing in front (a table edge, a chair leg across the box, flying pixels at
   depth edges) from taking the mask. No bin that substantial (depths spread thinly): the fullest
   smoothed bin.
5. The mode's depth is the median of the valid depths in its three bins; the mask is the valid
   pixels within ``TOLERANCE_M`` = 0.30 m of it: the visible depth extent of a chair or a couch
   seen from the front, and less than the usual gap to what is behind.
6. One morphological opening with a ``KERNEL_PX`` = 3 px square kernel: isolated pixels that
   happen to fall in the depth window (noise, speckle) go; a solid object keeps its shape.

The four constants are not config keys (yet): tune them here against recorded frames.

What it gives up against SAM (the go1_cpu profile's price; the lead's docs carry it):
- boundaries: the mask follows the box and the depth window, not the object's outline; the floor
  at the object's foot and anything else at the object's depth inside the box are kept, and the
  object's pixels without a depth return are missing (the projector only uses pixels with depth);
- an occluder in front of the object that fills enough of the box becomes the mask (SAM would
  take the prompted object); an object with little depth return (black, shiny, glass) gets a
  small or empty mask and no evidence;
- the CLIP crop and the match score still come from the box, as with SAM.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

BIN_M = 0.10  # histogram bin width, m
MIN_FRACTION = 0.15  # share of the box's valid depths a mode's three bins need to count
TOLERANCE_M = 0.30  # half-width of the depth window around the mode, m
KERNEL_PX = 3  # side of the opening's square kernel (1: no opening)


def clip_box(box_xyxy, height: int, width: int) -> tuple[int, int, int, int] | None:
    """The integer pixel rectangle (x0, y0, x1, y1), end exclusive, of a float box inside the
    image: every pixel the box covers at least partly; None when nothing of it is inside."""
    x1, y1, x2, y2 = (float(v) for v in box_xyxy)
    if not all(math.isfinite(v) for v in (x1, y1, x2, y2)):
        return None
    c0, r0 = max(0, math.floor(x1)), max(0, math.floor(y1))
    c1, r1 = min(width, math.ceil(x2)), min(height, math.ceil(y2))
    if c1 <= c0 or r1 <= r0:
        return None
    return c0, r0, c1, r1


def nearest_mode(values: np.ndarray, bin_m: float, min_fraction: float) -> float:
    """The depth of the nearest substantial mode of ``values`` (1-D, finite, non-empty): see the
    module docstring, steps 3 to 5."""
    lo = math.floor(float(values.min()) / bin_m) * bin_m
    idx = np.minimum(((values - lo) / bin_m).astype(np.int64), int((float(values.max()) - lo) / bin_m))
    counts = np.bincount(idx)
    smooth = counts.copy()
    smooth[1:] += counts[:-1]
    smooth[:-1] += counts[1:]
    substantial = np.flatnonzero(smooth >= min_fraction * values.size)
    if substantial.size:
        k = int(substantial[0])
        while k + 1 < smooth.size and smooth[k + 1] > smooth[k]:
            k += 1
    else:  # depths spread thinly over many bins
        k = int(np.argmax(smooth))
    near = values[np.abs(idx - k) <= 1]
    return float(np.median(near))


def depth_box_mask(
    depth: np.ndarray,
    box_xyxy,
    *,
    min_depth_m: float,
    max_depth_m: float,
    bin_m: float = BIN_M,
    tolerance_m: float = TOLERANCE_M,
    min_fraction: float = MIN_FRACTION,
    kernel_px: int = KERNEL_PX,
) -> np.ndarray:
    """(H, W) bool: the pixels of ``box_xyxy`` (x1, y1, x2, y2, frame pixels) at the box's nearest
    substantial depth mode, opened once; all False when the box has no valid depth."""
    h, w = depth.shape
    mask = np.zeros((h, w), dtype=bool)
    rect = clip_box(box_xyxy, h, w)
    if rect is None:
        return mask
    c0, r0, c1, r1 = rect
    d = depth[r0:r1, c0:c1]
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(d) & (d >= min_depth_m) & (d <= max_depth_m)
    if not valid.any():
        return mask
    center = nearest_mode(d[valid], bin_m, min_fraction)
    with np.errstate(invalid="ignore"):
        keep = valid & (np.abs(d - np.float32(center)) <= tolerance_m)
    if kernel_px > 1:
        kernel = np.ones((kernel_px, kernel_px), np.uint8)
        keep = cv2.morphologyEx(keep.astype(np.uint8), cv2.MORPH_OPEN, kernel).astype(bool)
    mask[r0:r1, c0:c1] = keep
    return mask


class DepthBoxMasks:
    """The ``depth_box`` mask source for ``OnnxPerception``: what MobileSAM does there, from depth."""

    def __init__(self, camera):
        self.band = {"min_depth_m": camera.min_depth_m, "max_depth_m": camera.max_depth_m}

    def masks(self, depth: np.ndarray, boxes_xyxy) -> list[np.ndarray]:
        return [depth_box_mask(depth, box, **self.band) for box in boxes_xyxy]
