"""Sensor, odometry and actuation noise (``SensorNoise``), applied at the simulator's boundary.

The backend keeps the true world; the agents get noisy depth and a drifting odometry pose, and
their commands are executed with noisy amounts. Metrics are always measured on the true poses.
"""

from __future__ import annotations

import math

import numpy as np

from edge.decision.actions import Action
from edge.geometry.transforms import Pose2D
from sim_harness.perception_models import SensorNoise
from sim_harness.seeding import stable_rng


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class NoiseProcess:
    def __init__(self, noise: SensorNoise, seed: int, starts: list[Pose2D]):
        self.noise = noise
        self.rng = stable_rng(seed, "sensor-noise")
        self.estimates = list(starts)  # the map frame is the start frame: no error at the start

    def depth(self, depth: np.ndarray) -> np.ndarray:
        n = self.noise
        if n.depth_sigma_k <= 0 and n.depth_dropout <= 0:
            return depth
        d = depth.astype(np.float32, copy=True)
        valid = d > 0
        if n.depth_sigma_k > 0:
            sigma = n.depth_sigma_k * d * d
            d = np.where(valid, d + sigma * self.rng.standard_normal(d.shape, dtype=np.float32), d)
            d = np.maximum(d, 0.0)
        if n.depth_dropout > 0:
            d[valid & (self.rng.random(d.shape, dtype=np.float32) < n.depth_dropout)] = 0.0
        return d

    def command(self, action: Action, forward_m: float, turn_rad: float) -> tuple[float, float]:
        """The forward distance and turn angle the body actually executes for ``action``."""
        n = self.noise
        f = forward_m + (self.rng.normal(0.0, n.act_sigma_forward_m) if n.act_sigma_forward_m > 0 else 0.0)
        t = turn_rad
        if n.act_sigma_turn_deg > 0 and action in (Action.TURN_LEFT, Action.TURN_RIGHT):
            t += math.radians(self.rng.normal(0.0, n.act_sigma_turn_deg))
        return max(0.0, f), t

    def moved(self, agent: int, before: Pose2D, after: Pose2D) -> Pose2D:
        """Odometry: the true relative motion plus drift, integrated onto the agent's estimate."""
        n = self.noise
        c, s = math.cos(before.yaw), math.sin(before.yaw)
        dx, dy = after.x - before.x, after.y - before.y
        fx, fy = c * dx + s * dy, -s * dx + c * dy  # in the body frame before the motion
        dyaw = _wrap(after.yaw - before.yaw)
        dist = math.hypot(fx, fy)
        if n.odom_sigma_per_m > 0 and dist > 0:
            fx += self.rng.normal(0.0, n.odom_sigma_per_m * dist)
            fy += self.rng.normal(0.0, n.odom_sigma_per_m * dist)
        if n.odom_sigma_deg_per_turn > 0 and abs(dyaw) > 1e-9:
            dyaw += math.radians(self.rng.normal(0.0, n.odom_sigma_deg_per_turn))
        e = self.estimates[agent]
        ce, se = math.cos(e.yaw), math.sin(e.yaw)
        est = Pose2D(e.x + ce * fx - se * fy, e.y + se * fx + ce * fy, e.yaw + dyaw)
        self.estimates[agent] = est
        return est
