"""The simulated whole-view CLIP relevance (``relevance.mode: clip_like``).

A real robot's relevance is one cosine between the whole view and the goal's text or photo: it
rises with how much of the view shows things that go with the goal, it does not know which room
it is in, and its mistakes are not independent per frame: the same chair looks "toilet-ish" every
time, the same corner of a hallway scores high for every look. So the errors here are fixed per
object instance and per place, with only a small per-frame part, and the score reads nothing but
the instance image, the depth and the pose that took them (for where the view's centroid lies).
"""

from __future__ import annotations

import math

import numpy as np

from edge.decision.goals import Goal
from edge.geometry.intrinsics import Intrinsics
from edge.geometry.transforms import CameraMount, Pose2D, base_to_world, camera_to_base
from sim_harness import affinity
from sim_harness.perception_models import RelevanceModel
from sim_harness.seeding import stable_rng


def sampled_pixels(
    depth: np.ndarray, hit: np.ndarray, stride: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Every ``stride``-th pixel with valid depth: (rows, cols, depth z), or None when none has
    any. What both relevance models (this one and the room-label ablation) score."""
    rows, cols = np.nonzero(hit[::stride, ::stride])
    if rows.size == 0:
        return None
    rows, cols = rows * stride, cols * stride
    return rows, cols, depth[rows, cols].astype(np.float64)


def optical_xy(
    rows: np.ndarray, cols: np.ndarray, z: np.ndarray, intr: Intrinsics
) -> tuple[np.ndarray, np.ndarray]:
    """Optical-frame x and y of pixels at depth z (the third coordinate is z itself)."""
    return (cols - intr.cx) / intr.fx * z, (rows - intr.cy) / intr.fy * z


class ViewRelevance:
    """One episode's CLIP-like relevance; its persistent biases live as long as the episode."""

    def __init__(
        self,
        model: RelevanceModel,
        seed: int,
        categories: dict[int, str],
        intr: Intrinsics,
        mount: CameraMount,
    ):
        self.model = model
        self.seed = seed
        self.categories = categories
        self.intr, self.mount = intr, mount
        self._frame_rng = stable_rng(seed, "clip_frame")
        self._inst: dict[tuple[int, str], float] = {}
        self._place: dict[tuple[int, int, str], float] = {}

    def instance_bias(self, oid: int, goal_label: str) -> float:
        key = (oid, goal_label)
        if key not in self._inst:
            rng = stable_rng(self.seed, "clip_instance", oid, goal_label)
            self._inst[key] = float(rng.normal(0.0, self.model.instance_sigma))
        return self._inst[key]

    def place_bias(self, x: float, y: float, goal_label: str) -> float:
        c = self.model.place_cell_m
        key = (math.floor(x / c), math.floor(y / c), goal_label)
        if key not in self._place:
            rng = stable_rng(self.seed, "clip_place", key[0], key[1], goal_label)
            self._place[key] = float(rng.normal(0.0, self.model.place_sigma))
        return self._place[key]

    def salience(self, share: float, distance_m: float) -> float:
        m = self.model
        return min(1.0, share / m.share_full) / (1.0 + (distance_m / m.dist_half_m) ** 2)

    def score(
        self, depth: np.ndarray, instance: np.ndarray, hit: np.ndarray, pose: Pose2D, goal: Goal
    ) -> float | None:
        m = self.model
        sampled = sampled_pixels(depth, hit, m.pixel_stride)
        if sampled is None:
            return None
        rows, cols, z = sampled
        ids = instance[rows, cols]
        miss = 1.0  # prod(1 - affinity * salience)
        present, counts = np.unique(ids, return_counts=True)
        for oid, count in zip(present.tolist(), counts.tolist(), strict=True):
            category = self.categories.get(oid)
            if oid == 0 or category is None:
                continue  # walls, floor, ceiling: they only dilute the shares
            a = affinity.affinity(goal.label, category) + self.instance_bias(oid, goal.label)
            a = min(1.0, max(0.0, a))
            if a > 0:
                miss *= 1.0 - a * self.salience(count / rows.size, float(np.median(z[ids == oid])))
        xo, yo = optical_xy(rows, cols, z, self.intr)  # the place the view looks at: its mean point
        opt = np.array([[xo.mean(), yo.mean(), z.mean()]])
        centre = base_to_world(camera_to_base(opt, self.mount), pose)[0]
        value = (
            m.low
            + (m.high - m.low) * (1.0 - miss)
            + self.place_bias(float(centre[0]), float(centre[1]), goal.label)
            + float(self._frame_rng.normal(0.0, m.frame_sigma))
        )
        return float(min(1.0, max(0.0, value)))  # a Python float: numpy scalars would promote the map
