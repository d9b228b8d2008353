"""Config: every paper constant has a key and its default; profiles; each kind of mistake fails clearly."""

from __future__ import annotations

import subprocess
import sys

import pytest
import yaml

from edge.cli import main
from edge.config.loader import ConfigError, apply_overrides, load, load_file, load_profile, to_dict
from edge.config.schema import EdgeConfig

# (key, value) straight from the paper's appendix tables (simulation / released code).
PAPER_DEFAULTS = [
    ("bvm.beta", 1.7),
    ("scoring.w", 0.5),
    ("map.resolution_m", 0.05),
    ("bvm.mu0", 0.5),
    ("bvm.var0", 0.5),
    ("bvm.min_confidence", 0.25),
    ("bvm.update_radius_px", 10),
    ("allocator.separation_px", 100),
    ("allocator.separation_penalty", 0.6),
    ("allocator.hysteresis", 1.5),
    ("allocator.reidentify_radius_px", 30),
    ("allocator.reeval_interval_steps", 25),
    ("camera.hfov_deg", 42.0),
    ("camera.width", 360),
    ("camera.height", 640),
    ("camera.height_m", 1.31),
    ("nav.forward_m", 0.25),
    ("nav.turn_deg", 30.0),
    ("nav.max_steps", 500),
    ("nav.success_distance_m", 1.0),
    ("nav.detector_interval_steps", 3),
    ("occupancy.vision_range_cells", 100),
    ("nav.frontier_spacing_m", 1.5),
    ("vlm.model", "remyxai/SpaceOm"),
    ("vlm.max_tokens_classify", 8),
    ("vlm.max_tokens_generate", 512),
    ("scoring.gate_threshold", 0.5),
    ("projector.confidence_threshold", 0.30),
    ("projector.decay_rate", 0.6),
    ("projector.map_threshold", 0.5),
    ("stop_gate.max_stop_distance_m", 3.0),
    ("fmm.step_size_cells", 5),
    ("fmm.stop_threshold_cells", 3),
    # Constants only the real-world appendix gives.
    ("occupancy.l_occ", 0.7),
    ("occupancy.l_free", -0.2),
    ("occupancy.clip_min", -3.0),
    ("occupancy.clip_max", 3.5),
    ("occupancy.publish_threshold", 1.5),
    ("map.update_hz", 2.0),
    ("perception.yolo_confidence", 0.4),
    ("perception.yolo_iou", 0.5),
    ("perception.min_mask_area_px", 100),
    ("nav.stop_distance_m", 1.0),
    ("vlm.timeout_s", 20.0),
]

GO1 = [
    ("map.resolution_m", 0.05),
    ("map.tile_cells", 64),
    ("map.max_extent_m", 200.0),
    ("camera.width", 424),
    ("camera.height", 240),
    ("camera.depth_downsample", 2),
    ("map.update_hz", 2.0),
    ("perception.yolo_confidence", 0.4),
    ("perception.yolo_iou", 0.5),
    ("perception.min_mask_area_px", 100),
    ("nav.robot_radius_m", 0.32),
    ("nav.stop_distance_m", 1.0),
    ("nav.max_steps", 300),
    ("nav.max_wall_s", 600.0),
    ("scoring.gate_threshold", 0.60),
    ("scoring.gate_veto", "judged"),
    ("scoring.p_vlm_scale", "minmax"),
    ("vlm.timeout_s", 20.0),
    ("occupancy.publish_threshold", 1.5),
]

SIM_GOAT = [
    ("map.max_extent_m", 200.0),
    ("map.resolution_m", 0.05),
    ("camera.width", 360),
    ("camera.height", 640),
    ("camera.hfov_deg", 42.0),
    ("camera.height_m", 1.31),
    ("nav.forward_m", 0.25),
    ("nav.turn_deg", 30.0),
    ("nav.max_steps", 500),
    ("nav.success_distance_m", 1.0),
    ("scoring.gate_threshold", 0.50),
    ("scoring.gate_veto", "judged"),
    ("scoring.p_vlm_scale", "minmax"),
    ("nav.stop_distance_m", 0.6),
]


