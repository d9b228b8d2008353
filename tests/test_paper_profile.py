"""sim_goat_paper is the paper's configuration: every value the appendix states, and none of our additions.

Line numbers cite the paper's source (anygoal_paper.tex): the appendix tables tab:hp-bvm, tab:hp-alloc,
tab:hp-nav, tab:hp-vlm, tab:hp-fmm, Algorithm 1 (app:algo), DistGate (app:distgate), the compute profile
(tab:vlmlat) and the real-world appendix (app:realworld) for the values only it states.
"""

from __future__ import annotations

import pytest

from edge.config.loader import RENAMED_KEYS, ConfigError, load_file, load_profile, load_recorded, to_dict
from edge.config.schema import EdgeConfig
from edge.decision.planner import dilation_radius_cells
from edge.decision.stop_gate import check_stop

PAPER = {
    # tab:hp-bvm
    "bvm.beta": 1.7,  # l.784 UCB coefficient beta
    "scoring.w": 0.5,  # l.785 convex blend weight w (and eq:blend, l.379)
    "bvm.mu0": 0.5,  # l.788 initial mean
    "bvm.var0": 0.5,  # l.789 initial variance
    "bvm.min_confidence": 0.25,  # l.790 min confidence (lower sigma^2 bound)
    "bvm.update_radius_px": 10,  # l.791 update radius
    # tab:hp-alloc
    "allocator.separation_px": 100,  # l.805 min frontier separation
    "allocator.separation_penalty": 0.6,  # l.806 separation penalty weight
    "allocator.hysteresis": 1.5,  # l.807 commitment hysteresis (eta = 1.5, l.1035)
    "allocator.reidentify_radius_px": 30,  # l.808 re-identify match radius
    "allocator.reeval_interval_steps": 25,  # l.809 re-evaluation interval Delta (judge every 25)
    # tab:hp-nav
    "map.resolution_m": 0.05,  # l.823 map resolution (l.787: 20 px per metre)
    "camera.hfov_deg": 42.0,  # l.825 HFOV
    "camera.width": 360,  # l.826 frame W x H
    "camera.height": 640,  # l.826
    "camera.height_m": 1.31,  # l.827 camera height
    "nav.forward_m": 0.25,  # l.828 forward step
    "nav.turn_deg": 30.0,  # l.829 turn angle
    "nav.max_steps": 500,  # l.830 max steps per subtask
    "nav.success_distance_m": 1.0,  # l.831 success distance
    "nav.detector_interval_steps": 3,  # l.832 detector call interval
    "occupancy.vision_range_cells": 100,  # l.833 vision range
    "nav.frontier_spacing_m": 1.5,  # l.834 frontier spacing
    # tab:hp-vlm
    "vlm.model": "remyxai/SpaceOm",  # l.868 VLM identifier
    "vlm.max_tokens_classify": 8,  # l.871
    "vlm.max_tokens_generate": 512,  # l.872
    "scoring.gate_threshold": 0.5,  # l.873 is-worth gate threshold (tau_worth, l.1036)
    "projector.confidence_threshold": 0.30,  # l.876 GoalProjector confidence threshold
    "projector.decay_rate": 0.6,  # l.877 GoalProjector decay rate
    "projector.map_threshold": 0.5,  # l.878 GoalProjector map threshold
    "stop_gate.max_stop_distance_m": 3.0,  # l.879 DistGate max STOP distance (l.1069)
    # tab:hp-fmm
    "fmm.step_size_cells": 5,  # l.893 step size
    "fmm.stop_threshold_cells": 3,  # l.894 stop threshold (< 3 cells)
    # app:realworld, the values the simulator shares with the robot
    "nav.stop_distance_m": 1.0,  # l.1370-1371 stop distance identical to the simulator success radius
    "vlm.timeout_s": 20.0,  # l.1376-1377 20 s HTTP timeout
    # Algorithm 1 (app:algo) and the rules around it
    "vlm.stages": "caption,gate,frontier,select",  # l.1049 caption -> is-worth gate -> frontier softmax
    "scoring.gate_veto": "all",  # l.1052 Perception_PR < tau_worth sets p_VLM(.) <- 0, every frontier
    "scoring.p_vlm_scale": "raw",  # l.1056-1057 s = (1 - w) p_VLM + w U~, only U~ min-max normalised
    "scoring.distance_weight": 0.0,  # l.1056 the blend has no distance term
    "scoring.per_metre_m": 0.0,  # l.1056 ... nor a cost per metre
    "decision.policy": "anygoal",  # l.1054-1064 blend, separation penalty, hysteresis
    "decision.revisit": False,  # l.1046-1047 frontiers from the explored boundary only: no revisit tours
    "memory.enabled": False,  # l.1038-1043 a goal is found by detection and the BVM only: no object memory
    "vlm.confirm_stops": False,  # l.1068-1070 DistGate alone decides a STOP ("otherwise emit STOP")
    "stop_gate.reject_low_match": False,  # l.1068-1070 DistGate checks the projection distance only
    "stop_gate.require_projection": False,  # l.1252-1254 accepts a STOP, no projection
    "stop_gate.rejected_action": "forward",  # l.1264, l.1272 a rejected STOP becomes action 1, forward
    "verify.enabled": False,  # l.1068-1070 one projection within 3 m suffices: no multi-view verification
    "decision.fallback_after": 1.0,  # l.1068-1070 only GoalProjector candidates are stopped at
    "decision.look_around_steps": 0,  # l.1045-1066 every step plans to a frontier: no turn in place first
}


