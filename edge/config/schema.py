"""The one source of defaults: every tunable constant of the runtime, typed and bounded.

Defaults follow the paper's appendix tables (the released codebase, i.e. the simulator setting);
constants that only the real-world appendix states carry its values. The YAML profiles in
``profiles/`` override these for one embodiment. Each field's metadata holds its allowed range
(or choices) and a one-line meaning; the loader validates against it and nowhere else.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from edge.config.params import param
from edge.config.robot import (
    ActuationConfig,
    GoalsConfig,
    PlaybackConfig,
    RealSenseConfig,
    RosConfig,
    RuntimeConfig,
    TeamConfig,
)

__all__ = [
    "ActuationConfig",
    "GoalsConfig",
    "PlaybackConfig",
    "RealSenseConfig",
    "RosConfig",
    "RuntimeConfig",
    "TeamConfig",
    "param",
]


@dataclass(frozen=True)
class MapConfig:
    """The map has no fixed window: it grows in tiles with the explored area (see edge/mapping/tiles.py).
    ``size_cells`` and ``origin_xy`` were removed; the loader's error says what replaces them."""

    resolution_m: float = param(0.05, "cell side in metres", lo=0.005, hi=1.0)
    tile_cells: int = param(
        64,
        "side of one map tile in cells: the unit of allocation, checkpoints and team deltas",
        lo=8,
        hi=1024,
    )
    max_extent_m: float = param(
        200.0,
        "hard limit: the map covers the square of this side centred on the map-frame origin; nothing"
        " beyond it is mapped, and a goal or target there is unreachable",
        lo=1.0,
        hi=100000.0,
    )
    update_hz: float = param(2.0, "mapping update rate on the robot", lo=0.1, hi=60.0)


@dataclass(frozen=True)
class CameraConfig:
    width: int = param(360, "depth/RGB image width delivered by the source, px", lo=8, hi=4096)
    height: int = param(640, "depth/RGB image height delivered by the source, px", lo=8, hi=4096)
    hfov_deg: float = param(42.0, "horizontal field of view (used when fx is not given)", lo=1, hi=179)
    fx: float | None = param(None, "focal length x, px (RealSense-reported); null: from hfov", lo=1)
    fy: float | None = param(None, "focal length y, px; null: equal to fx", lo=1)
    cx: float | None = param(None, "principal point x, px; null: image centre", lo=0)
    cy: float | None = param(None, "principal point y, px; null: image centre", lo=0)
    height_m: float = param(1.31, "optical centre height above the floor", lo=0.0, hi=3.0)
    pitch_deg: float = param(0.0, "camera pitch, positive tilts the view down", lo=-60, hi=60)
    x_offset_m: float = param(0.0, "camera ahead of base_link along x", lo=-1.0, hi=1.0)
    min_depth_m: float = param(0.1, "depth below this is invalid (sensor blind zone)", lo=0.0, hi=5)
    max_depth_m: float = param(5.0, "depth beyond this is 'no hit within range'", lo=0.2, hi=50)
    depth_downsample: int = param(4, "integer stride applied to depth before projection", lo=1, hi=16)


@dataclass(frozen=True)
class OccupancyConfig:
    l_occ: float = param(0.7, "log-odds increment for an obstacle hit", lo=0.0, lo_open=True, hi=10)
    l_free: float = param(-0.2, "log-odds increment for a free observation", lo=-10, hi=0.0)
    clip_min: float = param(-3.0, "lower log-odds clip", lo=-100, hi=0.0)
    clip_max: float = param(3.5, "upper log-odds clip", lo=0.0, lo_open=True, hi=100)
    publish_threshold: float = param(
        1.5, "log-odds at or above which a published cell is 100 (occupied)", lo=0.0, hi=100
    )
    occupied_threshold: float = param(
        0.5, "log-odds at or above which the planner treats a cell as obstacle", lo=0.0, hi=100
    )
    obstacle_min_height_m: float = param(
        0.10, "points above this height (floor = 0) are obstacles", lo=-1.0, hi=3.0
    )
    obstacle_max_height_m: float = param(
        1.50, "points above this height pass over the robot and are ignored", lo=0.0, hi=5.0
    )
    vision_range_cells: int = param(100, "max horizontal range mapped per frame, cells", lo=1, hi=2000)