def test_sim_goat_paper_restores_the_papers_decision_rules():
    paper, sim = to_dict(load_profile("sim_goat_paper")), to_dict(load_profile("sim_goat"))
    assert paper["scoring"]["gate_veto"] == "all" and paper["nav"]["stop_distance_m"] == 1.0
    assert paper["scoring"]["p_vlm_scale"] == "raw" and paper["vlm"]["confirm_stops"] is False
    default = to_dict(EdgeConfig())  # the schema defaults are the paper's
    assert default["scoring"]["gate_veto"] == "all" and default["scoring"]["p_vlm_scale"] == "raw"
    assert default["vlm"]["confirm_stops"] is False
    changed = {(s, k) for s in sim for k in sim[s] if sim[s][k] != paper[s][k]}
    assert changed == {
        ("scoring", "gate_veto"),
        ("scoring", "p_vlm_scale"),
        ("nav", "stop_distance_m"),
        ("vlm", "confirm_stops"),
        ("stop_gate", "require_projection"),
        ("stop_gate", "rejected_action"),
        ("stop_gate", "reject_low_match"),
        ("memory", "enabled"),
        ("decision", "revisit"),
        ("verify", "enabled"),
    }


def _get(cfg_dict: dict, key: str):
    sec, name = key.split(".")
    return cfg_dict[sec][name]


@pytest.mark.parametrize(("key", "value"), PAPER_DEFAULTS)
def test_defaults_carry_the_paper_constants(key, value):
    assert _get(to_dict(EdgeConfig()), key) == value


@pytest.mark.parametrize(("key", "value"), GO1)
def test_go1_profile(key, value):
    assert _get(to_dict(load_profile("go1")), key) == value


@pytest.mark.parametrize(("key", "value"), SIM_GOAT)
def test_sim_goat_profile(key, value):
    assert _get(to_dict(load_profile("sim_goat")), key) == value


def test_go1_vlm_budget_fits_the_control_loop():
    cfg = load_profile("go1")
    assert cfg.vlm.decision_budget_s < 1.0 / cfg.map.update_hz


def test_every_field_documents_itself():
    import dataclasses

    for sec in dataclasses.fields(EdgeConfig):
        for f in dataclasses.fields(getattr(EdgeConfig(), sec.name)):
            assert f.metadata.get("doc"), f"{sec.name}.{f.name} has no doc"


