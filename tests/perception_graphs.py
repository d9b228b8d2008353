"""Small ONNX graphs with the real models' signatures, built with the ``onnx`` package (no torch).

They compute simple, known functions so that tests can predict every output:
- CLIP text: tokens (B, 77) int64 -> sum of a random table's rows over the tokens (start, end and
  padding rows are zero) -> a fixed projection to 512. Different words, different embeddings.
- CLIP image: (B, 3, 224, 224) -> mean colour -> a fixed projection to 512. Same colour, same embedding.
- YOLO-World: anchor k is an object with a fixed box (input pixels) and a fixed 512-d embedding;
  its score for slot n is sigmoid(20 (txt_feats[n] . emb_k - 0.7)); zero slots score ~0.
- SAM encoder: 16x16 average pool of the image and a 1x1 conv to 256 channels.
- SAM decoder (the official signature): the mask logit of a frame pixel is its signed distance,
  in the 1024-resized frame, to the edge of the prompted box (positive inside).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from edge.perception.manifest import describe_file, write_manifest
from edge.perception.preprocess import CLIP_MEAN, CLIP_STD, SAM_MEAN, SAM_STD

OPSET = 17
DIM = 512
VOCAB = 49408


def _init(name: str, array: np.ndarray) -> onnx.TensorProto:
    return numpy_helper.from_array(np.asarray(array), name)


def _save(nodes, inputs, outputs, inits, path: Path, meta: dict[str, str] | None = None) -> Path:
    graph = helper.make_graph(nodes, path.stem, inputs, outputs, inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)])
    model.ir_version = 8
    for k, v in (meta or {}).items():
        p = model.metadata_props.add()
        p.key, p.value = k, v
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def _vi(name: str, elem, shape) -> onnx.ValueInfoProto:
    return helper.make_tensor_value_info(name, elem, shape)


def clip_text(path: Path, seed: int = 0) -> Path:
    rng = np.random.default_rng(seed)
    table = rng.standard_normal((VOCAB, 16)).astype(np.float32)
    table[[0, 49406, 49407]] = 0.0
    proj = rng.standard_normal((16, DIM)).astype(np.float32)
    nodes = [
        helper.make_node("Gather", ["table", "tokens"], ["rows"], axis=0),
        helper.make_node("ReduceSum", ["rows", "axis1"], ["summed"], keepdims=0),
        helper.make_node("MatMul", ["summed", "proj"], ["text_embeds"]),
    ]
    inits = [_init("table", table), _init("proj", proj), _init("axis1", np.array([1], np.int64))]
    return _save(
        nodes,
        [_vi("tokens", TensorProto.INT64, ["batch", 77])],
        [_vi("text_embeds", TensorProto.FLOAT, ["batch", DIM])],
        inits,
        path,
    )


def clip_image(path: Path, seed: int = 1) -> Path:
    proj = np.random.default_rng(seed).standard_normal((3, DIM)).astype(np.float32)
    nodes = [
        helper.make_node("ReduceMean", ["image"], ["mean"], axes=[2, 3], keepdims=0),
        helper.make_node("MatMul", ["mean", "proj"], ["image_embeds"]),
    ]
    inits = [_init("proj", proj)]
    return _save(
        nodes,
        [_vi("image", TensorProto.FLOAT, ["batch", 3, 224, 224])],
        [_vi("image_embeds", TensorProto.FLOAT, ["batch", DIM])],
        inits,
        path,
    )


def yolo_world(
    path: Path,
    boxes_cxcywh: np.ndarray,
    embeddings: np.ndarray,
    slots: int | None = None,
    size: int | None = None,
) -> Path:
    """``boxes_cxcywh`` (A, 4) in input pixels, ``embeddings`` (A, 512) unit vectors, one per anchor;
    ``slots`` fixes the number of text features (default: dynamic, ``num_classes``); ``size`` fixes
    the input side (default: dynamic)."""
    a = boxes_cxcywh.shape[0]
    emb = embeddings / np.linalg.norm(embeddings, axis=1, keepdims=True)
    nodes = [
        helper.make_node("MatMul", ["txt_feats", "anchor_emb"], ["cos"]),  # (1, N, A)
        helper.make_node("Sub", ["cos", "thr"], ["shifted"]),
        helper.make_node("Mul", ["shifted", "gain"], ["logit"]),
        helper.make_node("Sigmoid", ["logit"], ["scores"]),
        helper.make_node("ReduceMean", ["images"], ["img_mean"], keepdims=0),
        helper.make_node("Mul", ["img_mean", "zero"], ["img_zero"]),
        helper.make_node("Add", ["boxes", "img_zero"], ["boxes_dep"]),  # keeps `images` an input in use
        helper.make_node("Concat", ["boxes_dep", "scores"], ["output0"], axis=1),
    ]
    inits = [
        _init("anchor_emb", emb.T.astype(np.float32)),
        _init("thr", np.float32(0.7)),
        _init("gain", np.float32(20.0)),
        _init("zero", np.float32(0.0)),
        _init("boxes", boxes_cxcywh.T[None].astype(np.float32)),
    ]
    return _save(
        nodes,
        [
            _vi("images", TensorProto.FLOAT, [1, 3, size or "height", size or "width"]),
            _vi("txt_feats", TensorProto.FLOAT, [1, slots or "num_classes", DIM]),
        ],
        [_vi("output0", TensorProto.FLOAT, [1, 4 + slots if slots else "num_outputs", a])],
        inits,
        path,
        {"kind": "open_vocab"},
    )


def sam_encoder(path: Path, seed: int = 2) -> Path:
    w = np.random.default_rng(seed).standard_normal((256, 3, 1, 1)).astype(np.float32)
    nodes = [
        helper.make_node("AveragePool", ["image"], ["pooled"], kernel_shape=[16, 16], strides=[16, 16]),
        helper.make_node("Conv", ["pooled", "w"], ["image_embeddings"]),
    ]
    return _save(
        nodes,
        [_vi("image", TensorProto.FLOAT, [1, 3, 1024, 1024])],
        [_vi("image_embeddings", TensorProto.FLOAT, [1, 256, 64, 64])],
        [_init("w", w)],
        path,
    )


def sam_decoder(path: Path) -> Path:
    n = helper.make_node
    nodes = [
        # scale = 1024 / max(H, W); frame pixel centres in the resized frame
        n("ReduceMax", ["orig_im_size"], ["longest"], keepdims=0),
        n("Div", ["side", "longest"], ["scale"]),
        n("Cast", ["orig_im_size"], ["hw_int"], to=TensorProto.INT64),
        n("Gather", ["hw_int", "i0"], ["h"], axis=0),
        n("Gather", ["hw_int", "i1"], ["w"], axis=0),
        n("Range", ["zero_i", "h", "one_i"], ["rows_i"]),
        n("Range", ["zero_i", "w", "one_i"], ["cols_i"]),
        n("Cast", ["rows_i"], ["rows_f"], to=TensorProto.FLOAT),
        n("Cast", ["cols_i"], ["cols_f"], to=TensorProto.FLOAT),
        n("Add", ["rows_f", "half"], ["rows_c"]),
        n("Add", ["cols_f", "half"], ["cols_c"]),
        n("Mul", ["rows_c", "scale"], ["ys"]),
        n("Mul", ["cols_c", "scale"], ["xs"]),
        n("Unsqueeze", ["ys", "ax1"], ["ys_col"]),  # (H, 1)
        n("Unsqueeze", ["xs", "ax0"], ["xs_row"]),  # (1, W)
        # the box corners: point_coords[0, 0] and point_coords[0, 1]
        n("Reshape", ["point_coords", "flat"], ["pc"]),
        n("Gather", ["pc", "i0"], ["x1"], axis=0),
        n("Gather", ["pc", "i1"], ["y1"], axis=0),
        n("Gather", ["pc", "i2"], ["x2"], axis=0),
        n("Gather", ["pc", "i3"], ["y2"], axis=0),
        n("Sub", ["xs_row", "x1"], ["dl"]),
        n("Sub", ["x2", "xs_row"], ["dr"]),
        n("Sub", ["ys_col", "y1"], ["dt"]),
        n("Sub", ["y2", "ys_col"], ["db"]),
        n("Min", ["dl", "dr", "dt", "db"], ["inside"]),  # (H, W)
        n("Unsqueeze", ["inside", "ax01"], ["masks"]),
        # the other outputs, depending on every remaining input
        n("ReduceSum", ["image_embeddings"], ["emb_sum"], keepdims=0),
        n("ReduceSum", ["point_labels"], ["lab_sum"], keepdims=0),
        n("ReduceSum", ["has_mask_input"], ["hm_sum"], keepdims=0),
        n("Add", ["emb_sum", "lab_sum"], ["s1"]),
        n("Add", ["s1", "hm_sum"], ["s2"]),
        n("Mul", ["s2", "zero_f"], ["s3"]),
        n("Add", ["iou_base", "s3"], ["iou_predictions"]),
        n("Mul", ["mask_input", "zero_f"], ["low_res_masks"]),
    ]
    inits = [
        _init("side", np.float32(1024.0)),
        _init("half", np.float32(0.5)),
        _init("zero_f", np.float32(0.0)),
        _init("zero_i", np.int64(0)),
        _init("one_i", np.int64(1)),
        _init("i0", np.int64(0)),
        _init("i1", np.int64(1)),
        _init("i2", np.int64(2)),
        _init("i3", np.int64(3)),
        _init("ax0", np.array([0], np.int64)),
        _init("ax1", np.array([1], np.int64)),
        _init("ax01", np.array([0, 1], np.int64)),
        _init("flat", np.array([-1], np.int64)),
        _init("iou_base", np.full((1, 1), 0.9, np.float32)),
    ]
    return _save(
        nodes,
        [
            _vi("image_embeddings", TensorProto.FLOAT, [1, 256, 64, 64]),
            _vi("point_coords", TensorProto.FLOAT, [1, "num_points", 2]),
            _vi("point_labels", TensorProto.FLOAT, [1, "num_points"]),
            _vi("mask_input", TensorProto.FLOAT, [1, 1, 256, 256]),
            _vi("has_mask_input", TensorProto.FLOAT, [1]),
            _vi("orig_im_size", TensorProto.FLOAT, [2]),
        ],
        [
            _vi("masks", TensorProto.FLOAT, [1, 1, "height", "width"]),
            _vi("iou_predictions", TensorProto.FLOAT, [1, 1]),
            _vi("low_res_masks", TensorProto.FLOAT, [1, 1, 256, 256]),
        ],
        inits,
        path,
    )


def model_set(
    out: Path,
    boxes_cxcywh: np.ndarray,
    anchor_embeddings: np.ndarray,
    slots: int | None = None,
    clip_source: str = "openai",
) -> Path:
    """All five graphs and their manifest in ``out``; returns the manifest path. ``slots``: a
    fixed-N detector (stated ``text_slots: padded``); default the dynamic N of a real export."""
    out.mkdir(parents=True, exist_ok=True)
    yolo_world(out / "yolo_world.onnx", boxes_cxcywh, anchor_embeddings, slots)
    sam_encoder(out / "sam_encoder.onnx")
    sam_decoder(out / "sam_decoder.onnx")
    clip_image(out / "clip_image.onnx")
    clip_text(out / "clip_text.onnx")
    pre = {
        "yolo_world": ({"pad_value": 114, "scale": 1 / 255.0}, "open_vocab"),
        "sam_encoder": ({"side": 1024, "mean": list(SAM_MEAN), "std": list(SAM_STD)}, None),
        "sam_decoder": ({}, None),
        "clip_image": ({"side": 224, "mean": list(CLIP_MEAN), "std": list(CLIP_STD)}, None),
        "clip_text": ({"context_length": 77}, None),
    }
    extra = {
        "yolo_world": {"text_clip": "openai", "text_slots": "padded" if slots else "exact"},
        "clip_image": {"source": clip_source},
        "clip_text": {"source": clip_source},
    }
    entries = {
        role: describe_file(role, out / f"{role}.onnx", out, p, kind=k, extra=extra.get(role))
        for role, (p, k) in pre.items()
    }
    write_manifest(
        out / "manifest.yaml", entries, "# test graphs (tests/perception_graphs.py)", "TEST GRAPHS"
    )
    return out / "manifest.yaml"