@dataclass(frozen=True)
class BVMConfig:
    mu0: float = param(0.5, "prior mean of every cell", lo=0.0, hi=1.0)
    var0: float = param(0.5, "prior variance of every cell", lo=0.0, lo_open=True, hi=10)
    min_confidence: float = param(
        0.25,
        "lower bound on an observation's variance (paper: 'min confidence, lower sigma^2 bound')",
        lo=0.0,
        lo_open=True,
        hi=1.0,
    )
    update_radius_px: int = param(
        10, "neighbourhood of a projected goal that gets its evidence", lo=0, hi=200
    )
    beta: float = param(1.7, "UCB exploration coefficient", lo=0.0, hi=100)


@dataclass(frozen=True)
class ScoringConfig:
    w: float = param(0.5, "convex blend weight of the normalised UCB term", lo=0.0, hi=1.0)
    gate_threshold: float = param(0.5, "is-worth gate: Perception_PR below this zeroes p_VLM", lo=0, hi=1)
    gate_veto: str = param(
        "all",
        "what a closed gate zeroes: 'all' of p_VLM (the paper), or only the 'judged' frontier's, the one"
        " in view whose direction the gate was asked about",
        choices=("all", "judged"),
    )
    p_vlm_scale: str = param(
        "raw",
        "how p_VLM enters the blend: the judge's 'raw' softmax (the paper), or 'minmax' over the frontiers"
        " it ranked (p > 0 after the gate), on the same [0, 1] scale as the min-max normalised UCB term",
        choices=("raw", "minmax"),
    )
    distance_weight: float = param(
        0.0,
        "lambda: s *= 1 - lambda * (path distance, min-max normalised over the frontiers); 0: the paper's"
        " blend (scores stay >= 0 for the multiplicative separation penalty and hysteresis)",
        lo=0.0,
        hi=1.0,
    )
    per_metre_m: float = param(
        0.0,
        "d0: utility per metre, s = (blend on UCB / max UCB) x d0 / (d0 + path metres); UCB keeps its"
        " ratios (no min-max spread of near-ties over [0, 1]); 0: the paper's blend",
        lo=0.0,
        hi=1000.0,
    )


@dataclass(frozen=True)
class AllocatorConfig:
    separation_px: int = param(100, "peer-target distance inside which the penalty applies", lo=0, hi=10000)
    separation_penalty: float = param(0.6, "multiplicative penalty phi inside the separation", lo=0, hi=1)
    hysteresis: float = param(1.5, "switch only if s(new) >= hysteresis * s(prev)", lo=1.0, hi=100)
    reidentify_radius_px: int = param(
        30, "previous target re-found among new frontiers within", lo=0, hi=1000
    )
    reeval_interval_steps: int = param(25, "frontier re-evaluation interval Delta", lo=1, hi=10000)


