"""Frontiers on the (fused) occupancy map: explored free cells next to unknown ones.

Cells are grouped by 8-connectivity; groups smaller than the minimum are noise and dropped. A
long group is cut along its principal axis into pieces about one frontier spacing long, so every
frontier gets one anchor. Anchors are reachable cells (finite geodesic distance from the agent)
nearest each piece's centroid, at least the spacing apart (bigger groups keep theirs first).

Each frontier carries the value map's statistics as the *mean* of mu and var over a disk around
the anchor: the max of var is the prior 0.5 next to any unknown cell, so it cannot tell frontiers
apart, while the mean says how much of the neighbourhood has already been seen and valued.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

_K3 = np.ones((3, 3), np.uint8)


@dataclass(frozen=True)
class Frontier:
    anchor: tuple[int, int]  # (row, col)
    size: int  # frontier cells in its piece
    mu: float
    var: float
    distance_cells: float  # geodesic distance from the agent to the anchor


def frontier_mask(free: np.ndarray, unknown: np.ndarray) -> np.ndarray:
    return free & cv2.dilate(unknown.astype(np.uint8), _K3).astype(bool)


def _disk(radius: int) -> np.ndarray:
    r = np.arange(-radius, radius + 1)
    return ((r[:, None] ** 2 + r[None, :] ** 2) <= radius**2).astype(np.float32)


def _pieces(rows: np.ndarray, cols: np.ndarray, spacing: float) -> list[np.ndarray]:
    """Split one group's cells into runs of about ``spacing`` cells along its principal axis."""
    pts = np.stack([rows, cols], axis=1).astype(np.float64)
    if len(pts) < 2 or spacing <= 0:
        return [np.arange(len(pts))]
    centred = pts - pts.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    axis = vt[0] if vt[0][np.argmax(np.abs(vt[0]))] > 0 else -vt[0]  # sign fixed: deterministic
    t = centred @ axis
    n = max(1, int((t.max() - t.min() + 1) // spacing))  # pieces at least one spacing long
    if n == 1:
        return [np.arange(len(pts))]
    edges = np.linspace(t.min(), t.max() + 1e-9, n + 1)
    which = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, n - 1)
    return [np.flatnonzero(which == k) for k in range(n) if np.any(which == k)]


def extract_frontiers(
    free: np.ndarray,
    unknown: np.ndarray,
    reach: np.ndarray,
    mu: np.ndarray,
    var: np.ndarray,
    min_cells: int,
    spacing_cells: float,
    stat_radius_cells: int,
) -> list[Frontier]:
    """Frontiers in a deterministic order (by anchor row, then column).

    ``reach``: geodesic distance in cells from the agent (inf where unreachable).
    """
    fmask = frontier_mask(free, unknown)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(fmask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return []
    order = sorted(range(1, n), key=lambda i: (-stats[i, cv2.CC_STAT_AREA], i))
    anchors: list[tuple[int, int, int]] = []
    # Only frontier cells are grouped: sorting them (not the whole crop) by label keeps each
    # group's cells in raster order at a cost that follows the frontier, not the map.
    cells = np.flatnonzero(fmask.ravel())
    cell_labels = labels.ravel()[cells]
    by_label = cells[np.argsort(cell_labels, kind="stable")]
    bounds = np.searchsorted(np.sort(cell_labels, kind="stable"), np.arange(n + 1))
    for i in order:
        area = stats[i, cv2.CC_STAT_AREA]
        if area < min_cells:
            continue
        flat = by_label[bounds[i] : bounds[i + 1]]
        rows, cols = np.divmod(flat, labels.shape[1])
        for piece in _pieces(rows, cols, spacing_cells):
            pr, pc = rows[piece], cols[piece]
            ok = np.isfinite(reach[pr, pc])
            if not ok.any():
                continue
            cr, cc = pr.mean(), pc.mean()
            d2 = np.where(ok, (pr - cr) ** 2 + (pc - cc) ** 2, np.inf)
            k = int(np.argmin(d2))
            a = (int(pr[k]), int(pc[k]))
            if all((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 >= spacing_cells**2 for b in anchors):
                anchors.append((a[0], a[1], len(piece)))
    anchors.sort()
    return [_with_stats(r, c, size, reach, mu, var, stat_radius_cells) for r, c, size in anchors]


def _with_stats(r, c, size, reach, mu, var, radius) -> Frontier:
    h, w = mu.shape
    r0, r1, c0, c1 = max(0, r - radius), min(h, r + radius + 1), max(0, c - radius), min(w, c + radius + 1)
    disk = _disk(radius)[r0 - (r - radius) : r1 - (r - radius), c0 - (c - radius) : c1 - (c - radius)]
    wsum = float(disk.sum())
    m = float((mu[r0:r1, c0:c1] * disk).sum() / wsum)
    v = float((var[r0:r1, c0:c1] * disk).sum() / wsum)
    return Frontier((r, c), size, m, v, float(reach[r, c]))
