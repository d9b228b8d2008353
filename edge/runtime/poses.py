"""Time association of frames and poses: the pose at a frame's stamp, from a short pose history."""

from __future__ import annotations

import bisect
import dataclasses
import math

from edge.decision.actions import wrap_angle
from edge.geometry.transforms import Pose2D
from edge.perception.interface import PerceptionOutput
from edge.runtime.interfaces import PoseSample
from edge.runtime.stats import StageStats


class PoseBuffer:
    """Poses sorted by stamp over the last ``keep_s`` seconds.

    ``at(t)``: the sample itself when one has exactly that stamp; else linear interpolation
    (yaw along the shorter arc) between the samples either side of ``t`` when they are at most
    ``2 * tolerance_s`` apart; else the nearest sample within ``tolerance_s``; else None (the
    frame is not used: a pose guessed from further away would put the depth in the wrong place).
    """

    def __init__(self, keep_s: float, tolerance_s: float):
        self.keep_s = keep_s
        self.tolerance_s = tolerance_s
        self._stamps: list[float] = []
        self._samples: list[PoseSample] = []

    def __len__(self) -> int:
        return len(self._samples)

    @property
    def newest(self) -> PoseSample | None:
        return self._samples[-1] if self._samples else None

    def add(self, sample: PoseSample) -> bool:
        """False (and ignored) for a non-finite sample or a stamp already held."""
        p = sample.pose
        if not all(math.isfinite(v) for v in (p.x, p.y, p.yaw, sample.stamp)):
            return False
        k = bisect.bisect_left(self._stamps, sample.stamp)
        if k < len(self._stamps) and self._stamps[k] == sample.stamp:
            return False
        self._stamps.insert(k, sample.stamp)
        self._samples.insert(k, sample)
        cut = bisect.bisect_left(self._stamps, self._stamps[-1] - self.keep_s)
        if cut:
            del self._stamps[:cut], self._samples[:cut]
        return True

    def at(self, stamp: float) -> PoseSample | None:
        if not self._samples:
            return None
        k = bisect.bisect_left(self._stamps, stamp)
        if k < len(self._stamps) and self._stamps[k] == stamp:
            return self._samples[k]
        before = self._samples[k - 1] if k > 0 else None
        after = self._samples[k] if k < len(self._samples) else None
        if before is not None and after is not None and after.stamp - before.stamp <= 2 * self.tolerance_s:
            return PoseSample(interpolate(before, after, stamp), stamp)
        near = min(
            (s for s in (before, after) if s is not None), key=lambda s: abs(s.stamp - stamp), default=None
        )
        if near is not None and abs(near.stamp - stamp) <= self.tolerance_s:
            return near
        return None


def interpolate(a: PoseSample, b: PoseSample, stamp: float) -> Pose2D:
    w = (stamp - a.stamp) / (b.stamp - a.stamp)
    pa, pb = a.pose, b.pose
    return Pose2D(
        pa.x + w * (pb.x - pa.x),
        pa.y + w * (pb.y - pa.y),
        wrap_angle(pa.yaw + w * wrap_angle(pb.yaw - pa.yaw)),
    )


def posed(out: PerceptionOutput, poses: PoseBuffer, stats: StageStats) -> PerceptionOutput:
    """``out`` with an async detector's result (``detected_on``: an older frame) given the pose at
    that frame's own stamp. Without a pose there the result is dropped (counted as
    ``detection_no_pose``): it is never paired with a newer frame's pose. An output whose
    detections are its own frame's passes unchanged."""
    src = out.detected_on
    if src is None or src.pose is not None:
        return out
    sample = poses.at(src.stamp)
    if sample is None:
        stats.drop("detection_no_pose")
        return dataclasses.replace(out, goal_detections=None, object_detections=(), detected_on=None)
    return dataclasses.replace(out, detected_on=dataclasses.replace(src, pose=sample.pose))
