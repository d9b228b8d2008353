"""YOLO preprocessing and decoding: Ultralytics' letterbox, (cx, cy, w, h, scores) decoding and
class-wise NMS, by hand, against OpenCV's NMS, and on a real trained YOLOv8 file (nudenet 320n)."""

from __future__ import annotations

import ast

import cv2
import numpy as np
import onnxruntime as ort
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from perception_fixtures import NUDENET, photo, require

from edge.perception.decode import decode, nms
from edge.perception.preprocess import letterbox


def test_letterbox_of_the_d455_frame_by_hand():
    rgb = np.zeros((240, 424, 3), np.uint8)
    blob, lb = letterbox(rgb, 640)
    # gain = min(640/240, 640/424) = 1.5094; 424 -> 640, 240 -> 362; pad (640-362)/2 = 139 each side
    assert blob.shape == (1, 3, 640, 640) and blob.dtype == np.float32
    assert lb.gain == pytest.approx(640 / 424) and (lb.left, lb.top) == (0, 139)
    assert np.allclose(blob[0, :, :139], 114 / 255) and np.allclose(blob[0, :, 139 + 362 :], 114 / 255)
    assert np.allclose(blob[0, :, 139 : 139 + 362], 0.0)
    _, lb320 = letterbox(rgb, 320)
    # 240 * 320/424 = 181.13 -> 181; pad 139/2 = 69.5 -> top round(69.4) = 69, bottom round(69.6) = 70
    assert (lb320.left, lb320.top) == (0, 69)


def test_letterbox_keeps_rgb_order_and_scales_to_unit_range():
    rgb = np.zeros((64, 64, 3), np.uint8)
    rgb[..., 0] = 255  # red
    blob, _ = letterbox(rgb, 64)
    assert np.allclose(blob[0, 0], 1.0) and np.allclose(blob[0, 1:], 0.0)


@settings(max_examples=50, deadline=None)
@given(
    st.integers(8, 1500),
    st.integers(8, 1500),
    st.sampled_from([320, 640]),
    st.floats(0.05, 0.95),
    st.floats(0.05, 0.95),
)
def test_boxes_map_back_to_the_frame(w, h, size, fx, fy):
    _, lb = letterbox(np.zeros((h, w, 3), np.uint8), size)
    x, y = fx * w, fy * h
    inp = np.array([[x * lb.gain + lb.left, y * lb.gain + lb.top] * 2])
    back = lb.to_frame(inp, w, h)[0]
    assert back[0] == pytest.approx(x, abs=1e-6) and back[1] == pytest.approx(y, abs=1e-6)


def _output(rows: list[list[float]], nc: int) -> np.ndarray:
    """(1, 4 + nc, A) from per-anchor rows [cx, cy, w, h, s0, s1, ...]."""
    return np.asarray(rows, np.float32).T[None, : 4 + nc]


def test_decode_by_hand_classwise_nms_and_masked_slots():
    out = _output(
        [
            [50, 50, 20, 20, 0.90, 0.00, 0.99],  # class 0
            [52, 50, 20, 20, 0.80, 0.00, 0.00],  # class 0, IoU 0.82 with the first: suppressed
            [51, 50, 20, 20, 0.00, 0.70, 0.00],  # class 1 at the same place: kept (class-wise)
            [150, 150, 10, 10, 0.30, 0.00, 0.00],  # under the threshold
            [100, 20, 10, 10, 0.00, 0.00, 0.95],  # only the masked third slot fires: ignored
        ],
        nc=3,
    )
    boxes = decode(out, [0, 1], confidence=0.4, iou=0.5)
    assert boxes.classes.tolist() == [0, 1]
    assert boxes.scores.tolist() == pytest.approx([0.90, 0.70])
    assert boxes.xyxy[0].tolist() == pytest.approx([40, 40, 60, 60])
    # with the third slot active the first anchor's best class is 2, so the second (class 0) survives
    assert sorted(decode(out, [0, 1, 2], 0.4, 0.5).classes.tolist()) == [0, 1, 2, 2]


