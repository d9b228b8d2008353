"""The ONNX perception end to end on test graphs with the real signatures: vocabulary at run time,
boxes -> SAM masks at frame size, CLIP match scores and relevance, goal embeddings, bad input."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from helpers import make_cfg
from perception_fixtures import ANCHOR_BOXES, build_model_set, frame_box, overrides

from edge.decision.goals import Goal
from edge.perception import InputError, PerceptionInput, build_perception
from edge.perception.onnx_perception import load_goal_image, ramp

H, W = 240, 424


@pytest.fixture(scope="module")
def manifest(tmp_path_factory):
    return build_model_set(tmp_path_factory.mktemp("graphs"))


@pytest.fixture(scope="module")
def perception(manifest):
    return build_perception(make_cfg("go1", **overrides(**{"onnx.warmup_runs": 1})), manifest)


def frame(rgb=None, depth=None):
    rgb = np.full((H, W, 3), 128, np.uint8) if rgb is None else rgb
    depth = np.full((H, W), 2.0, np.float32) if depth is None else depth
    return PerceptionInput(rgb, depth, 0.0)


def box_mask(box) -> np.ndarray:
    """Frame pixels whose centres lie inside ``box`` (what the test SAM decoder returns)."""
    x1, y1, x2, y2 = box
    cols, rows = np.arange(W) + 0.5, np.arange(H) + 0.5
    return ((cols >= x1) & (cols <= x2))[None, :] & ((rows >= y1) & (rows <= y2))[:, None]


def test_object_goal_masks_at_frame_size_aligned_with_the_boxes(perception):
    goal = perception.prepare_goal(Goal("object", "chair"))
    out = perception.perceive(frame(), goal, detect=True)
    assert [d.label for d in out.goal_detections] == ["chair", "chair"]
    assert [d.label for d in out.object_detections] == ["sofa"]  # the lamp's 6 px box is under 100 px
    for det in out.goal_detections + out.object_detections:
        k = next(k for k in range(len(ANCHOR_BOXES)) if np.allclose(det.box, frame_box(k), atol=1e-3))
        assert det.mask.shape == (H, W) and det.mask.dtype == bool
        # the mask is the box, mapped back through the letterbox and SAM's 1024 frame (<= 1 px rim)
        assert (det.mask ^ box_mask(frame_box(k))).sum() <= 2 * (det.mask.shape[0] + det.mask.shape[1])
        assert det.confidence == pytest.approx(1 / (1 + np.exp(-20 * 0.3)), abs=1e-4)
        assert det.match_score is None  # object goals: any instance will do
        assert det.embedding.shape == (512,) and np.linalg.norm(det.embedding) == pytest.approx(1, abs=1e-5)
    assert 0.0 <= out.relevance <= 1.0
    assert {"yolo_ms", "sam_encoder_ms", "sam_decoder_ms", "clip_crops_ms", "total_ms"} <= set(out.timings_ms)


def test_masks_align_exactly_in_the_frame(perception):
    goal = perception.prepare_goal(Goal("object", "chair"))
    det = perception.perceive(frame(), goal, True).goal_detections[0]
    # frame_box(0) = (169.6, 78.2, 254.4, 163.0): pixel centres inside it
    rows, cols = np.nonzero(det.mask)
    assert (cols.min(), cols.max(), rows.min(), rows.max()) == (170, 253, 78, 162)


def test_vocabulary_is_chosen_at_run_time(perception):
    sofa = perception.prepare_goal(Goal("object", "sofa"))
    out = perception.perceive(frame(), sofa, True)
    assert [d.label for d in out.goal_detections] == ["sofa"]
    assert out.object_detections == ()  # "chair" is not in the vocabulary (sofa, lamp) any more
    assert perception.yolo._active_names == ("sofa", "lamp")  # the goal is not repeated
    unknown = perception.prepare_goal(Goal("object", "bathtub"))  # no anchor answers to it
    out = perception.perceive(frame(), unknown, True)
    assert out.goal_detections == ()


def test_goal_embedding_is_filled_and_cached(perception):
    g = perception.prepare_goal(Goal("object", "chair"))
    assert g.embedding is not None and len(g.embedding) == 512
    calls = len(perception.clip._text_cache)
    perception.prepare_goal(Goal("object", "chair"))
    assert len(perception.clip._text_cache) == calls  # cached per text, no second text pass
    d = perception.prepare_goal(Goal("description", "chair", text="the chair by the window"))
    assert not np.allclose(d.embedding, g.embedding)


def test_no_detection_frame_keeps_relevance(perception):
    goal = perception.prepare_goal(Goal("object", "chair"))
    out = perception.perceive(frame(), goal, detect=False)
    assert out.goal_detections is None and out.object_detections == ()
    assert out.relevance is not None


def _colour_frame() -> np.ndarray:
    rgb = np.full((H, W, 3), 90, np.uint8)
    for k, colour in ((0, (230, 20, 20)), (2, (20, 20, 230))):  # chair 0 red, chair 2 blue
        x1, y1, x2, y2 = (round(v) for v in frame_box(k))
        rgb[max(0, y1 - 12) : y2 + 12, max(0, x1 - 12) : x2 + 12] = colour
    return rgb


def test_image_goal_match_scores_pick_the_right_instance(perception):
    photo = np.zeros((120, 160, 3), np.uint8)
    photo[...] = (230, 20, 20)  # the goal: the red chair
    goal = perception.prepare_goal(Goal("image", "chair", image=photo))
    out = perception.perceive(frame(_colour_frame()), goal, True)
    assert len(out.goal_detections) == 1  # the blue chair scores under match_threshold and is dropped
    det = out.goal_detections[0]
    assert np.allclose(det.box, frame_box(0), atol=1e-3)
    assert det.match_score == pytest.approx(1.0, abs=0.02)
    emb = np.asarray(goal.embedding)
    assert det.match_score == pytest.approx(ramp(float(det.embedding @ emb), (0.60, 0.90)))


def test_image_goal_relevance_follows_the_view(perception):
    photo = np.full((120, 160, 3), (230, 20, 20), np.uint8)
    goal = perception.prepare_goal(Goal("image", "chair", image=photo))
    red = perception.perceive(frame(np.full((H, W, 3), (230, 20, 20), np.uint8)), goal, False).relevance
    blue = perception.perceive(frame(np.full((H, W, 3), (20, 20, 230), np.uint8)), goal, False).relevance
    assert red == pytest.approx(1.0) and blue == pytest.approx(0.0)


def test_description_goal_ranks_candidates_by_text_match(manifest):
    cfg = make_cfg("go1", **overrides(**{"perception.match_threshold": 0.0}))
    p = build_perception(cfg, manifest)
    goal = p.prepare_goal(Goal("description", "chair", text="a red chair near the window"))
    out = p.perceive(frame(_colour_frame()), goal, True)
    scores = [d.match_score for d in out.goal_detections]
    assert len(scores) == 2 and scores == sorted(scores, reverse=True)
    text = np.asarray(goal.embedding)
    for d in out.goal_detections:
        assert d.match_score == pytest.approx(ramp(float(d.embedding @ text), cfg.perception.match_text_cos))


def test_relevance_off_and_calibration_by_hand(manifest):
    p = build_perception(make_cfg("go1", **overrides(**{"perception.relevance": False})), manifest)
    goal = p.prepare_goal(Goal("object", "chair"))
    assert p.perceive(frame(), goal, False).relevance is None
    assert ramp(0.225, (0.15, 0.30)) == pytest.approx(0.5)
    assert ramp(0.10, (0.15, 0.30)) == 0.0 and ramp(0.9, (0.15, 0.30)) == 1.0
    assert ramp(0.5, (0.5, 0.5)) == 1.0 and ramp(0.49, (0.5, 0.5)) == 0.0


def test_max_detections_caps_sam_and_clip_work(manifest):
    p = build_perception(make_cfg("go1", **overrides(**{"perception.max_detections": 1})), manifest)
    out = p.perceive(frame(), p.prepare_goal(Goal("object", "chair")), True)
    assert len(out.goal_detections) == 1 and out.object_detections == ()  # the goal's boxes come first


# --- bad input ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("rgb", "depth", "field"),
    [
        (np.zeros((H, W, 3), np.float32), None, "frame.rgb"),
        (np.zeros((H, W), np.uint8), None, "frame.rgb"),
        (np.zeros((H + 2, W, 3), np.uint8), None, "frame.rgb"),
        (None, np.zeros((H, W), np.float64), "frame.depth"),
        (None, np.zeros((H, W - 4), np.float32), "frame.depth"),
    ],
)
def test_frames_of_the_wrong_shape_or_dtype_are_named(perception, rgb, depth, field):
    goal = perception.prepare_goal(Goal("object", "chair"))
    f = frame(rgb, depth)
    with pytest.raises(InputError) as err:
        perception.perceive(f, goal, True)
    assert str(err.value).startswith(field) and "\n" not in str(err.value)


def test_missing_rgb_is_named(perception):
    goal = perception.prepare_goal(Goal("object", "chair"))
    with pytest.raises(InputError, match=r"^frame\.rgb: missing"):
        perception.perceive(PerceptionInput(None, np.zeros((H, W), np.float32), 0.0), goal, True)


def test_vocabulary_larger_than_the_slots(tmp_path, manifest):
    names = ",".join(f"thing{i}" for i in range(8))  # goal + 8 > 8 slots
    padded = build_model_set(tmp_path / "padded", slots=8)  # a fixed-N file, stated as padded
    p = build_perception(make_cfg("go1", **overrides(**{"perception.vocabulary": names})), padded)
    with pytest.raises(InputError, match=r"^vocabulary: 9 names exceed the 8 text slots of yolo_world\.onnx"):
        p.prepare_goal(Goal("object", "chair"))
    cfg = make_cfg("go1", **overrides(**{"perception.vocabulary": names, "perception.max_text_slots": 8}))
    p = build_perception(cfg, manifest)  # a dynamic-N file: bounded by the config
    with pytest.raises(
        InputError, match=r"^vocabulary: 9 names exceed the 8 text slots of perception\.max_text_slots"
    ):
        p.prepare_goal(Goal("object", "chair"))


def test_empty_vocabulary(perception):
    with pytest.raises(InputError, match=r"^vocabulary: empty"):
        perception.yolo.set_vocabulary([], None)


def test_unreadable_goal_image(tmp_path, perception):
    bad = tmp_path / "goal.jpg"
    bad.write_text("not a picture")
    with pytest.raises(InputError, match=rf"^{bad}: unreadable goal image"):
        load_goal_image(str(bad))
    with pytest.raises(InputError, match="unreadable goal image"):
        perception.prepare_goal(Goal("image", "chair", image=str(tmp_path / "missing.png")))
    with pytest.raises(InputError, match=r"^goal\.image: expected an \(H, W, 3\) uint8"):
        perception.prepare_goal(Goal("image", "chair", image=np.zeros((50, 50), np.float32)))


def test_goal_image_from_a_file(tmp_path, perception):
    import cv2

    path = tmp_path / "red.png"
    cv2.imwrite(str(path), np.full((60, 80, 3), (20, 20, 230), np.uint8))  # BGR on disk: red
    g = perception.prepare_goal(Goal("image", "chair", image=str(path)))
    red = perception.prepare_goal(Goal("image", "chair", image=np.full((60, 80, 3), (230, 20, 20), np.uint8)))
    assert np.allclose(g.embedding, red.embedding, atol=1e-5)


def test_describe_names_the_models(perception):
    d = perception.describe()
    assert d["name"] == "ONNX" and "YOLO-World@320" in d["summary"] and "weights: TEST GRAPHS" in d["summary"]
    assert set(d["models"]) == {"yolo_world", "sam_encoder", "sam_decoder", "clip_image", "clip_text"}
    assert all(len(m["sha256"]) == 64 for m in d["models"].values())


def test_goal_is_prepared_on_first_frame_when_the_caller_forgot(manifest):
    p = build_perception(make_cfg("go1", **overrides()), manifest)
    out = p.perceive(frame(), Goal("object", "sofa"), True)
    assert [d.label for d in out.goal_detections] == ["sofa"]
    assert dataclasses.is_dataclass(out)


def test_fixed_vocabulary_export_on_a_real_detector(manifest, tmp_path):
    """A plain Ultralytics export (images only, names in its metadata) through the whole pipeline:
    nudenet's trained 320n.onnx finds the boots in darknet's person.jpg; its SAM mask (the test
    decoder's box) lands on them."""
    import shutil

    import yaml
    from perception_fixtures import NUDENET, photo, require

    from edge.perception.manifest import describe_file

    shutil.copytree(manifest.parent, tmp_path / "m")
    shutil.copy(require(NUDENET, "nudenet 3.4.2 320n.onnx"), tmp_path / "m" / "yolo_world.onnx")
    path = tmp_path / "m" / "manifest.yaml"
    doc = yaml.safe_load(path.read_text())
    doc["models"]["yolo_world"] = describe_file(
        "yolo_world",
        tmp_path / "m" / "yolo_world.onnx",
        tmp_path / "m",
        {"pad_value": 114},
        kind="fixed_vocab",
    )
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    rgb = photo("person.jpg")
    cfg = make_cfg(
        "go1",
        **overrides(
            **{
                "camera.width": 640,
                "camera.height": 424,
                "perception.input_size": 640,
                "perception.yolo_confidence": 0.25,
                "perception.vocabulary": "face_female,chair",  # chair is not a class: dropped
            }
        ),
    )
    p = build_perception(cfg, path)
    assert len(p.yolo.names) == 18 and p.yolo.names[9] == "feet_covered"
    goal = p.prepare_goal(Goal("object", "FEET_COVERED"))
    assert p.yolo._active_names == ("feet_covered", "face_female")
    out = p.perceive(PerceptionInput(rgb, np.full(rgb.shape[:2], 3.0, np.float32), 0.0), goal, True)
    (boots,) = out.goal_detections
    x1, y1, x2, y2 = boots.box
    assert 195 <= x1 < x2 <= 280 and 315 <= y1 < y2 <= 390
    rows, cols = np.nonzero(boots.mask)
    assert cols.min() >= 195 and cols.max() <= 280 and rows.min() >= 315 and rows.max() <= 390
    with pytest.raises(InputError, match=r"^vocabulary: chair not among the 18 classes"):
        p.prepare_goal(Goal("object", "chair"))
