"""The model manifest and its checks: `edge models check` and the same checks at start
(`build_perception`), each problem one line naming the file and the manifest field."""

from __future__ import annotations

import logging
import shutil
import subprocess
import sys

import numpy as np
import pytest
import yaml
from helpers import make_cfg
from perception_fixtures import ROOT, build_model_set, overrides

from edge.cli import main as edge_main
from edge.config.schema import OnnxConfig
from edge.perception import ModelError, build_perception, check_models
from edge.perception.manifest import ROLES, load_manifest
from edge.perception.session import provider_chain


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    return build_model_set(tmp_path_factory.mktemp("graphs"))


@pytest.fixture
def manifest(pristine, tmp_path):
    """A private copy of the model set that a test may break."""
    shutil.copytree(pristine.parent, tmp_path / "m")
    return tmp_path / "m" / "manifest.yaml"


def edit(manifest, fn) -> None:
    doc = yaml.safe_load(manifest.read_text())
    fn(doc["models"])
    manifest.write_text(yaml.safe_dump(doc, sort_keys=False))


def test_a_good_set_checks_clean(manifest, capsys):
    assert check_models(manifest) == []
    assert edge_main(["models", "check", "--manifest", str(manifest)]) == 0
    assert "ok" in capsys.readouterr().out


def test_the_committed_manifest_describes_what_export_writes():
    m = load_manifest(ROOT / "models" / "manifest.yaml")
    assert set(m.models) == set(ROLES)
    y = m["yolo_world"]
    assert y.kind == "open_vocab" and [t.name for t in y.inputs] == ["images", "txt_feats"]
    assert y.inputs[1].shape[2] == 512 and y.inputs[0].shape[:2] == (1, 3)
    dec = [t.name for t in m["sam_decoder"].inputs]
    assert dec == [
        "image_embeddings",
        "point_coords",
        "point_labels",
        "mask_input",
        "has_mask_input",
        "orig_im_size",
    ]
    assert m["clip_text"].inputs[0].dtype == "int64" and m["clip_text"].inputs[0].shape[1] == 77
    assert m["clip_image"].inputs[0].shape[1:] == (3, 224, 224)