@dataclass(frozen=True)
class NavConfig:
    forward_m: float = param(0.25, "FORWARD action length", lo=0.01, hi=2.0)
    turn_deg: float = param(30.0, "TURN_LEFT / TURN_RIGHT angle", lo=1.0, hi=180)
    max_steps: int = param(500, "discrete actions allowed per goal", lo=1, hi=100000)
    max_wall_s: float | None = param(None, "wall-clock cap per goal, seconds; null or .inf: none", lo=1)
    success_distance_m: float = param(1.0, "success radius (the simulator's rule)", lo=0.0, hi=10)
    stop_distance_m: float = param(1.0, "navigate to a goal candidate until this close", lo=0.0, hi=10)
    robot_radius_m: float = param(0.17, "footprint radius used for inflation and collision", lo=0, hi=2)
    detector_interval_steps: int = param(3, "run the detector every N steps", lo=1, hi=1000)
    frontier_spacing_m: float = param(1.5, "minimum distance between frontier anchors", lo=0, hi=100)
    min_frontier_cells: int = param(5, "frontier groups smaller than this are dropped", lo=1, hi=10000)
    collision_threshold_m: float = param(
        0.20, "a FORWARD that moved less than this hit something: mark it ahead", lo=0, hi=2
    )
    stuck_window_steps: int = param(
        40, "stuck detector: no progress over this many steps while motion is wanted", lo=2, hi=10000
    )
    stuck_min_progress_m: float = param(
        0.5, "stuck detector: moving less than this over the window is no progress", lo=0, hi=10
    )
    recovery_turn_deg: float = param(
        360.0, "recovery from being stuck: rotate in place this far to re-map, then re-plan", lo=0, hi=720
    )
    shuttle_window_steps: int = param(
        24,
        "shuttle detector: moving back and forth between two spots over this many steps while motion is"
        " wanted gives up the target at once (0: off)",
        lo=0,
        hi=10000,
    )
    shuttle_min_trips: int = param(
        3,
        "shuttle detector: moves between the two spots that make a shuttle (2 would be backing out of"
        " a dead end)",
        lo=3,
        hi=1000,
    )
    shuttle_retrace_spots: int = param(
        4,
        "after a shuttle, back out along the way the agent came to this many spots clear of the two it"
        " shuttled between (each the reverse of a move it made), then plan afresh (0: only give the"
        " target up)",
        lo=0,
        hi=64,
    )
    goal_hold_steps: int = param(
        50,
        "shuttling or stuck twice on the way to a goal candidate: drive to no candidate for this many"
        " steps (a stuck recovery's rotation counts), exploring, then try again",
        lo=0,
        hi=100000,
    )


@dataclass(frozen=True)
class StopGateConfig:
    max_stop_distance_m: float = param(3.0, "DistGate: reject STOP when projection is farther", lo=0, hi=100)
    require_projection: bool = param(
        True, "reject STOP when no goal projection exists (the paper's one-line patch)"
    )
    rejected_action: str = param(
        "turn_left",
        "what a rejected STOP becomes (the paper's code moves forward)",
        choices=("turn_left", "forward"),
    )
    reject_low_match: bool = param(
        True,
        "reject a STOP whose best match score near the robot is below perception.match_threshold (image"
        " and description goals: a look-alike instance); not in the paper",
    )


@dataclass(frozen=True)
class FMMConfig:
    step_size_cells: int = param(5, "short-term goal search radius", lo=1, hi=100)
    stop_threshold_cells: int = param(3, "planner STOP when the distance-to-goal is below", lo=0, hi=100)
    dilation_kernel_cells: int | None = param(
        None,
        "traversible dilation kernel side (odd), MORPH_RECT; null: 2 round(robot_radius / resolution) + 1,"
        " which is the paper's 7 for the Stretch (0.17 m at 0.05 m)",
        lo=1,
        hi=99,
    )
    min_dilation_cells: int = param(
        2,
        "replanning relaxes the inflation radius down to this (below the footprint paths collide)",
        lo=0,
        hi=50,
    )
    local_window_m: float = param(
        24.0,
        "plans and frontier searches that fit in a square of this side run at full resolution; beyond"
        " it the planner follows a coarse field over the explored area through a local window of this"
        " side, so a step costs the same in any size of building",
        lo=2.0,
        hi=1000,
    )
    coarse_factor: int = param(4, "cells per side of one block of the coarse field", lo=2, hi=16)
    global_replan_steps: int = param(
        10, "the coarse field to a far goal is recomputed at least this often", lo=1, hi=10000
    )
    crop_margin_m: float = param(
        5.0,
        "the planner works on the box around the agent and its goal grown by this (plus the explored"
        " area's bounds); a goal unreachable in it is retried on the whole explored area",
        lo=0.5,
        hi=1000,
    )


