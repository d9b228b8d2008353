"""The three ONNX models behind small typed wrappers: YOLO-World, MobileSAM, CLIP.

Each wrapper takes its manifest entry and a session checked against it, reads its tensor names
and preprocessing constants from the entry, and warms itself up with inputs of the real shape.
"""

from __future__ import annotations

import ast
import logging
from dataclasses import dataclass

import numpy as np

from edge.config.schema import OnnxConfig, PerceptionConfig
from edge.perception.decode import Boxes, decode
from edge.perception.errors import InputError, ModelError
from edge.perception.manifest import ModelSpec
from edge.perception.preprocess import (
    CLIP_MEAN,
    CLIP_STD,
    SAM_MEAN,
    SAM_STD,
    clip_image,
    letterbox,
    sam_box_prompt,
    sam_image,
)
from edge.perception.session import load_session, warm_up
from edge.perception.tokenizer import CONTEXT_LENGTH, ClipTokenizer, default_tokenizer

log = logging.getLogger("edge.perception")


def l2_normalise(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=np.float32)
    return x / np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), 1e-12)


def _static(dim) -> int | None:
    return dim if isinstance(dim, int) else None


# --- YOLO-World ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Detections:
    boxes: Boxes  # in frame pixels
    labels: tuple[str, ...]  # per box


class YoloWorld:
    """``open_vocab``: inputs (images, text features (1, N, 512)), the vocabulary set at run time
    from CLIP text embeddings. With a dynamic N (manifest ``text_slots: exact``) the graph gets
    exactly the vocabulary's features, as Ultralytics' ``set_classes`` gives the model; a fixed-N
    file is accepted only with ``text_slots: padded`` (unused slots zero, masked in decoding, with a
    warning: the text-guided neck still sees them, so scores differ from the exact vocabulary).
    ``fixed_vocab``: a plain Ultralytics export (images only), class names from its metadata."""

    def __init__(self, spec: ModelSpec, pcfg: PerceptionConfig, ocfg: OnnxConfig):
        self.spec, self.cfg = spec, pcfg
        self.session = load_session(spec, ocfg)
        ins = self.session.get_inputs()
        self.image_name = spec.inputs[0].name
        self.output_name = spec.outputs[0].name
        self.open_vocab = spec.kind == "open_vocab"
        self._active: list[int] | None = None  # the slots or classes the current vocabulary uses
        self._active_names: tuple[str, ...] = ()
        pre = spec.preprocess
        self.pad_value = int(pre.get("pad_value", 114))
        self.scale = float(pre.get("scale", 1 / 255.0))
        img_shape = next(i.shape for i in ins if i.name == self.image_name)
        self.size = pcfg.input_size
        fixed = [_static(d) for d in img_shape[2:]]
        if any(d is not None and d != self.size for d in fixed):
            raise ModelError(
                f"{spec.path}: the graph's input is fixed at {fixed[0]}x{fixed[1]} but "
                f"perception.input_size is {self.size} (export at that size or set the key)"
            )
        if self.size % 32:
            raise ModelError(f"config perception.input_size = {self.size}: expected a multiple of 32")
        if self.open_vocab:
            if len(spec.inputs) < 2:
                raise ModelError(f"{spec.path}: an open_vocab YOLO-World needs a text-feature input")
            self.text_name = spec.inputs[1].name
            shape = next(i.shape for i in ins if i.name == self.text_name)
            fixed = _static(shape[1]) or _static(spec.inputs[1].shape[1])
            self.dim = _static(shape[2]) or 512
            self.exact = fixed is None
            if self.exact:
                self.slots = pcfg.max_text_slots
            elif spec.text_slots == "padded":
                self.slots = fixed
                log.warning(
                    "%s: %d fixed text slots, zero-padded (models.yolo_world.text_slots: padded): scores "
                    "differ from the vocabulary alone; export with a dynamic N (python -m models.export)",
                    spec.path.name,
                    fixed,
                )
            else:
                raise ModelError(
                    f"{spec.path}: text-feature input '{self.text_name}' has a fixed {fixed} slots: "
                    "export it with a dynamic count (python -m models.export), or state "
                    "models.yolo_world.text_slots: padded to accept zero padding"
                )
            self.names: tuple[str, ...] = ()
            self._feats = np.zeros((1, 1 if self.exact else self.slots, self.dim), dtype=np.float32)
        else:
            self.names = self._fixed_names()
            self.slots = len(self.names)
        feeds = {self.image_name: np.zeros((1, 3, self.size, self.size), np.float32)}
        if self.open_vocab:
            feeds[self.text_name] = self._feats
        warm_up(self.session, feeds, ocfg.warmup_runs)

    def _fixed_names(self) -> tuple[str, ...]:
        meta = self.session.get_modelmeta().custom_metadata_map
        raw = meta.get("names") or self.spec.preprocess.get("names")
        if raw is None:
            raise ModelError(f"{self.spec.path}: a fixed_vocab detector needs class names (metadata 'names')")
        try:
            names = ast.literal_eval(raw) if isinstance(raw, str) else raw
        except (ValueError, SyntaxError):
            raise ModelError(f"{self.spec.path}: metadata 'names' is not a dict or list literal") from None
        if isinstance(names, dict):
            names = [names[k] for k in sorted(names)]
        return tuple(str(n).strip().lower() for n in names)

    def validate_vocabulary(self, names: list[str]) -> None:
        if not names:
            raise InputError("vocabulary: empty (the detector needs at least the goal's name)")
        if not self.open_vocab:
            missing = [n for n in names if n not in self.names]
            if missing:
                raise InputError(
                    f"vocabulary: {', '.join(missing)} not among the {len(self.names)} classes of the "
                    f"fixed-vocabulary detector {self.spec.path.name}"
                )
        elif len(names) > self.slots:
            where = "perception.max_text_slots" if self.exact else f"{self.spec.path.name}"
            raise InputError(
                f"vocabulary: {len(names)} names exceed the {self.slots} text slots of {where} "
                "(shorten perception.vocabulary or allow more slots)"
            )

    def set_vocabulary(self, names: list[str], text_features: np.ndarray | None) -> None:
        """Open vocabulary: the names' (n, D) CLIP text embeddings fill the first slots, the rest
        stay zero and are masked in decoding. Fixed vocabulary: the names select classes."""
        self.validate_vocabulary(names)
        if self.open_vocab:
            feats = np.zeros((1, len(names) if self.exact else self.slots, self.dim), dtype=np.float32)
            feats[0, : len(names)] = l2_normalise(text_features)
            self._feats = feats
            self._active = list(range(len(names)))
        else:
            self._active = [self.names.index(n) for n in names]
        self._active_names = tuple(names)

    def detect(self, rgb: np.ndarray) -> Detections:
        h, w = rgb.shape[:2]
        blob, lb = letterbox(rgb, self.size, self.pad_value, self.scale)
        feeds = {self.image_name: blob}
        if self.open_vocab:
            feeds[self.text_name] = self._feats
        out = self.session.run([self.output_name], feeds)[0]
        if self._active is None:
            raise InputError("vocabulary: not set (call prepare_goal before perceive)")
        boxes = decode(out, self._active, self.cfg.yolo_confidence, self.cfg.yolo_iou)
        labels = tuple(self._active_names[c] for c in boxes.classes)
        frame = Boxes(lb.to_frame(boxes.xyxy, w, h), boxes.scores, boxes.classes)
        return Detections(frame, labels)