def test_missing_file_one_line_per_problem_and_no_traceback(manifest, capsys):
    (manifest.parent / "sam_encoder.onnx").unlink()
    (manifest.parent / "clip_text.onnx").unlink()
    assert edge_main(["models", "check", "--manifest", str(manifest)]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "Traceback" not in "".join(err)
    assert err[0].endswith("sam_encoder.onnx: missing (manifest models.sam_encoder.file)")
    assert err[1].endswith("clip_text.onnx: missing (manifest models.clip_text.file)")
    with pytest.raises(ModelError) as exc:
        build_perception(make_cfg("go1", **overrides()), manifest)
    assert str(exc.value) == err[0] + " (and 1 more problem: run `edge models check`)"


def test_hash_mismatch(manifest):
    edit(manifest, lambda m: m["clip_image"].update(sha256="0" * 64))
    (problem,) = check_models(manifest)
    assert "clip_image.onnx: sha256" in problem and "(models.clip_image.sha256)" in problem


def test_corrupt_model(manifest):
    path = manifest.parent / "yolo_world.onnx"
    path.write_bytes(b"\x08\x07garbage" * 100)
    from edge.perception.manifest import sha256_file

    edit(manifest, lambda m: m["yolo_world"].update(sha256=sha256_file(path)))  # hash fine, content not
    (problem,) = check_models(manifest)
    assert problem.startswith(f"{path}: not a loadable ONNX model (models.yolo_world)")
    with pytest.raises(ModelError, match="not a loadable ONNX model"):
        build_perception(make_cfg("go1", **overrides()), manifest)


def test_wrong_signature_names_the_field(manifest):
    def break_it(m):
        m["clip_text"]["inputs"][0]["dtype"] = "int32"
        m["sam_decoder"]["inputs"][5]["shape"] = [3]
        m["yolo_world"]["inputs"][1]["name"] = "text_features"

    edit(manifest, break_it)
    problems = check_models(manifest)
    assert any(
        "input 'tokens' (models.clip_text.inputs[0]): dtype int64 in the graph, manifest says int32" in p
        for p in problems
    )
    assert any(
        "input 'orig_im_size' (models.sam_decoder.inputs[5]): shape [2] in the graph" in p for p in problems
    )
    assert any("input 'text_features' (models.yolo_world.inputs[1]): not in the graph" in p for p in problems)
    assert any(
        "graph inputs txt_feats are not in the manifest (models.yolo_world.inputs)" in p for p in problems
    )
    assert all("\n" not in p for p in problems)


@pytest.mark.parametrize(
    ("doc", "message"),
    [
        ("models: {}", "models.yolo_world: missing"),
        ("[1, 2]", "expected a top-level 'models' mapping"),
        ("models: {yolo_world: {file: x}}", "models.yolo_world.inputs: missing"),
    ],
)
def test_malformed_manifest(tmp_path, doc, message):
    path = tmp_path / "manifest.yaml"
    path.write_text(doc)
    (problem,) = check_models(path)
    assert message in problem and str(path) in problem


def test_missing_manifest_names_the_key(tmp_path):
    cfg = make_cfg("go1", **{"perception.manifest": str(tmp_path / "nope.yaml")})
    with pytest.raises(ModelError, match=r"nope\.yaml: manifest not found \(set perception\.manifest"):
        build_perception(cfg)


def test_fixed_input_size_must_match_the_config(manifest):
    import perception_graphs as graphs
    from perception_fixtures import ANCHOR_BOXES

    from edge.perception.manifest import describe_file

    path = graphs.yolo_world(manifest.parent / "yolo_world.onnx", ANCHOR_BOXES, np.eye(4, 512), size=640)
    entry = describe_file("yolo_world", path, manifest.parent, kind="open_vocab")
    edit(manifest, lambda m: m.update(yolo_world=entry))
    assert check_models(manifest) == []  # a static 640 graph is a valid model...
    with pytest.raises(ModelError, match=r"fixed at 640x640 but perception\.input_size is 320"):
        build_perception(make_cfg("go1", **overrides()), manifest)  # ...but not for input_size 320


def test_provider_fallback_is_logged(caplog):
    caplog.set_level(logging.WARNING, logger="edge.perception")
    chain = provider_chain(OnnxConfig(providers="tensorrt,cuda,cpu"), available=["CPUExecutionProvider"])
    assert [n for n, _ in chain] == ["CPUExecutionProvider"]
    text = caplog.text
    assert "provider tensorrt unavailable" in text and "provider cuda unavailable" in text


def test_provider_options_for_tensorrt(tmp_path):
    cfg = OnnxConfig(
        providers="tensorrt,cpu", trt_cache_dir=str(tmp_path / "trt"), trt_fp16=True, cuda_device=1
    )
    chain = provider_chain(cfg, available=["TensorrtExecutionProvider", "CPUExecutionProvider"])
    name, opts = chain[0]
    assert name == "TensorrtExecutionProvider"
    assert opts["trt_fp16_enable"] is True and opts["trt_engine_cache_enable"] is True
    assert opts["trt_engine_cache_path"] == str(tmp_path / "trt") and (tmp_path / "trt").is_dir()
    assert opts["device_id"] == 1 and chain[-1][0] == "CPUExecutionProvider"


def test_bad_provider_name(manifest):
    with pytest.raises(ModelError, match=r"^config onnx\.providers = 'tensorrt,gpu'"):
        build_perception(make_cfg("go1", **overrides(**{"onnx.providers": "tensorrt,gpu"})), manifest)


def test_sim_perception_is_not_buildable_on_a_robot():
    from edge.perception import PerceptionError

    with pytest.raises(PerceptionError, match=r"^perception.backend = 'sim': the simulated perception"):
        build_perception(make_cfg("sim_goat"))


def test_cli_runs_without_a_traceback_as_a_process(tmp_path):
    res = subprocess.run(
        [sys.executable, "-m", "edge", "models", "check", "--manifest", str(tmp_path / "none.yaml")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    assert res.returncode == 3
    assert (
        res.stderr.strip()
        == f"{tmp_path / 'none.yaml'}: manifest not found (set perception.manifest, or run models/export.py)"
    )


def test_the_runtime_never_imports_torch_ultralytics_or_nudenet():
    import ast

    for path in (ROOT / "edge").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            bad = {n.split(".")[0] for n in names} & {"torch", "ultralytics", "nudenet", "models"}
            assert not bad, f"{path.relative_to(ROOT)} imports {bad}"


def test_threads_and_warm_up_come_from_config(pristine, monkeypatch):
    from edge.perception import session as session_mod

    so = session_mod.session_options(OnnxConfig(intra_op_threads=3, inter_op_threads=2))
    assert (so.intra_op_num_threads, so.inter_op_num_threads) == (3, 2)
    runs = []
    real = session_mod.warm_up
    monkeypatch.setattr(
        "edge.perception.models.warm_up", lambda s, f, n, run=None: runs.append(n) or real(s, f, n, run)
    )
    build_perception(make_cfg("go1", **overrides(**{"onnx.warmup_runs": 2})), pristine)
    assert runs and all(n == 2 for n in runs)  # the detector and the SAM encoder warm up twice