@dataclass(frozen=True)
class VerifyConfig:
    """Multi-view stop verification (edge/decision/verification.py); not in the paper."""

    enabled: bool = param(False, "STOP only on candidates seen from distinct views, detected when in view")
    min_views: int = param(2, "distinct views of a candidate before a STOP", lo=1, hi=50)
    view_baseline_m: float = param(0.25, "two views are distinct when the robot moved this far", lo=0, hi=10)
    view_yaw_deg: float = param(25.0, "... or turned this far", lo=0.0, hi=180.0)
    range_m: float = param(3.0, "misses count only for candidates this close", lo=0.1, hi=20.0)
    place_radius_m: float = param(0.6, "detections within this of a candidate are its", lo=0.05, hi=5.0)
    # 0.35 chosen on the bundled tuning subset (--per-scene 1, UCB only): 0.5 gave SR 0.684, 0.35 0.709
    min_hit_share: float = param(0.35, "detected in at least this share of the looks at it", lo=0.0, hi=1.0)
    min_looks: int = param(2, "hits and misses at a candidate before its share can refute it", lo=1, hi=1000)
    max_tries: int = param(8, "steps spent getting another view, then judged on its share", lo=0, hi=1000)
    new_hits: int = param(2, "a refuted candidate comes back after this many new detections", lo=1, hi=1000)
    peer_views: bool = param(False, "a candidate only a peer's evidence backs needs own views and share too")
    by_cells: bool = param(
        False, "a candidate beyond place_radius_m of every place is the place whose detections covered it"
    )
    rival_ratio: float = param(
        0.0,
        "refute a candidate detected under other labels more than this many times per goal detection"
        " (a look-alike); 0: off. Needs other labels' detections (memory.enabled, a perception.vocabulary"
        " without the goal's synonyms or sub-categories)",
        lo=0.0,
        hi=100.0,
    )
    rival_overlap: float = param(
        0.5,
        "a detection under another label is the candidate's when this share of it is on it, and it"
        " covers this share of a typical goal detection of it",
        lo=0.01,
        hi=1.0,
    )
    rival_frames: int = param(
        400, "frames with other labels' detections kept per goal for that", lo=1, hi=100000
    )
    rival_cell_m: float = param(
        0.10, "cell side of a place's coverage (rivals, by_cells), coarser than the map's", lo=0.01, hi=1.0
    )


@dataclass(frozen=True)
class DecisionConfig:
    policy: str = param(
        "anygoal",
        "frontier choice: the paper's blend, or classic nearest frontier",
        choices=("anygoal", "nearest_frontier"),
    )
    frontier_stat_radius_px: int = param(10, "BVM mean over this disk around a frontier anchor", lo=0, hi=200)
    frontier_window_m: float = param(
        32.0,
        "frontiers are searched in this square around the agent (bounded cost on a large map); the"
        " whole explored area when it holds none",
        lo=1.0,
        hi=100000,
    )
    trace: bool = param(True, "emit a decision trace record per step")
    revisit: bool = param(
        True, "when nothing is unknown, tour free space unseen since the goal began (false: the paper)"
    )
    look_around_steps: int = param(
        0,
        "turns in place at the start of each goal before exploring (11 at 30 degrees: the whole circle),"
        " unless a candidate or a memory of the goal is there to drive to; 0: none (the paper)",
        lo=0,
        hi=1000,
    )
    fallback_after: float = param(
        1.0,
        "past this share of the budget, with no goal candidate on the map, the best accepted sighting"
        " of the goal (too weak to make a candidate) becomes one; 1: never (the paper)",
        lo=0.0,
        hi=1.0,
    )


@dataclass(frozen=True)
class MemoryConfig:
    enabled: bool = param(True, "object memory (beyond the paper); false reproduces the paper")
    min_confidence: float = param(0.5, "detections below this are not remembered", lo=0, hi=1)
    merge_radius_m: float = param(1.0, "same label within this distance: the same object", lo=0, hi=100)
    match_threshold: float = param(0.8, "embedding cosine for image/description goals to match", lo=-1, hi=1)