@pytest.mark.parametrize(
    ("body", "expected"),
    [
        ("bvm:\n  beta: -1\n", "config error: bvm.beta = -1 (in {p}): expected a number in [0, 100]"),
        ("scoring:\n  w: 1.5\n", "config error: scoring.w = 1.5 (in {p}): expected a number in [0, 1]"),
        (
            "map:\n  tile_cells: 64.5\n",
            "config error: map.tile_cells = 64.5 (in {p}): expected an integer in [8, 1024]",
        ),
        (
            "map:\n  tile_cells: '64'\n",
            "config error: map.tile_cells = '64' (in {p}): expected an integer in [8, 1024]",
        ),
        (
            "map:\n  size_cells: 240\n",
            "config error: map.size_cells (in {p}) was removed: the map grows with the explored area and"
            " has no fixed window; set map.max_extent_m (the hard limit, metres) and map.tile_cells"
            " (the allocation unit) instead",
        ),
        (
            "stop_gate:\n  require_projection: 1\n",
            "config error: stop_gate.require_projection = 1 (in {p}): expected a boolean (true/false)",
        ),
        (
            "occupancy:\n  l_occ: 0\n",
            "config error: occupancy.l_occ = 0 (in {p}): expected a number in (0, 10]",
        ),
        (
            "perception:\n  backend: sam9\n",
            "config error: perception.backend = 'sam9' (in {p}): expected one of 'onnx', 'sim', 'none'",
        ),
        (
            "perception:\n  backend: oracle\n",
            "config error: perception.backend = 'oracle' (in {p}) was renamed: write 'sim'",
        ),
        (
            "perception:\n  gdino_box_threshold: 0.35\n",
            "config error: perception.gdino_box_threshold (in {p}) was removed: no GroundingDINO runs here"
            " (the onboard detector is YOLO-World)",
        ),
        (
            "vlm:\n  blip2_itm_threshold: 0.3\n",
            "config error: vlm.blip2_itm_threshold (in {p}) was removed: no BLIP2 fallback runs here; image"
            " and description goals use perception.match_threshold",
        ),
        (
            "map:\n  origin_xy: [-6.0, -6.0]\n",
            "config error: map.origin_xy (in {p}) was removed: cells are indexed from the map-frame"
            " origin, which never moves; the hard limit map.max_extent_m is a square centred on it",
        ),
        (
            "nav:\n  max_wall_s: 0\n",
            "config error: nav.max_wall_s = 0 (in {p}): expected a number >= 1, or .inf or null for no limit",
        ),
        ("bvm:\n  betta: 1.7\n", "config error: unknown key 'bvm.betta' (in {p}); did you mean 'bvm.beta'?"),
        (
            "vlm:\n  confirm_threshold: 1.5\n",
            "config error: vlm.confirm_threshold = 1.5 (in {p}): expected a number in [0, 1]",
        ),
        (
            "vlm:\n  confirm_prior: [.nan, 0, 0, 0, 1]\n",
            "config error: vlm.confirm_prior = [nan, 0, 0, 0, 1] (in {p}): expected a list of 5 numbers, each"
            " finite and in [-100, 100]",
        ),
        (
            "vlm:\n  confirm_prior: [0, 0, 0, 1000]\n",
            "config error: vlm.confirm_prior = [0, 0, 0, 1000] (in {p}): expected a list of 5 numbers, each"
            " finite and in [-100, 100]",
        ),
        (
            "bvm:\n  hysteresis: 1.5\n",
            "config error: unknown key 'bvm.hysteresis' (in {p}); did you mean 'allocator.hysteresis'?",
        ),
        (
            "alocator:\n  hysteresis: 2\n",
            "config error: unknown section 'alocator' (in {p}); did you mean 'allocator'?",
        ),
        ("bvm: 3\n", "config error: bvm = 3 (in {p}): expected a mapping of keys"),
        ("- 1\n- 2\n", "config error: top level (in {p}): expected a mapping of sections"),
        (
            "occupancy:\n  obstacle_min_height_m: 2.0\n  obstacle_max_height_m: 1.0\n",
            "config error: occupancy.obstacle_min_height_m = 2.0 (in {p}): expected a number < "
            "occupancy.obstacle_max_height_m (1)",
        ),
        (
            "occupancy:\n  publish_threshold: 4.0\n",
            "config error: occupancy.publish_threshold = 4.0 (in {p}): "
            "expected a number <= occupancy.clip_max (3.5)",
        ),
        (
            "fmm:\n  dilation_kernel_cells: 6\n",
            "config error: fmm.dilation_kernel_cells = 6 (in {p}): expected an odd integer or null",
        ),
        (
            "extends: go2\n",
            "config error: unknown profile 'go2': expected one of go1, go1_cpu, sim_goat, sim_goat_paper;"
            " did you mean 'go1'?",
        ),
        ("extends: 3\n", "config error: extends = 3 (in {p}): expected a profile name"),
    ],
)
def test_each_mistake_names_key_value_and_allowed(tmp_path, body, expected):
    path = tmp_path / "bad.yaml"
    path.write_text(body)
    with pytest.raises(ConfigError) as exc:
        load_file(path)
    assert str(exc.value) == expected.format(p=path)