# --- MobileSAM ---------------------------------------------------------------------------------

# The official SAM / MobileSAM ONNX decoder signature (scripts/export_onnx_model.py).
SAM_DECODER_INPUTS = (
    "image_embeddings",
    "point_coords",
    "point_labels",
    "mask_input",
    "has_mask_input",
    "orig_im_size",
)
SAM_DECODER_OUTPUTS = ("masks", "iou_predictions", "low_res_masks")


class MobileSam:
    """Encoder once per frame; the prompt decoder (the official SamOnnxModel signature) per box."""

    def __init__(self, enc: ModelSpec, dec: ModelSpec, pcfg: PerceptionConfig, ocfg: OnnxConfig):
        self.cfg = pcfg
        self.encoder = load_session(enc, ocfg)
        self.decoder = load_session(dec, ocfg)
        pre = enc.preprocess
        self.side = int(pre.get("side", 1024))
        self.mean = tuple(pre.get("mean", SAM_MEAN))
        self.std = tuple(pre.get("std", SAM_STD))
        self.enc_in, self.enc_out = enc.inputs[0].name, enc.outputs[0].name
        emb = enc.outputs[0].shape
        self.emb_shape = tuple(d if isinstance(d, int) else 1 for d in emb)
        mask_in = next((t for t in dec.inputs if t.name == "mask_input"), None)
        self.mask_input_shape = tuple(mask_in.shape) if mask_in else (1, 1, 256, 256)
        warm_up(
            self.encoder, {self.enc_in: np.zeros((1, 3, self.side, self.side), np.float32)}, ocfg.warmup_runs
        )
        self._embedding: np.ndarray | None = None
        self._frame_hw = (self.side, self.side)
        if ocfg.warmup_runs:
            self._embedding = np.zeros(self.emb_shape, np.float32)
            for _ in range(ocfg.warmup_runs):
                self.segment((0, 0, 10, 10))
            self._embedding = None

    def set_image(self, rgb: np.ndarray) -> None:
        blob, _ = sam_image(rgb, self.side, self.mean, self.std)
        self._embedding = self.encoder.run([self.enc_out], {self.enc_in: blob})[0]
        self._frame_hw = rgb.shape[:2]

    def segment(self, box_xyxy) -> tuple[np.ndarray, float]:
        """A boolean mask at frame size for one box, and the decoder's IoU prediction for it."""
        if self._embedding is None:
            raise RuntimeError("MobileSam.segment before set_image")
        h, w = self._frame_hw
        coords, labels = sam_box_prompt(box_xyxy, h, w, self.side)
        values = (
            self._embedding,
            coords,
            labels,
            np.zeros(self.mask_input_shape, np.float32),
            np.zeros(1, np.float32),
            np.array([h, w], np.float32),
        )
        feeds = dict(zip(SAM_DECODER_INPUTS, values, strict=True))
        masks, iou = self.decoder.run(list(SAM_DECODER_OUTPUTS[:2]), feeds)
        k = int(np.argmax(iou[0])) if iou.size > 1 else 0
        mask = masks[0, k] > 0.0
        if mask.shape != (h, w):
            raise ModelError(f"SAM decoder returned a {mask.shape} mask for a {h}x{w} frame (orig_im_size)")
        return mask, float(iou.reshape(-1)[k])