@dataclass(frozen=True)
class PerceptionConfig:
    backend: str = param(
        "onnx",
        "goal perception: the onboard ONNX models (YOLO-World + MobileSAM + CLIP), the simulation"
        " harness's simulated perception (its --perception-model preset), or none",
        choices=("onnx", "sim", "none"),
    )
    manifest: str = param("models/manifest.yaml", "model manifest; model files are relative to it")
    input_size: int = param(640, "YOLO-World letterbox side, px (a multiple of 32: 640, 320)", lo=32, hi=2048)
    yolo_confidence: float = param(0.4, "YOLO-World detection confidence threshold", lo=0, hi=1)
    yolo_iou: float = param(0.5, "YOLO-World NMS IoU threshold", lo=0, hi=1)
    max_detections: int = param(
        8,
        "boxes per frame (goal first, then the vocabulary) that get a SAM mask and a CLIP crop",
        lo=1,
        hi=300,
    )
    min_mask_area_px: int = param(100, "masks smaller than this are dropped", lo=0, hi=10**7)
    max_text_slots: int = param(
        32,
        "most names the detector gets at once (goal + vocabulary; a dynamic-N export's range)",
        lo=1,
        hi=1024,
    )
    vocabulary: str = param(
        "chair,couch,bed,toilet,tv,dining table,potted plant,sink,refrigerator,oven,microwave,"
        "bathtub,cabinet,lamp,mirror,picture,book,clock,vase,towel,shelf,desk,washing machine,fireplace",
        "standing vocabulary detected alongside the goal for the object memory (comma-separated;"
        " empty: goal only)",
    )
    text_prompt: str = param(
        "a photo of a {}", "CLIP prompt for object names ({} is the name): YOLO-World slots and relevance"
    )
    match_threshold: float = param(
        0.5,
        "image/description goals: a candidate whose match score is below this is not the goal"
        " instance (dropped by perception, and a STOP on it is rejected)",
        lo=0,
        hi=1,
    )
    match_image_cos: tuple[float, float] = param(
        (0.60, 0.90), "image goals: CLIP image-image cosine mapped linearly to match 0 and 1", length=2
    )
    match_text_cos: tuple[float, float] = param(
        (0.15, 0.32), "description goals: CLIP text-image cosine mapped linearly to match 0 and 1", length=2
    )
    relevance: bool = param(True, "per-frame CLIP relevance of the view feeds the value map's mu_obs")
    relevance_text_cos: tuple[float, float] = param(
        (0.15, 0.30),
        "object/description goals: view-text cosine mapped linearly to relevance 0 and 1",
        length=2,
    )
    relevance_image_cos: tuple[float, float] = param(
        (0.40, 0.85), "image goals: view-goal-photo cosine mapped linearly to relevance 0 and 1", length=2
    )
    crop_padding: float = param(0.1, "CLIP crops grow each box by this fraction per side", lo=0, hi=1)
    mask: str = param(
        "sam", "box -> mask: MobileSAM, or depth_box (no SAM: depth_mask.py)", choices=("sam", "depth_box")
    )
    async_detector: bool = param(False, "robot process: the detector in its own worker (async_detector.py)")


@dataclass(frozen=True)
class OnnxConfig:
    """How onnxruntime sessions are built (one place: edge/perception/session.py)."""

    providers: str = param(
        "tensorrt,cuda,cpu",
        "execution providers in order of preference (tensorrt, cuda, cpu); unavailable ones fall back",
    )
    trt_cache_dir: str = param("~/.cache/anygoal/trt", "TensorRT engine and timing cache directory")
    trt_fp16: bool = param(
        True, "TensorRT FP16 where the manifest's model entry says precision: fp16 (false: FP32 everywhere)"
    )
    cuda_device: int = param(0, "GPU index for the CUDA and TensorRT providers", lo=0, hi=64)
    intra_op_threads: int = param(0, "threads inside one operator (0: onnxruntime's default)", lo=0, hi=256)
    inter_op_threads: int = param(1, "threads across operators", lo=0, hi=256)
    warmup_runs: int = param(
        1, "dummy runs per session at start (TensorRT builds its engine here)", lo=0, hi=100
    )