def test_yaml_syntax_error_names_file_and_line(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("bvm:\n  beta: [1.7\nscoring: {}\n")
    with pytest.raises(ConfigError) as exc:
        load_file(path)
    msg = str(exc.value)
    assert msg.startswith(f"config error: {path} line ")
    assert "\n" not in msg


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_file(tmp_path / "nope.yaml")


def test_extends_a_profile_then_overrides(tmp_path):
    path = tmp_path / "field.yaml"
    path.write_text("extends: go1\nscoring:\n  gate_threshold: 0.7\n")
    cfg = load_file(path)
    assert cfg.scoring.gate_threshold == 0.7
    assert cfg.map.tile_cells == 64 and cfg.occupancy.obstacle_max_height_m == 0.70  # from go1
    assert cfg.occupancy.l_occ == 0.7  # from the defaults


def test_empty_file_is_the_defaults(tmp_path):
    path = tmp_path / "empty.yaml"
    path.write_text("")
    assert load_file(path) == EdgeConfig()


def test_overrides_do_not_mutate_the_base():
    base = load_profile("go1")
    changed = apply_overrides(base, {"bvm": {"beta": 2.0}})
    assert base.bvm.beta == 1.7 and changed.bvm.beta == 2.0


def test_int_accepted_for_float_and_canonicalised():
    cfg = apply_overrides(EdgeConfig(), {"bvm": {"beta": 2}, "map": {"max_extent_m": 80}})
    assert isinstance(cfg.bvm.beta, float) and isinstance(cfg.map.max_extent_m, float)


def test_cli_show_round_trips_through_check(tmp_path, capsys):
    assert main(["config", "show", "go1"]) == 0
    shown = capsys.readouterr().out
    assert yaml.safe_load(shown)["map"]["max_extent_m"] == 200.0
    path = tmp_path / "shown.yaml"
    path.write_text(shown)
    assert main(["config", "check", str(path)]) == 0
    assert load(str(path)) == load_profile("go1")


def test_cli_bad_config_exits_2_with_one_line(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("allocator:\n  hysteresis: 0.5\n")
    proc = subprocess.run(
        [sys.executable, "-m", "edge", "config", "check", str(path)], capture_output=True, text=True
    )
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert (
        proc.stderr
        == f"config error: allocator.hysteresis = 0.5 (in {path}): expected a number in [1, 100]\n"
    )


def test_cli_unknown_profile_exits_2(capsys):
    assert main(["config", "show", "sim_goatt"]) == 2
    assert "did you mean 'sim_goat'?" in capsys.readouterr().err


# One row per cross-key constraint (check_consistency): the YAML that breaks it and the exact line.
CROSS_KEY = [
    (
        "occupancy:\n  clip_min: 0.0\n",
        "occupancy.clip_min = 0.0 (in {p}): expected a number < 0 (the unknown prior)",
    ),
    (
        "occupancy:\n  clip_max: 1.0\n",  # the default publish threshold 1.5 no longer fits
        "occupancy.publish_threshold = 1.5 (in {p}): expected a number <= occupancy.clip_max (1)",
    ),
    (
        "occupancy:\n  occupied_threshold: 3.6\n",
        "occupancy.occupied_threshold = 3.6 (in {p}): expected a number in (0, occupancy.clip_max (3.5)]: "
        "at 0 every unknown cell is an obstacle",
    ),
    (
        "occupancy:\n  occupied_threshold: 0\n",
        "occupancy.occupied_threshold = 0.0 (in {p}): expected a number in (0, occupancy.clip_max (3.5)]: "
        "at 0 every unknown cell is an obstacle",
    ),
    (
        "occupancy:\n  obstacle_min_height_m: 1.5\n",  # equal to the max: an empty band
        "occupancy.obstacle_min_height_m = 1.5 (in {p}): expected a number < "
        "occupancy.obstacle_max_height_m (1.5)",
    ),
    (
        "camera:\n  min_depth_m: 5.0\n",
        "camera.min_depth_m = 5.0 (in {p}): expected a number < camera.max_depth_m (5)",
    ),
    (
        "camera:\n  width: 12\n  height: 10\n  depth_downsample: 11\n",
        "camera.depth_downsample = 11 (in {p}): expected an integer no larger than the image (10)",
    ),
    (
        "camera:\n  fx: 200\n  cx: 361\n",
        "camera.cx = 361.0 (in {p}): expected a number in [0, 360] or null",
    ),
    (
        "camera:\n  fx: 200\n  cy: 640.5\n",
        "camera.cy = 640.5 (in {p}): expected a number in [0, 640] or null",
    ),
    ("camera:\n  fy: 200\n", "camera.fy = 200.0 (in {p}): expected null while camera.fx is null"),
    ("camera:\n  cx: 180\n", "camera.cx = 180.0 (in {p}): expected null while camera.fx is null"),
    ("camera:\n  cy: 320\n", "camera.cy = 320.0 (in {p}): expected null while camera.fx is null"),
    (
        "projector:\n  max_distance_m: 0.1\n",
        "projector.max_distance_m = 0.1 (in {p}): expected a number > camera.min_depth_m (0.1)",
    ),
    (
        "nav:\n  collision_threshold_m: 0.25\n",
        "nav.collision_threshold_m = 0.25 (in {p}): expected a number < nav.forward_m (0.25)",
    ),
    (
        "nav:\n  stop_distance_m: 3.5\n",
        "stop_gate.max_stop_distance_m = 3.0 (in {p}): expected a number >= nav.stop_distance_m (3.5)",
    ),
    (
        "scoring:\n  per_metre_m: 3\n  distance_weight: 0.5\n",
        "scoring.per_metre_m = 3.0 (in {p}): expected 0 while scoring.distance_weight is set (0.5):"
        " use one of the two",
    ),
    (
        "fmm:\n  dilation_kernel_cells: 4\n",
        "fmm.dilation_kernel_cells = 4 (in {p}): expected an odd integer or null",
    ),
]


def _load_error(tmp_path, body: str) -> tuple[str, object]:
    """(the ConfigError's line, the file) for a YAML body that must be refused."""
    path = tmp_path / "bad.yaml"
    path.write_text(body)
    with pytest.raises(ConfigError) as exc:
        load_file(path)
    return str(exc.value), path


@pytest.mark.parametrize(("body", "expected"), CROSS_KEY)
def test_each_cross_key_constraint(tmp_path, body, expected):
    message, path = _load_error(tmp_path, body)
    assert message == "config error: " + expected.format(p=path)


@pytest.mark.parametrize(
    "body",
    [
        "camera:\n  fx: 200\n  fy: 210\n  cx: 360\n  cy: 0\n",  # the principal point on the image edge
        "occupancy:\n  clip_max: 1.5\n  occupied_threshold: 1.5\n",  # thresholds at the clip
        "occupancy:\n  obstacle_min_height_m: 1.49\n",
        "camera:\n  width: 12\n  height: 10\n  depth_downsample: 10\n",
        "projector:\n  max_distance_m: 0.11\n",
        "nav:\n  collision_threshold_m: 0.249\n",
        "nav:\n  stop_distance_m: 3.0\n",
        "fmm:\n  dilation_kernel_cells: 5\n",
    ],
)
def test_cross_key_boundaries_that_are_allowed(tmp_path, body):
    path = tmp_path / "ok.yaml"
    path.write_text(body)
    load_file(path)


def test_every_profile_satisfies_the_constraints():
    from edge.config.loader import check_consistency, profile_names

    for name in profile_names():
        check_consistency(load_profile(name))


@pytest.mark.parametrize(
    ("stages", "problem"),
    [
        ("gate,banana", "unknown banana"),
        ("caption,gate", "select missing"),
        ("select,gate,select", "select twice"),
        ("", "select missing"),
    ],
)
def test_vlm_stages_are_checked_at_load(tmp_path, stages, problem):
    message, path = _load_error(tmp_path, f"vlm:\n  stages: '{stages}'\n")
    assert message == (
        f"config error: vlm.stages = {stages!r} (in {path}): expected a comma-separated list of caption, "
        f"gate, frontier, select, each once, with select ({problem})"
    )


def test_vlm_stages_accept_any_order_and_spaces():
    cfg = apply_overrides(EdgeConfig(), {"vlm": {"stages": " select , gate "}})
    from edge.config.loader import parse_stages

    assert parse_stages(cfg.vlm.stages) == ["select", "gate"]


def test_the_judge_refuses_a_hand_built_config_the_same_way():
    import dataclasses

    from edge.vlm.judge import VLMJudge

    cfg = EdgeConfig()
    cfg = dataclasses.replace(cfg, vlm=dataclasses.replace(cfg.vlm, stages="gate,banana"))
    with pytest.raises(ConfigError, match=r"vlm.stages = 'gate,banana': expected .* \(unknown banana\)"):
        VLMJudge(cfg)


def test_inf_means_no_wall_clock_limit(tmp_path):
    path = tmp_path / "field.yaml"
    path.write_text("extends: go1\nnav:\n  max_wall_s: .inf\n")
    assert load_file(path).nav.max_wall_s is None  # the same as null: no limit
    assert load_profile("go1").nav.max_wall_s == 600.0


@pytest.mark.parametrize(
    ("body", "expected"),
    [
        (
            "nav:\n  max_wall_s: -.inf\n",
            "nav.max_wall_s = -inf (in {p}): expected a finite number >= 1, or .inf or null for no limit",
        ),
        (
            "nav:\n  max_wall_s: .nan\n",
            "nav.max_wall_s = nan (in {p}): expected a finite number >= 1, or .inf or null for no limit",
        ),
        ("bvm:\n  beta: .inf\n", "bvm.beta = inf (in {p}): expected a finite number in [0, 100]"),
        ("camera:\n  fx: .inf\n", "camera.fx = inf (in {p}): expected a finite number >= 1 or null"),
        (
            "nav:\n  max_steps: .inf\n",
            "nav.max_steps = inf (in {p}): expected a finite integer in [1, 100000]",
        ),
    ],
)
def test_infinity_elsewhere_is_refused_saying_so(tmp_path, body, expected):
    message, path = _load_error(tmp_path, body)
    assert message == "config error: " + expected.format(p=path)


# --- issue 22, point 7: what the run would refuse, refused at load ------------------------------


@pytest.mark.parametrize(
    ("name", "why"),
    [
        ("bad topic!", "character ' ' is not allowed"),
        ("/anygoal//goal", "must not contain '//'"),
        ("/anygoal/goal/", "must not end with '/'"),
        ("/1goal", "the part '1goal' must not start with a digit"),
        ("~goal", "'~' must be followed by '/'"),
        ("", "it is empty"),
    ],
)
def test_topic_names_follow_the_ros2_rules_at_load(tmp_path, name, why):
    from edge.cli import main

    f = tmp_path / "bad.yaml"
    f.write_text(yaml.safe_dump({"extends": "go1", "ros": {"goal_topic": name}}))
    with pytest.raises(ConfigError) as err:
        load(str(f))
    assert f"ros.goal_topic = {name!r}" in str(err.value) and why in str(err.value)
    assert main(["config", "check", str(f)]) == 2
    assert main(["service", "install", "--profile", str(f), "--dry-run"]) == 2


def test_valid_topic_names_pass():
    from edge.config.names import topic_name_problem

    for ok in ("/anygoal/goal", "goal", "~/goal", "~", "/robot_1/{node}/goal", "/a_b/C9"):
        assert topic_name_problem(ok) is None, ok


def test_unknown_realsense_filter_is_refused_at_load(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("extends: go1\nrealsense:\n  filters: spatial,foo\n")
    with pytest.raises(ConfigError, match=r"realsense.filters = 'spatial,foo'.*unknown filter 'foo'"):
        load(str(f))
    f.write_text("extends: go1\nrealsense:\n  filters: spatial,spatial\n")
    with pytest.raises(ConfigError, match="a filter is listed twice"):
        load(str(f))


def test_yaml_exponent_numbers_are_numbers(tmp_path):
    f = tmp_path / "num.yaml"
    f.write_text("extends: go1\nruntime:\n  checkpoint_interval_s: 1e3\nvlm:\n  timeout_s: 5E-1\n")
    assert yaml.safe_load(f.read_text())["runtime"]["checkpoint_interval_s"] == "1e3"  # PyYAML's reading
    cfg = load(str(f))
    assert cfg.runtime.checkpoint_interval_s == 1000.0 and cfg.vlm.timeout_s == 0.5
    f.write_text("extends: go1\nruntime:\n  goal_queue: 1e2\n")
    assert load(str(f)).runtime.goal_queue == 100
    f.write_text("extends: go1\nruntime:\n  goal_queue: ten\n")
    with pytest.raises(ConfigError, match=r"runtime\.goal_queue = 'ten'"):
        load(str(f))
