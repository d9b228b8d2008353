"""Simulated perception: a detector, a matcher and a semantic relevance signal built from what a
camera could see, implementing ``edge.perception.interface.Perception``.

Ground truth ends at the image. The instance image only says which object a pixel shows; an
object exists for the detector only through its pixels with valid depth within the camera's range,
only on detector steps, and always through the same miss / confusion / false-positive process
(``DetectorModel``), whose outputs feed goal masks, object-memory labels and the relevance
signal alike. Image and description goals go through a matcher that can prefer a look-alike
(``MatcherModel``). Relevance is a whole-view CLIP-like score of what is in view
(``view_relevance``), with errors fixed per instance and place; it reads no room label (the old
room-label model survives only as the ``room_oracle`` ablation). The true pose (``SimFrame.pose``)
is used only to decide what the image shows: where the view's pixels lie, and how much of an
object's silhouette is hidden.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from edge.config.schema import EdgeConfig
from edge.decision.goals import Goal
from edge.geometry.transforms import CameraMount, Pose2D, base_to_world, camera_to_base, depth_masks
from edge.mapping.frame import intrinsics_from_config
from edge.mapping.goal_projector import GoalDetection
from edge.perception.interface import PerceptionInput, PerceptionOutput
from sim_harness import semantics
from sim_harness.episodes import Subtask
from sim_harness.perception_models import Preset, SimPerceptionConfig
from sim_harness.scene import Prism, Scene
from sim_harness.seeding import stable_rng, stable_seed
from sim_harness.view_relevance import ViewRelevance, optical_xy, sampled_pixels


@dataclass(frozen=True)
class SimFrame(PerceptionInput):
    """A rendered frame plus the true pose it was taken from (simulation only)."""

    pose: Pose2D | None = None


@dataclass(frozen=True)
class RawDetection:
    object_id: int  # 0: a spurious detection on background
    label: str
    mask: np.ndarray
    confidence: float


def _sigmoid(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-max(-60.0, min(60.0, x))))


class _SceneGeometry:
    """Per-scene lookups: a room raster, object categories, silhouette points of every prism."""

    RES = 0.1

    def __init__(self, scene: Scene):
        self.scene = scene
        x0, y0, x1, y1 = scene.bounds
        self.x0, self.y0 = x0, y0
        w, h = math.ceil((x1 - x0) / self.RES) + 2, math.ceil((y1 - y0) / self.RES) + 2
        raster = np.zeros((h, w), np.int32)
        for k, room in enumerate(scene.rooms):
            poly = np.round((room.polygon - [x0, y0]) / self.RES).astype(np.int32)
            cv2.fillPoly(raster, [poly], k + 1)
        self.rooms = raster  # 0: outside every room, k + 1: scene.rooms[k]
        self.room_types = [semantics.norm(r.name) for r in scene.rooms]
        self.category = {o.id: semantics.norm(o.category) for o in scene.objects}
        self.points = {o.id: _edge_points(o.prism) for o in scene.objects}

    def room_of(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        c = np.floor((x - self.x0) / self.RES + 0.5).astype(np.int64)
        r = np.floor((y - self.y0) / self.RES + 0.5).astype(np.int64)
        h, w = self.rooms.shape
        ok = (r >= 0) & (r < h) & (c >= 0) & (c < w)
        out = np.zeros(x.shape, np.int64)
        out[ok] = self.rooms[r[ok], c[ok]]
        return out


def _edge_points(p: Prism, per_edge: int = 9) -> np.ndarray:
    """Points along the 12 edges of a prism (map frame): their image hull is its silhouette, also
    when some of them lie behind the camera."""
    c, s = math.cos(p.yaw), math.sin(p.yaw)
    corners = []
    for z in (p.z0, p.z1):
        for a, b in ((-p.hx, -p.hy), (p.hx, -p.hy), (p.hx, p.hy), (-p.hx, p.hy)):
            corners.append((p.cx + c * a - s * b, p.cy + s * a + c * b, z))
    k = np.array(corners)
    edges = [(i, (i + 1) % 4) for i in range(4)] + [(4 + i, 4 + (i + 1) % 4) for i in range(4)]
    edges += [(i, i + 4) for i in range(4)]
    t = np.linspace(0.0, 1.0, per_edge)[:, None]
    return np.concatenate([k[a] + t * (k[b] - k[a]) for a, b in edges])


class SimulatedPerception:
    """One episode's simulated perception (the seed fixes every random draw of the episode)."""

    name = "simulated"

    def __init__(self, preset: Preset, cfg: EdgeConfig, seed: int, objects: bool = True):
        if not isinstance(preset.perception, SimPerceptionConfig):
            raise TypeError(f"preset {preset.name!r} is not a simulated perception model")
        self.preset = preset
        self.model: SimPerceptionConfig = preset.perception
        self.seed = seed
        self.want_objects = objects
        self.intr = intrinsics_from_config(cfg)
        self.mount = CameraMount.from_config(cfg.camera)
        self._rot = self.mount.rotation()
        w, h = self.intr.width - 0.5, self.intr.height - 0.5
        self._image_rect = np.array([[-0.5, -0.5], [w, -0.5], [w, h], [-0.5, h]], np.float32)
        self.min_depth, self.max_depth = cfg.camera.min_depth_m, cfg.camera.max_depth_m
        self.rng = stable_rng(seed, "frames")
        self.vocabulary = semantics.vocabulary()
        self._geo: _SceneGeometry | None = None
        self._subtask: Subtask | None = None
        self._recall: dict[int, float] = {}
        self._confused: dict[tuple[int, str], bool] = {}
        self._offset: dict[int, float] = {}
        self._labels: frozenset[str] = frozenset()
        self._kernels: dict[int, np.ndarray] = {}
        self._view: ViewRelevance | None = None

    # --- the Perception interface ------------------------------------------------------------

    def describe(self) -> dict:
        return self.preset.describe()

    def begin_subtask(self, subtask: Subtask, scene: Scene) -> None:
        if self._geo is None or self._geo.scene is not scene:
            self._geo = _SceneGeometry(scene)
            geo = self._geo
            self._view = ViewRelevance(self.model.relevance, self.seed, geo.category, self.intr, self.mount)
        self._subtask = subtask
        self._offset = {}
        self._labels = frozenset()

    def prepare_goal(self, goal: Goal) -> Goal:
        return goal

    def perceive(self, frame: PerceptionInput, goal: Goal, detect: bool) -> PerceptionOutput:
        pose = getattr(frame, "pose", None)
        if self._geo is None or frame.instance is None or pose is None:
            raise RuntimeError("SimulatedPerception needs begin_subtask() and SimFrame inputs with a pose")
        hit, _ = depth_masks(frame.depth, self.min_depth, self.max_depth)
        goal_dets, objects = None, ()
        if detect:
            raws = self.detect(frame.instance, hit, pose, goal)
            self._labels = frozenset(r.label for r in raws)
            goal_dets = self.goal_detections(raws, goal)
            if self.want_objects:
                objects = tuple(GoalDetection(r.mask, r.confidence, r.label) for r in raws)
        return PerceptionOutput(goal_dets, objects, self.relevance(frame, hit, pose, goal))

    # --- the detector ------------------------------------------------------------------------

    def detect(self, instance: np.ndarray, hit: np.ndarray, pose: Pose2D, goal: Goal) -> list[RawDetection]:
        """One detector step: every object with enough in-range pixels may be proposed under its
        own label or a confused one; plus spurious detections on background."""
        d = self.model.detector
        geo = self._geo
        in_range = np.where(hit, instance, 0)
        counts = np.bincount(in_range.ravel())
        out: list[RawDetection] = []
        for oid in np.flatnonzero(counts >= d.min_area_px):
            oid = int(oid)
            if oid == 0 or oid not in geo.category:
                continue
            p = self._proposal_probability(oid, int(counts[oid]), instance, pose)
            own = geo.category[oid]
            best: tuple[float, str] | None = None
            for label, scale, beta in self._labels_for(oid, own, goal.label):
                if self.rng.random() < p * scale:
                    conf = float(self.rng.beta(*beta))
                    if conf >= d.score_threshold and (best is None or conf > best[0]):
                        best = (conf, label)
            if best is None:
                continue
            mask = self._noisy_mask((instance == oid) & hit)
            if mask is not None:
                out.append(RawDetection(oid, best[1], mask, best[0]))
        out += self._spurious(instance, hit, goal.label)
        return out

    def _proposal_probability(self, oid: int, area: int, instance: np.ndarray, pose: Pose2D) -> float:
        d = self.model.detector
        size = _sigmoid(math.log(area / d.size_half_px) / d.size_slope)
        full = self._silhouette_px(oid, pose)
        shown = float(np.count_nonzero(instance == oid))
        visible = 1.0 if full <= 0 else min(1.0, shown / full)
        vis = _sigmoid((visible - d.visible_half) / d.visible_slope)
        return d.recall_max * size * vis * self._instance_recall(oid)

    def _instance_recall(self, oid: int) -> float:
        if oid not in self._recall:
            a, b = self.model.detector.instance_recall_beta
            self._recall[oid] = float(stable_rng(self.seed, "recall", oid).beta(a, b))
        return self._recall[oid]

    def _labels_for(self, oid: int, own: str, goal_label: str):
        """(label, relative proposal probability, confidence Beta) for the labels this object can
        come out as: its own, and each persistently confused one."""
        d = self.model.detector
        yield own, 1.0, d.tp_confidence_beta
        others = [(c, s) for c, s in semantics.similar_to(own)]
        if goal_label != own and all(c != goal_label for c, _ in others):
            others.append((goal_label, 0.0))
        for label, sim in others:
            key = (oid, label)
            if key not in self._confused:
                prob = min(1.0, d.confusion_scale * sim + d.confusion_base)
                self._confused[key] = stable_rng(self.seed, "confuse", oid, label).random() < prob
            if self._confused[key]:
                yield label, d.confused_recall, d.fp_confidence_beta

    def _silhouette_px(self, oid: int, pose: Pose2D) -> float:
        """Image area of the object's unoccluded silhouette within the frame: the denominator of
        its visible share, so that share measures occlusion, not truncation at the image edge."""
        pts = self._geo.points[oid]
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        dx, dy = pts[:, 0] - pose.x, pts[:, 1] - pose.y
        base = np.stack([c * dx + s * dy, -s * dx + c * dy, pts[:, 2]], axis=1)
        opt = (base - self.mount.translation()) @ self._rot  # inverse of camera_to_base
        front = opt[:, 2] > 0.05
        if front.sum() < 3:
            return 0.0
        o = opt[front]
        i = self.intr
        uv = np.stack([i.fx * o[:, 0] / o[:, 2] + i.cx, i.fy * o[:, 1] / o[:, 2] + i.cy], axis=1)
        hull = cv2.convexHull(np.clip(uv, -1e5, 1e5).astype(np.float32))
        area, _ = cv2.intersectConvexConvex(hull, self._image_rect)
        return float(area)

    def _noisy_mask(self, mask: np.ndarray) -> np.ndarray | None:
        n = self.model.detector.mask_noise_px
        if n > 0:
            k = int(self.rng.integers(-n, n + 1))
            if k != 0:
                if abs(k) not in self._kernels:
                    self._kernels[abs(k)] = cv2.getStructuringElement(
                        cv2.MORPH_ELLIPSE, (2 * abs(k) + 1, 2 * abs(k) + 1)
                    )
                op = cv2.dilate if k > 0 else cv2.erode
                mask = op(mask.astype(np.uint8), self._kernels[abs(k)]).astype(bool)
        return mask if mask.any() else None

    def _spurious(self, instance: np.ndarray, hit: np.ndarray, goal_label: str) -> list[RawDetection]:
        d = self.model.detector
        n = int(self.rng.poisson(d.background_rate)) if d.background_rate > 0 else 0
        if n == 0:
            return []
        idx = np.flatnonzero(hit)
        out = []
        h, w = hit.shape
        for _ in range(n):
            if idx.size == 0:
                break
            v, u = divmod(int(idx[int(self.rng.integers(idx.size))]), w)
            r = int(self.rng.integers(8, 41))
            label = (
                goal_label
                if self.rng.random() < d.background_goal_share
                else self.vocabulary[int(self.rng.integers(len(self.vocabulary)))]
            )
            conf = float(self.rng.beta(*d.fp_confidence_beta))
            v0, v1, u0, u1 = max(0, v - r), min(h, v + r + 1), max(0, u - r), min(w, u + r + 1)
            yy, xx = np.ogrid[v0:v1, u0:u1]
            blob = ((yy - v) ** 2 + (xx - u) ** 2 <= r * r) & hit[v0:v1, u0:u1]
            blob &= instance[v0:v1, u0:u1] == instance[v, u]
            if conf < d.score_threshold or int(blob.sum()) < d.min_area_px:
                continue
            mask = np.zeros_like(hit)
            mask[v0:v1, u0:u1] = blob
            out.append(RawDetection(0, label, mask, conf))
        return out

    # --- the matcher -------------------------------------------------------------------------

    def goal_detections(self, raws: list[RawDetection], goal: Goal) -> tuple[GoalDetection, ...]:
        cands = [r for r in raws if r.label == goal.label]
        if goal.modality == "object":
            return tuple(GoalDetection(r.mask, r.confidence, r.label) for r in cands)
        m = self.model.matcher
        target = None if self._subtask is None else self._subtask.object_id
        best: tuple[float, RawDetection] | None = None
        for r in cands:
            mean = m.true_mean if (r.object_id == target and r.object_id != 0) else m.true_mean - m.margin
            score = mean + self._match_offset(r.object_id) + float(self.rng.normal(0.0, m.frame_sigma))
            score = min(1.0, max(0.0, score))
            if best is None or score > best[0]:
                best = (score, r)
        if best is None or best[0] < m.threshold:
            return ()
        r = best[1]
        return (GoalDetection(r.mask, r.confidence, r.label, match_score=best[0]),)

    def _match_offset(self, oid: int) -> float:
        sigma = self.model.matcher.instance_sigma
        if oid == 0:  # background has no identity: a fresh look each time
            return float(self.rng.normal(0.0, sigma))
        if oid not in self._offset:
            index = -1 if self._subtask is None else self._subtask.index
            self._offset[oid] = float(stable_rng(self.seed, "match", index, oid).normal(0.0, sigma))
        return self._offset[oid]

    # --- relevance ---------------------------------------------------------------------------

    def relevance(self, frame: PerceptionInput, hit: np.ndarray, pose: Pose2D, goal: Goal) -> float | None:
        r = self.model.relevance
        if r.mode == "none":
            return None
        if r.mode == "oracle":  # ground truth: an ablation only
            ids = [] if self._subtask is None else [g.object_id for g in self._subtask.instances]
            seen = int(np.isin(frame.instance, ids).sum()) >= self.model.detector.min_area_px
            return r.high if seen else r.low
        if r.mode == "clip_like":
            return self._view.score(frame.depth, frame.instance, hit, pose, goal)
        return self._room_oracle(frame, hit, pose, goal)

    def _room_oracle(self, frame: PerceptionInput, hit: np.ndarray, pose: Pose2D, goal: Goal) -> float | None:
        """The ablation that reads the scene's room labels (the model before the CLIP-like one)."""
        r = self.model.relevance
        sampled = sampled_pixels(frame.depth, hit, r.pixel_stride)
        if sampled is None:
            return None
        opt = np.stack([*optical_xy(*sampled, self.intr), sampled[2]], 1)
        world = base_to_world(camera_to_base(opt, self.mount), pose)
        room = self._geo.room_of(world[:, 0], world[:, 1])
        counts = np.bincount(room, minlength=len(self._geo.room_types) + 1)[1:]
        total = counts.sum()
        room_term = 0.0
        if total > 0:
            types = list(semantics.ROOM_PRIORS)
            for k in np.flatnonzero(counts):
                true_type = self._geo.room_types[k]
                seen_type = true_type
                if self.rng.random() >= r.room_accuracy:
                    others = [t for t in types if t != true_type]
                    seen_type = others[int(self.rng.integers(len(others)))]
                room_term += counts[k] / total * semantics.room_prior(goal.category, seen_type)
        context = [semantics.cooccurrence(goal.label, lab) for lab in self._labels if lab != goal.label]
        score = (
            room_term if not context else (1 - r.object_weight) * room_term + r.object_weight * max(context)
        )
        value = r.low + (r.high - r.low) * score + float(self.rng.normal(0.0, r.noise_sigma))
        return float(min(1.0, max(0.0, value)))  # a Python float: numpy scalars would promote the float32 map


def episode_seed(run_seed: int, scene_id: str, episode_id: str) -> int:
    return stable_seed(run_seed, scene_id, episode_id)