@dataclass(frozen=True)
class ProjectorConfig:
    confidence_threshold: float = param(0.30, "detections below this are ignored", lo=0, hi=1)
    decay_rate: float = param(0.6, "evidence multiplier where the goal was expected but not seen", lo=0, hi=1)
    map_threshold: float = param(0.5, "evidence at or above this makes a goal candidate", lo=0, hi=1)
    max_depth_spread_m: float = param(
        1.5, "P90-P10 of depth inside one mask above this: not one object", lo=0, hi=100
    )
    max_distance_m: float = param(5.0, "median mask depth beyond this: too far to trust", lo=0, hi=100)
    min_valid_pixels: int = param(10, "mask pixels with valid depth needed to project", lo=1, hi=10**6)
    min_inlier_fraction: float = param(
        0.5, "share of mask points that must land inside the mapped area", lo=0, hi=1
    )


VLM_STAGES = ("caption", "gate", "frontier", "select")  # the judge's chain, in the paper's order
VLM_REQUIRED_STAGES = ("select",)  # the answer the blend needs
VLM_FEEDING_STAGES = ("gate", "select")  # the answers that enter the blend (caption, frontier: trace only)


@dataclass(frozen=True)
class VLMConfig:
    enabled: bool = param(False, "ask the remote VLM judge at frontier decisions")
    base_url: str = param("http://127.0.0.1:8008", "OpenAI-compatible server root")
    model: str = param("remyxai/SpaceOm", "model name sent to the server")
    timeout_s: float = param(20.0, "per-call HTTP timeout (read), the paper's 20 s", lo=0.01, hi=600)
    connect_timeout_s: float = param(2.0, "per-call connect timeout", lo=0.01, hi=60)
    decision_budget_s: float = param(
        30.0, "longest a decision waits for the chain; later answers are dropped", lo=0.0, hi=600
    )
    markers: str = param(
        "ucb",
        "which (up to four) frontiers the judge sees lettered: the highest UCB on the value map (the"
        " paper's salient frontiers), or the 'nearest' by geodesic distance",
        choices=("ucb", "nearest"),
    )
    confirm_stops: bool = param(
        False,
        "before a STOP that DistGate allows, ask the VLM whether the candidate in view is the goal (one"
        " Yes/No call within the decision budget); No holds that spot off, unanswered stops as before",
    )
    confirm_threshold: float = param(
        0.5,
        "confirm_stops: P(Yes) (with confirm_prior: P(goal | Yes/No, the detector's evidence)) below this"
        " refuses the stop",
        lo=0,
        hi=1,
    )
    confirm_hold_steps: int = param(
        50, "confirm_stops: a refused spot is not driven to for this many steps", lo=0, hi=100000
    )
    confirm_min_budget_left: float = param(
        0.3,
        "confirm_stops: with less than this share of the goal's step budget left, stop without asking (a"
        " refusal this late mostly ends in an exhausted budget, a sure failure)",
        lo=0,
        hi=1,
    )
    confirm_radius_m: float = param(
        1.0, "confirm_stops: goal candidates this close to a refused spot are held off with it", lo=0, hi=10
    )
    confirm_second_look: bool = param(
        False,
        "confirm_stops: the first No at a spot closes in for another view and asks once more; only a"
        " second No holds it off (a wrong No at the goal is then one of two)",
    )
    confirm_prior: tuple[float, float, float, float, float] = param(
        (0.0, 0.0, 0.0, 0.0, 0.0),
        "confirm_stops: weights of the detector's evidence on the candidate (bias, has_match, best match,"
        " log(1 + sightings), best confidence within confirm_radius_m), added to logit P(Yes) before the"
        " threshold; fitted by calibration.gate (edge/decision/stop_evidence.py); zeros: P(Yes) alone",
        lo=-100,
        hi=100,
        length=5,
    )
    late_answers: str = param(
        "drop",
        "an answer that comes after the decision budget: drop it, or apply it at the first step after it"
        " arrives (re-score and re-allocate, subject to the hysteresis) when the frontiers it judged"
        " still exist",
        choices=("drop", "apply"),
    )
    late_max_age_s: float = param(
        2.0, "late_answers apply: the gate and select calls run this long after the decision", lo=0, hi=600
    )
    late_match_px: int = param(
        20,
        "a late answer's frontier is the current one whose anchor lies within this many cells",
        lo=0,
        hi=1000,
    )
    latency_clock: str = param(
        "wall",
        "wall: deadlines on the wall clock (a robot); simulated: the server reports each answer's latency"
        " (the SIMULATED VLM); budgets and late arrivals run on observation stamps (lockstep, reproducible)",
        choices=("wall", "simulated"),
    )
    max_retries: int = param(1, "retries of a failed call, only while the budget lasts", lo=0, hi=10)
    retry_jitter_s: float = param(0.05, "random pause before a retry, up to this", lo=0, hi=10)
    breaker_failures: int = param(3, "consecutive failed calls that open the circuit breaker", lo=1, hi=1000)
    breaker_backoff_s: float = param(
        30.0, "how long the open breaker stops calls before a probe", lo=0, hi=3600
    )
    max_body_bytes: int = param(1_000_000, "responses larger than this are rejected", lo=1024, hi=10**9)
    verify_tls: bool = param(True, "verify the server's TLS certificate")
    top_logprobs: int = param(5, "alternatives per token asked for (Yes/No, A-D probabilities)", lo=0, hi=20)
    image_max_side: int = param(
        512, "images are downscaled to this longest side before sending", lo=32, hi=4096
    )
    jpeg_quality: int = param(85, "JPEG quality of images sent", lo=10, hi=100)
    stages: str = param(
        "caption,gate,frontier,select",
        "chain stages to run, comma-separated, from caption, gate, frontier, select ('select' required;"
        " gate and select feed the blend, caption and frontier go to the trace)",
    )
    max_tokens_classify: int = param(8, "max new tokens for Yes/No and letter answers", lo=1, hi=4096)
    max_tokens_generate: int = param(512, "max new tokens for free generation", lo=1, hi=32768)
    api_key_env: str = param("ANYGOAL_VLM_API_KEY", "environment variable holding the API key")
    api_key_file: str | None = param(None, "file holding the API key (used when the variable is unset)")