def _get(cfg: dict, key: str):
    sec, name = key.split(".")
    return cfg[sec][name]


@pytest.mark.parametrize(("key", "value"), sorted(PAPER.items()))
def test_sim_goat_paper_carries_the_papers_value(key, value):
    assert _get(to_dict(load_profile("sim_goat_paper")), key) == value


def test_derived_constants_are_the_papers():
    cfg = load_profile("sim_goat_paper")
    assert 1.0 / cfg.map.resolution_m == pytest.approx(20.0)  # l.787 pixels per metre
    # l.895 traversible dilation 7 x 7 MORPH_RECT: null kernel -> 2 round(0.17 m / 0.05 m) + 1
    assert cfg.fmm.dilation_kernel_cells is None
    assert 2 * dilation_radius_cells(cfg.nav.robot_radius_m, cfg.map.resolution_m) + 1 == 7
    # The paper waits for every answer (Algorithm 1 step 5, l.1048-1053): the budget covers the chain's P90
    # latencies (tab:vlmlat l.1314-1317: 1.15 + 0.16 + 0.25 + 0.38 s): none of its answers is dropped.
    assert cfg.vlm.decision_budget_s >= 1.15 + 0.16 + 0.25 + 0.38


def test_the_papers_distgate_on_the_profile():
    """l.1252-1254: no projection -> STOP accepted; l.1068-1070: beyond 3.0 m -> rejected; a low match
    does not matter."""
    gate = load_profile("sim_goat_paper").stop_gate
    assert check_stop(None, gate).reason == "no_projection_allowed"
    assert check_stop(3.0, gate, match_score=0.1, min_match=0.5).reason == "ok"
    assert check_stop(3.01, gate).reason == "too_far"
    ours = load_profile("sim_goat").stop_gate  # the additions stay on in sim_goat
    assert check_stop(None, ours).reason == "no_projection"
    assert check_stop(3.0, ours, match_score=0.1, min_match=0.5).reason == "low_match"


REMOVED = (
    "perception.sam3_min_confidence",
    "perception.gdino_box_threshold",
    "perception.gdino_text_threshold",
    "perception.yolo_coco_confidence",
    "perception.yolo_text_confidence",
    "vlm.blip2_itm_threshold",
)


@pytest.mark.parametrize("key", REMOVED)
def test_unread_appendix_keys_are_gone_and_refused_by_name(key, tmp_path):
    sec, name = key.split(".")
    assert name not in to_dict(EdgeConfig())[sec]
    assert key in RENAMED_KEYS
    path = tmp_path / "old.yaml"
    path.write_text(f"extends: sim_goat\n{sec}:\n  {name}: 0.3\n")
    with pytest.raises(ConfigError) as err:
        load_file(path)
    assert str(err.value).startswith(f"config error: {key} (in {path}) was removed: ")


def test_oracle_backend_is_refused_with_its_new_name(tmp_path):
    path = tmp_path / "old.yaml"
    path.write_text("extends: sim_goat\nperception:\n  backend: oracle\n")
    with pytest.raises(ConfigError) as err:
        load_file(path)
    msg = f"config error: perception.backend = 'oracle' (in {path}) was renamed: write 'sim'"
    assert str(err.value) == msg
    assert load_profile("sim_goat").perception.backend == "sim"


def test_a_recording_made_before_the_removal_still_loads():
    """A recording carries its full config: the unread keys and the old backend name change no replayed
    action, so they are dropped / renamed there; a removed key that did change behaviour still fails."""
    cfg = load_profile("sim_goat")
    old = to_dict(cfg)
    old["perception"].update(backend="oracle", sam3_min_confidence=0.3, gdino_box_threshold=0.35)
    old["perception"].update(gdino_text_threshold=0.25, yolo_coco_confidence=0.55, yolo_text_confidence=0.55)
    old["vlm"]["blip2_itm_threshold"] = 0.3
    assert load_recorded(old, "rec") == cfg
    old["map"]["size_cells"] = 480
    with pytest.raises(ConfigError, match=r"^config error: map.size_cells \(in rec\) was removed"):
        load_recorded(old, "rec")