def test_decode_picks_among_active_classes_only():
    out = _output([[50, 50, 20, 20, 0.95, 0.60]], nc=2)
    boxes = decode(out, [1], 0.4, 0.5)
    assert boxes.classes.tolist() == [0] and boxes.scores.tolist() == pytest.approx(
        [0.60]
    )  # position in active


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 40), st.sampled_from([0.3, 0.5, 0.7]))
def test_nms_agrees_with_opencv(seed, n, iou):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, 100, (n, 2))
    wh = rng.uniform(5, 40, (n, 2))
    xyxy = np.concatenate([xy, xy + wh], axis=1)
    scores = rng.permutation(n).astype(np.float32) / n + 0.01  # distinct
    ours = nms(xyxy, scores, iou)
    theirs = cv2.dnn.NMSBoxes(
        [list(map(float, (*a, *b))) for a, b in zip(xy, wh, strict=True)], scores.tolist(), 0.0, iou
    )
    assert sorted(ours.tolist()) == sorted(np.asarray(theirs).reshape(-1).tolist())


@pytest.fixture(scope="module")
def nudenet():
    path = require(NUDENET, "nudenet 3.4.2 320n.onnx")
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    names = ast.literal_eval(sess.get_modelmeta().custom_metadata_map["names"])
    return sess, names


def _detect(sess, rgb, size, conf=0.25):
    blob, lb = letterbox(rgb, size)
    out = sess.run(None, {"images": blob})[0]
    boxes = decode(out, list(range(out.shape[1] - 4)), conf, 0.5)
    return boxes, lb.to_frame(boxes.xyxy, rgb.shape[1], rgb.shape[0]), out


# darknet's person.jpg (640 x 424): the hiker's boots stand at about x 205-270, y 325-385.
BOOTS = (195, 315, 280, 390)


@pytest.mark.parametrize("size", [640, 320])
def test_real_detector_finds_the_boots_in_person_jpg(nudenet, size):
    sess, names = nudenet
    rgb = photo("person.jpg")
    boxes, frame, _ = _detect(sess, rgb, size)
    feet = [i for i, c in enumerate(boxes.classes) if names[int(c)] == "FEET_COVERED"]
    assert len(feet) == 1  # one pair of boots, one box after NMS
    x1, y1, x2, y2 = frame[feet[0]]
    assert BOOTS[0] <= x1 < x2 <= BOOTS[2] and BOOTS[1] <= y1 < y2 <= BOOTS[3]


def _boots(sess, names, rgb):
    boxes, frame, _ = _detect(sess, rgb, 640)
    feet = [i for i, c in enumerate(boxes.classes) if names[int(c)] == "FEET_COVERED"]
    assert feet, "no FEET_COVERED box"
    return frame[max(feet, key=lambda i: boxes.scores[i])]


def test_real_detector_box_follows_crops_and_padding(nudenet):
    """Cropping the top 50 rows keeps the gain but moves the letterbox padding from 108 to 133
    rows: the boots' box must move up by exactly the crop. Padding the frame 200 px to the right
    changes the gain (1.0 -> 0.76): the box must stay where the boots are."""
    sess, names = nudenet
    rgb = photo("person.jpg")
    full = _boots(sess, names, rgb)
    cropped = _boots(sess, names, np.ascontiguousarray(rgb[50:]))
    assert cropped + np.array([0, 50, 0, 50]) == pytest.approx(full, abs=4)
    wide = cv2.copyMakeBorder(rgb, 0, 0, 0, 200, cv2.BORDER_CONSTANT, value=(0, 0, 0))
    assert _boots(sess, names, wide) == pytest.approx(full, abs=12)


def test_real_output_nms_matches_opencv(nudenet):
    sess, _ = nudenet
    _, _, out = _detect(sess, photo("dog.jpg"), 640)
    pred = out[0]
    best = pred[4:].max(axis=0)
    sel = np.flatnonzero(best >= 0.01)  # many overlapping low-score candidates
    assert sel.size > 20
    cls = pred[4:, sel].argmax(axis=0)
    ours = decode(out, list(range(pred.shape[0] - 4)), 0.01, 0.5, max_det=10_000)
    for c in np.unique(cls):
        idx = sel[cls == c]
        cx, cy, w, h = pred[:4, idx]
        theirs = cv2.dnn.NMSBoxes(
            np.stack([cx - w / 2, cy - h / 2, w, h], 1).tolist(), best[idx].tolist(), 0.01, 0.5
        )
        assert int((ours.classes == c).sum()) == len(np.asarray(theirs).reshape(-1))