@dataclass(frozen=True)
class EdgeConfig:
    map: MapConfig = field(default_factory=MapConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    occupancy: OccupancyConfig = field(default_factory=OccupancyConfig)
    bvm: BVMConfig = field(default_factory=BVMConfig)
    scoring: ScoringConfig = field(default_factory=ScoringConfig)
    allocator: AllocatorConfig = field(default_factory=AllocatorConfig)
    nav: NavConfig = field(default_factory=NavConfig)
    actuation: ActuationConfig = field(default_factory=ActuationConfig)
    ros: RosConfig = field(default_factory=RosConfig)
    realsense: RealSenseConfig = field(default_factory=RealSenseConfig)
    playback: PlaybackConfig = field(default_factory=PlaybackConfig)
    stop_gate: StopGateConfig = field(default_factory=StopGateConfig)
    fmm: FMMConfig = field(default_factory=FMMConfig)
    decision: DecisionConfig = field(default_factory=DecisionConfig)
    verify: VerifyConfig = field(default_factory=VerifyConfig)
    memory: MemoryConfig = field(default_factory=MemoryConfig)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    onnx: OnnxConfig = field(default_factory=OnnxConfig)
    projector: ProjectorConfig = field(default_factory=ProjectorConfig)
    vlm: VLMConfig = field(default_factory=VLMConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)
    goals: GoalsConfig = field(default_factory=GoalsConfig)
    team: TeamConfig = field(default_factory=TeamConfig)