# --- CLIP ----------------------------------------------------------------------------------------


class Clip:
    """Both towers; embeddings L2-normalised; text embeddings cached per string."""

    def __init__(
        self,
        image: ModelSpec,
        text: ModelSpec,
        ocfg: OnnxConfig,
        tokenizer: ClipTokenizer | None = None,
    ):
        self.image_session = load_session(image, ocfg)
        self.text_session = load_session(text, ocfg)
        self.tokenizer = tokenizer or default_tokenizer()
        pre = image.preprocess
        self.side = int(pre.get("side", 224))
        self.mean = tuple(pre.get("mean", CLIP_MEAN))
        self.std = tuple(pre.get("std", CLIP_STD))
        self.img_in, self.img_out = image.inputs[0].name, image.outputs[0].name
        self.txt_in, self.txt_out = text.inputs[0].name, text.outputs[0].name
        self.context = _static(text.inputs[0].shape[-1]) or CONTEXT_LENGTH
        self.text_batch = _static(text.inputs[0].shape[0])
        self.image_batch = _static(image.inputs[0].shape[0])
        self._text_cache: dict[str, np.ndarray] = {}
        for _ in range(ocfg.warmup_runs):
            self.embed_images([np.zeros((self.side, self.side, 3), np.uint8)])
            self._run_text(["warm up"])

    def _run_text(self, texts: list[str]) -> np.ndarray:
        tokens = self.tokenizer.tokenize(texts, self.context)
        if self.text_batch == 1:
            rows = [self.text_session.run([self.txt_out], {self.txt_in: t[None]})[0] for t in tokens]
            return l2_normalise(np.concatenate(rows, axis=0))
        return l2_normalise(self.text_session.run([self.txt_out], {self.txt_in: tokens})[0])

    def embed_texts(self, texts: list[str]) -> np.ndarray:
        """(n, D) for ``texts``, computing only the ones not seen before."""
        todo = [t for t in dict.fromkeys(texts) if t not in self._text_cache]
        if todo:
            for t, e in zip(todo, self._run_text(todo), strict=True):
                self._text_cache[t] = e
        return np.stack([self._text_cache[t] for t in texts]) if texts else np.zeros((0, 0), np.float32)

    def embed_images(self, images: list[np.ndarray]) -> np.ndarray:
        """(n, D) for RGB uint8 images of any size (one batch when the graph allows it)."""
        if not images:
            return np.zeros((0, 0), np.float32)
        blob = np.stack([clip_image(im, self.side, self.mean, self.std) for im in images])
        if self.image_batch == 1:
            rows = [self.image_session.run([self.img_out], {self.img_in: b[None]})[0] for b in blob]
            return l2_normalise(np.concatenate(rows, axis=0))
        return l2_normalise(self.image_session.run([self.img_out], {self.img_in: blob})[0])
