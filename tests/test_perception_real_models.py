"""What the real models expect (issue 24): YOLO-World's text slots get bare class names and exactly
the vocabulary (a fixed-N file only where the manifest says it is padded), the CLIP its detector
was trained with, and per-model precision and TensorRT profiles (options built, no GPU needed)."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import yaml
from helpers import make_cfg
from perception_fixtures import build_model_set, overrides

from edge.config.schema import OnnxConfig
from edge.decision.goals import Goal
from edge.perception import ModelError, build_perception, check_models
from edge.perception.manifest import load_manifest
from edge.perception.session import profile_shapes, provider_chain

TRT = ["TensorrtExecutionProvider", "CPUExecutionProvider"]


@pytest.fixture(scope="module")
def manifest(tmp_path_factory):
    return build_model_set(tmp_path_factory.mktemp("graphs"))


def _perception(manifest, **extra):
    cfg = overrides(**{"perception.text_prompt": "a photo of a {}", "perception.vocabulary": "sofa,lamp"})
    cfg.update(extra)
    return build_perception(make_cfg("go1", **cfg), manifest)


def test_detector_slots_get_bare_names_and_matching_keeps_the_template(manifest, monkeypatch):
    p = _perception(manifest)
    seen: list[list[str]] = []
    real = p.clip.tokenizer.tokenize

    def spy(texts, *args):
        seen.append(list(texts) if isinstance(texts, list) else [texts])
        return real(texts, *args)

    monkeypatch.setattr(p.clip.tokenizer, "tokenize", spy)
    p.prepare_goal(Goal("object", "chair"))
    flat = [t for batch in seen for t in batch]
    assert flat[:3] == ["chair", "sofa", "lamp"]  # the detector's slots: the names themselves
    assert "a photo of a chair" in flat  # the object goal's own CLIP embedding keeps the template
    assert not any(t in ("a photo of a sofa", "a photo of a lamp") for t in flat)


def test_the_detector_is_fed_exactly_the_vocabulary(manifest):
    p = _perception(manifest)
    p.prepare_goal(Goal("object", "chair"))
    assert p.yolo.exact and p.yolo._feats.shape == (1, 3, 512)  # goal + sofa + lamp, no zero slot
    fed = []
    real = p.yolo.session.run
    p.yolo.session.run = lambda names, feeds: fed.append(feeds["txt_feats"].shape) or real(names, feeds)
    p.yolo.detect(np.zeros((240, 424, 3), np.uint8))
    assert fed == [(1, 3, 512)]
    p.prepare_goal(Goal("object", "lamp"))  # a new goal: lamp first, sofa, no duplicate
    assert p.yolo._feats.shape == (1, 2, 512)


def test_a_fixed_slot_file_needs_padded_stated_and_warns(tmp_path, caplog):
    padded = build_model_set(tmp_path / "g", slots=8)
    caplog.set_level(logging.WARNING, logger="edge.perception")
    p = _perception(padded)
    assert not p.yolo.exact and p.yolo.slots == 8
    assert "8 fixed text slots, zero-padded" in caplog.text
    doc = yaml.safe_load(padded.read_text())
    del doc["models"]["yolo_world"]["text_slots"]
    padded.write_text(yaml.safe_dump(doc))
    with pytest.raises(ModelError, match=r"has a fixed 8 slots: export it with a dynamic count"):
        _perception(padded)


def _with(manifest_path, role, key, value):
    doc = yaml.safe_load(manifest_path.read_text())
    doc["models"][role][key] = value
    manifest_path.write_text(yaml.safe_dump(doc))


def test_a_laion_clip_with_the_openai_trained_detector_is_refused(tmp_path, caplog, capsys):
    path = build_model_set(tmp_path / "g", clip_source="laion")
    with pytest.raises(ModelError) as err:
        _perception(path)
    line = str(err.value)
    assert "models.clip_text.source = 'laion' but models.yolo_world.text_clip = 'openai'" in line
    assert any("models.clip_text.source" in p for p in check_models(path))  # edge models check too
    _with(path, "clip_text", "source", "openai")  # the text tower right, the matcher's CLIP not
    caplog.set_level(logging.WARNING, logger="edge.perception")
    _perception(path)
    assert "models.clip_image.source = 'laion' differs from the detector's CLIP ('openai')" in caplog.text
    _with(path, "clip_text", "source", "other")
    with pytest.raises(ModelError, match=r"models\.clip_text\.source: expected one of openai, laion"):
        load_manifest(path)


def test_edge_run_refuses_the_wrong_clip_with_exit_4(tmp_path, capsys):
    from edge.cli import main

    path = build_model_set(tmp_path / "g", clip_source="laion")
    prof = tmp_path / "p.yaml"
    prof.write_text(f"extends: go1\nperception:\n  manifest: {path}\nonnx:\n  providers: cpu\n")
    assert main(["run", "--profile", str(prof), "--no-ros", "--no-checkpoint"]) == 4
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert (
        last.startswith("edge run: perception (onnx) failed to load: ") and "models.clip_text.source" in last
    )


def test_precision_and_profiles_per_model(manifest, tmp_path):
    m = load_manifest(manifest)
    assert {r: s.precision for r, s in m.models.items()} == {
        "yolo_world": "fp16",
        "sam_encoder": "fp32",
        "sam_decoder": "fp32",
        "clip_image": "fp16",
        "clip_text": "fp16",
    }
    cfg = OnnxConfig(providers="tensorrt,cpu", trt_cache_dir=str(tmp_path / "trt"))
    _with(
        manifest,
        "yolo_world",
        "dims",
        {"height": [320, 640, 640], "width": [320, 640, 640], "num_classes": [1, 8, 32]},
    )
    yolo = load_manifest(manifest)["yolo_world"]
    opts = dict(provider_chain(cfg, TRT, yolo)[0][1])
    assert opts["trt_fp16_enable"] is True
    assert opts["trt_profile_min_shapes"] == "images:1x3x320x320,txt_feats:1x1x512"
    assert opts["trt_profile_opt_shapes"] == "images:1x3x640x640,txt_feats:1x8x512"
    assert opts["trt_profile_max_shapes"] == "images:1x3x640x640,txt_feats:1x32x512"
    sam = load_manifest(manifest)["sam_encoder"]
    sam_opts = dict(provider_chain(cfg, TRT, sam)[0][1])
    assert sam_opts["trt_fp16_enable"] is False and "trt_profile_min_shapes" not in sam_opts  # static
    assert sam_opts["trt_engine_cache_path"] != opts["trt_engine_cache_path"]
    # A change of precision or of profile is a new engine cache, never a stale one reused.
    _with(manifest, "yolo_world", "precision", "fp32")
    fp32 = dict(provider_chain(cfg, TRT, load_manifest(manifest)["yolo_world"])[0][1])
    assert fp32["trt_fp16_enable"] is False and fp32["trt_engine_cache_path"] != opts["trt_engine_cache_path"]
    _with(manifest, "yolo_world", "precision", "fp16")
    _with(
        manifest,
        "yolo_world",
        "dims",
        {"height": [320, 320, 640], "width": [320, 320, 640], "num_classes": [1, 8, 32]},
    )
    other = dict(provider_chain(cfg, TRT, load_manifest(manifest)["yolo_world"])[0][1])
    assert other["trt_engine_cache_path"] not in (
        opts["trt_engine_cache_path"],
        fp32["trt_engine_cache_path"],
    )
    assert (
        dict(
            provider_chain(
                OnnxConfig(providers="tensorrt,cpu", trt_fp16=False, trt_cache_dir=str(tmp_path)), TRT, yolo
            )[0][1]
        )["trt_fp16_enable"]
        is False
    )


def test_a_dynamic_dimension_without_a_range_is_named(manifest):
    spec = load_manifest(manifest)["sam_decoder"]
    with pytest.raises(ModelError, match=r"input point_coords dimension 'num_points' has no range"):
        profile_shapes(spec)
