"""The simulated perception's parameters (typed, documented, bounded) and the named presets.

A preset is a perception model plus the sensor noise it runs with; ``--perception-model NAME``
picks one, ``--perception-param section.key=value`` overrides single values, ``--relevance``
the relevance source. Every report carries ``Preset.describe()``.

How the presets were calibrated (once, before any bundled-set run; bench/RESULTS.md has the
numbers): the detector parameters start from what the paper and the detectors' own reports say
(score thresholds 0.30; YOLO-World cautious, with low recall on small and partly hidden objects;
SAM3 high recall; one CLIP ViT-B/32 matcher behind both, so the matcher is shared). Each preset
then ran once on a separate calibration split (``generate --seed 500 --scenes 4``, the first
episode of each scene, N = 1, 500 steps, never used for a result) against the paper's failure
split (SAM3 + CLIP 80 % false stops, YOLO-World 42 % budget exhaustion), with the rule: keep the
values if the split is within 10 points, else move one declared knob once and accept what that
gives. ``sam3_like`` (knob ``matcher.margin``) gave 80 / 20 and was kept. ``yolo_world_like`` (knob
``detector.recall_max``) gave 20 / 80 at 0.55, so recall_max went once to its bound, 1.0,
which gave 14 / 86 there (SR 0.31 -> 0.52) and was accepted as the rule says.
Nothing was tuned on the bundled set or the held-out sets.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

RELEVANCE_MODES = ("none", "clip_like", "room_oracle", "oracle")


def _check(owner: str, name: str, value: float, lo: float, hi: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and lo <= value <= hi):
        raise ValueError(f"{owner}.{name} must be in [{lo}, {hi}], got {value!r}")


def _check_beta(owner: str, name: str, ab: tuple[float, float]) -> None:
    if len(ab) != 2 or not all(isinstance(v, (int, float)) and v > 0 for v in ab):
        raise ValueError(f"{owner}.{name} must be two positive Beta parameters (a, b), got {ab!r}")


@dataclass(frozen=True)
class OracleConfig:
    """The ``ideal`` preset: the old oracle (instance masks at any range, exact instance identity,
    ground-truth relevance). ``miss_rate`` drops true detections, ``false_positive_rate`` adds a
    confident detection of a wrong visible object."""

    miss_rate: float = 0.0
    false_positive_rate: float = 0.0
    confidence: float = 0.9
    min_area_px: int = 100
    relevance_seen: float = 0.9
    relevance_unseen: float = 0.2

    def __post_init__(self) -> None:
        for name in ("miss_rate", "false_positive_rate", "confidence"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"oracle {name} must be in [0, 1], got {v!r}")


@dataclass(frozen=True)
class DetectorModel:
    """One open-vocabulary detector + mask head, as a miss / confusion / false-positive process.

    Per detector step and per object with ``min_area_px`` in-range pixels, the probability that it
    is proposed under its own label is ``recall_max * S(area) * V(visible) * m_o`` with S and V
    logistic and ``m_o ~ Beta(instance_recall_beta)`` fixed per object for the episode (some
    instances are hard from every view: a real detector's misses are not independent per frame).
    A proposal keeps its confidence (true positives ~ Beta(tp_confidence_beta)) if it reaches
    ``score_threshold``. The same process labels every output: goal masks, object-memory labels
    and the labels the relevance signal reads.
    """

    recall_max: float = 0.95  # proposal probability for a large, fully visible, typical instance
    size_half_px: float = 150.0  # in-range pixel area at which S = 1/2 (360x640 frame)
    size_slope: float = 0.8  # width of S in ln(area): S = sigmoid(ln(area / size_half_px) / size_slope)
    visible_half: float = 0.3  # visible share of the unoccluded silhouette at which V = 1/2
    visible_slope: float = 0.1  # width of V in visible share
    instance_recall_beta: tuple[float, float] = (8.0, 1.0)  # per-instance recall factor m_o ~ Beta(a, b)
    tp_confidence_beta: tuple[float, float] = (6.0, 2.0)  # confidence of true detections ~ Beta(a, b)
    fp_confidence_beta: tuple[float, float] = (4.0, 3.0)  # confusions and spurious detections ~ Beta(a, b)
    score_threshold: float = 0.30  # detections below this confidence are dropped (the paper's 0.30)
    confusion_scale: float = 0.5  # a similar pair is persistently confused w.p. scale * similarity
    confusion_base: float = 0.01  # the same for any unrelated pair of categories
    confused_recall: float = 0.6  # proposal probability of a confused instance, relative to a true one
    background_rate: float = 0.05  # spurious detections on background per detector step (Poisson mean)
    background_goal_share: float = 0.5  # share of spurious detections labelled with the prompted goal
    mask_noise_px: int = 2  # mask boundary eroded or dilated by a uniform 0..this many pixels
    min_area_px: int = 50  # in-range pixels an object needs before the detector can see it

    def __post_init__(self) -> None:
        o = "detector"
        for name in (
            "recall_max",
            "score_threshold",
            "confusion_scale",
            "confusion_base",
            "confused_recall",
            "background_goal_share",
            "visible_half",
        ):
            _check(o, name, getattr(self, name), 0.0, 1.0)
        _check(o, "size_half_px", self.size_half_px, 1.0, 1e7)
        _check(o, "size_slope", self.size_slope, 1e-3, 100.0)
        _check(o, "visible_slope", self.visible_slope, 1e-3, 10.0)
        _check(o, "background_rate", self.background_rate, 0.0, 100.0)
        _check(o, "mask_noise_px", self.mask_noise_px, 0, 50)
        _check(o, "min_area_px", self.min_area_px, 1, 1e7)
        for name in ("instance_recall_beta", "tp_confidence_beta", "fp_confidence_beta"):
            _check_beta(o, name, getattr(self, name))


@dataclass(frozen=True)
class MatcherModel:
    """The image / description matcher (the CLIP similarity the real perception computes), mapped
    to [0, 1]. Every detection labelled with the goal's category is a candidate. The true instance
    scores ``true_mean``, every other candidate ``true_mean - margin``, each plus a per-instance
    offset ~ N(0, instance_sigma) fixed for the subtask (a look-alike stays a look-alike) and
    per-frame noise ~ N(0, frame_sigma). The best candidate of a frame is the goal if it reaches
    ``threshold``. So a look-alike in view without the true one can be taken for it."""

    true_mean: float = 0.78
    margin: float = 0.10
    instance_sigma: float = 0.05
    frame_sigma: float = 0.04
    threshold: float = 0.70

    def __post_init__(self) -> None:
        for name in ("true_mean", "margin", "threshold"):
            _check("matcher", name, getattr(self, name), 0.0, 1.0)
        for name in ("instance_sigma", "frame_sigma"):
            _check("matcher", name, getattr(self, name), 0.0, 1.0)


@dataclass(frozen=True)
class RelevanceModel:
    """mu_obs for the value map: what a whole-view CLIP cosine gives, not a goal detector.

    ``clip_like`` (the default): a score from what is in view, through the goal-to-category
    affinity table of ``sim_harness.affinity`` (written independently of the generator). Each
    object in view with valid depth has a salience min(1, share / share_full) / (1 + (d /
    dist_half_m)^2) (share: its part of the in-range pixels, d: its median depth) and an affinity
    a + b_inst (b_inst ~ N(0, instance_sigma), fixed per object instance and goal category: CLIP
    errs the same way every time it sees that object); s = 1 - prod(1 - affinity * salience) over
    the objects (walls and floor add nothing but dilute the shares). relevance = low + (high - low)
    s + b_place + N(0, frame_sigma), b_place ~ N(0, place_sigma) fixed per place_cell_m cell of the
    view's centroid and goal category, clipped to [0, 1]. No room label is read. Every frame (CLIP
    is cheap), None when nothing is within depth range.

    ``room_oracle``: the earlier model, an ABLATION that reads the scene's room labels: the room
    types in view (each recognised right with probability ``room_accuracy``, redrawn every frame)
    and the labels the detector last gave, through ``sim_harness.semantics``: s = (1 -
    object_weight) room term + object_weight object term, relevance = low + (high - low) s +
    N(0, noise_sigma). ``oracle``: ground truth (high when a goal instance is anywhere in the
    frame), an ablation. ``none``: no signal. Ablations are named as such in every report."""

    mode: str = "clip_like"
    share_full: float = 0.10
    dist_half_m: float = 4.0
    instance_sigma: float = 0.15
    place_sigma: float = 0.08
    place_cell_m: float = 1.0
    frame_sigma: float = 0.03
    room_accuracy: float = 0.85
    object_weight: float = 0.4
    low: float = 0.2
    high: float = 0.9
    noise_sigma: float = 0.08
    pixel_stride: int = 8  # in-range pixels sampled on this stride

    def __post_init__(self) -> None:
        if self.mode not in RELEVANCE_MODES:
            renamed = " (renamed: clip_like, or room_oracle for the room-label model)"
            hint = renamed if self.mode == "semantic" else ""
            raise ValueError(
                f"relevance.mode must be one of {', '.join(RELEVANCE_MODES)}, got {self.mode!r}{hint}"
            )
        for name in (
            "share_full",
            "instance_sigma",
            "place_sigma",
            "frame_sigma",
            "room_accuracy",
            "object_weight",
            "low",
            "high",
            "noise_sigma",
        ):
            _check("relevance", name, getattr(self, name), 0.0, 1.0)
        if self.share_full <= 0:
            raise ValueError(f"relevance.share_full must be > 0, got {self.share_full}")
        _check("relevance", "dist_half_m", self.dist_half_m, 0.1, 100.0)
        _check("relevance", "place_cell_m", self.place_cell_m, 0.1, 100.0)
        if self.low > self.high:
            raise ValueError(f"relevance.low ({self.low}) must not exceed relevance.high ({self.high})")
        _check("relevance", "pixel_stride", self.pixel_stride, 1, 64)

    @property
    def is_ablation(self) -> bool:
        return self.mode in ("room_oracle", "oracle")


@dataclass(frozen=True)
class SensorNoise:
    """Sensor, odometry and actuation noise; all zero (GOAT-Bench parity) except in ``robot_like``.

    Depth: sigma(z) = depth_sigma_k z^2 (a stereo camera's error grows with the square of range;
    0.005 gives the D455's ~2 % at 4 m) and a share of valid pixels dropped to 0. Odometry: the
    pose the agent is given drifts from the true one by N(0, odom_sigma_per_m) per metre driven
    (along and across) and N(0, odom_sigma_deg_per_turn) degrees per turn. Actuation: the executed
    forward step and turn differ from the commanded by N(0, act_sigma_forward_m), N(0,
    act_sigma_turn_deg)."""

    depth_sigma_k: float = 0.0
    depth_dropout: float = 0.0
    odom_sigma_per_m: float = 0.0
    odom_sigma_deg_per_turn: float = 0.0
    act_sigma_forward_m: float = 0.0
    act_sigma_turn_deg: float = 0.0

    def __post_init__(self) -> None:
        _check("noise", "depth_sigma_k", self.depth_sigma_k, 0.0, 1.0)
        _check("noise", "depth_dropout", self.depth_dropout, 0.0, 1.0)
        _check("noise", "odom_sigma_per_m", self.odom_sigma_per_m, 0.0, 1.0)
        _check("noise", "odom_sigma_deg_per_turn", self.odom_sigma_deg_per_turn, 0.0, 45.0)
        _check("noise", "act_sigma_forward_m", self.act_sigma_forward_m, 0.0, 1.0)
        _check("noise", "act_sigma_turn_deg", self.act_sigma_turn_deg, 0.0, 45.0)

    @property
    def enabled(self) -> bool:
        return any(getattr(self, f.name) > 0 for f in dataclasses.fields(self))


@dataclass(frozen=True)
class SimPerceptionConfig:
    detector: DetectorModel = field(default_factory=DetectorModel)
    matcher: MatcherModel = field(default_factory=MatcherModel)
    relevance: RelevanceModel = field(default_factory=RelevanceModel)


@dataclass(frozen=True)
class Preset:
    """``perception`` is an OracleConfig for ``ideal`` (the old oracle) and a SimPerceptionConfig
    otherwise."""

    name: str
    perception: OracleConfig | SimPerceptionConfig
    noise: SensorNoise = field(default_factory=SensorNoise)
    doc: str = ""

    @property
    def is_oracle(self) -> bool:
        return isinstance(self.perception, OracleConfig)

    def describe(self) -> dict[str, Any]:
        params = dataclasses.asdict(self.perception)
        if self.is_oracle:
            o = self.perception
            summary = (
                f"ORACLE ({self.name}: instance masks at any range, exact instance identity, "
                f"ground-truth relevance; miss {o.miss_rate:.2f}, false positive {o.false_positive_rate:.2f})"
            )
            name = "ORACLE"
            short = f"ORACLE ({self.name})"
        else:
            d, m, r = self.perception.detector, self.perception.matcher, self.perception.relevance
            summary = (
                f"{self.name} (simulated: recall max {d.recall_max:.2f}, half at {d.size_half_px:.0f} px, "
                f"confusion {d.confusion_scale:.2f}, spurious {d.background_rate:.2f}/step; "
                f"matcher margin {m.margin:.2f} threshold {m.threshold:.2f}; relevance {r.mode})"
            )
            short = f"{self.name} (recall {d.recall_max:.2f}, margin {m.margin:.2f}, relevance {r.mode})"
            if r.mode == "oracle":
                summary += " + ORACLE relevance"
                short += " + ORACLE relevance"
            elif r.mode == "room_oracle":
                summary += " + ROOM-LABEL relevance (ablation)"
                short += " + ROOM-LABEL relevance"
            name = self.name
        if self.noise.enabled:
            summary += " + sensor/odometry/actuation noise"
            short += " + noise"
        return {
            "name": name,
            "preset": self.name,
            "summary": summary,
            "short": short,
            "params": params,
            "noise": dataclasses.asdict(self.noise),
        }


_CLIP = MatcherModel()  # one CLIP ViT-B/32 matcher behind every detector, as in the paper's ablation

PRESETS: dict[str, Preset] = {
    "ideal": Preset(
        "ideal",
        OracleConfig(),
        doc="today's oracle: instance masks at any range, exact instances, ground-truth relevance",
    ),
    "sam3_like": Preset(
        "sam3_like",
        SimPerceptionConfig(DetectorModel(), _CLIP),
        doc="high recall, many look-alike candidates: fails mostly by false stops",
    ),
    "yolo_world_like": Preset(
        "yolo_world_like",
        SimPerceptionConfig(
            DetectorModel(
                recall_max=1.0,  # calibrated once: 0.55 gave 80 % budget exhaustion (paper 42 %)
                size_half_px=900.0,
                size_slope=0.8,
                visible_half=0.5,
                instance_recall_beta=(1.5, 1.5),
                tp_confidence_beta=(3.0, 3.0),
                fp_confidence_beta=(2.0, 4.0),
                confusion_scale=0.25,
                confused_recall=0.4,
                background_rate=0.02,
            ),
            _CLIP,
        ),
        doc="low recall, few false positives: fails often by budget exhaustion",
    ),
}
PRESETS["robot_like"] = Preset(
    "robot_like",
    PRESETS["yolo_world_like"].perception,
    SensorNoise(
        depth_sigma_k=0.005,
        depth_dropout=0.02,
        odom_sigma_per_m=0.02,
        odom_sigma_deg_per_turn=1.0,
        act_sigma_forward_m=0.02,
        act_sigma_turn_deg=2.0,
    ),
    doc="the robot's onboard stack (YOLO-World-like) with D455 depth noise, odometry drift, actuation noise",
)
DEFAULT_PRESET = "sam3_like"


def _parse_value(current: Any, text: str, key: str) -> Any:
    if isinstance(current, bool):
        if text.lower() not in ("true", "false"):
            raise ValueError(f"perception parameter {key}: expected true or false, got {text!r}")
        return text.lower() == "true"
    if isinstance(current, tuple):
        try:
            return tuple(float(v) for v in text.split(","))
        except ValueError:
            raise ValueError(f"perception parameter {key}: expected numbers a,b, got {text!r}") from None
    if isinstance(current, str):
        return text
    try:
        return type(current)(text) if isinstance(current, int) else float(text)
    except ValueError:
        raise ValueError(f"perception parameter {key}: expected a number, got {text!r}") from None


def _replace_path(obj: Any, path: list[str], text: str, key: str) -> Any:
    names = [f.name for f in dataclasses.fields(obj)]
    if path[0] not in names:
        raise ValueError(f"unknown perception parameter {key!r}; valid here: {', '.join(names)}")
    current = getattr(obj, path[0])
    if len(path) == 1:
        if dataclasses.is_dataclass(current):
            raise ValueError(f"perception parameter {key!r} is a section; name one of its keys")
        return dataclasses.replace(obj, **{path[0]: _parse_value(current, text, key)})
    if not dataclasses.is_dataclass(current):
        raise ValueError(f"unknown perception parameter {key!r}: {path[0]} has no keys")
    return dataclasses.replace(obj, **{path[0]: _replace_path(current, path[1:], text, key)})


def make_preset(name: str, overrides: list[str] = (), relevance: str | None = None) -> Preset:
    """A named preset with ``section.key=value`` overrides (``noise.*`` for the sensor noise) and
    an optional relevance mode."""
    if name not in PRESETS:
        raise ValueError(f"unknown perception model {name!r}; choose one of {', '.join(PRESETS)}")
    p = PRESETS[name]
    perception, noise = p.perception, p.noise
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"perception parameter {item!r}: expected section.key=value")
        path = key.strip().split(".")
        if path[0] == "noise":
            if len(path) != 2:
                raise ValueError(f"perception parameter {key!r}: expected noise.<key>")
            noise = _replace_path(noise, path[1:], text.strip(), key)
        else:
            perception = _replace_path(perception, path, text.strip(), key)
    if relevance is not None:
        if p.is_oracle:
            if relevance != "oracle":
                raise ValueError(
                    "the ideal preset has ground-truth relevance only; --relevance applies to the others"
                )
        else:
            perception = dataclasses.replace(
                perception, relevance=dataclasses.replace(perception.relevance, mode=relevance)
            )
    return dataclasses.replace(p, perception=perception, noise=noise)
