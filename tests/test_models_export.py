"""The full-size export end to end (marker ``export``; needs the ``export`` extra; minutes):
random-init YOLO-World-s, MobileSAM and CLIP ViT-B/32 -> ONNX -> manifest -> the runtime loads
them unchanged and runs one perception step. Run with `make test-export`."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from helpers import make_cfg
from perception_fixtures import ROOT

from edge.decision.goals import Goal
from edge.perception import PerceptionInput, build_perception, check_models
from edge.perception.manifest import load_manifest

pytestmark = pytest.mark.export


def test_random_init_export_loads_in_the_runtime(tmp_path):
    pytest.importorskip("torch")
    pytest.importorskip("ultralytics")
    out = tmp_path / "models"
    proc = subprocess.run(
        [sys.executable, "-m", "models.export", "--random-init", "--out", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=1800,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stderr.count("onnxruntime matches torch") == 6  # YOLO twice (640, 320), SAM x2, CLIP x2
    manifest = out / "manifest.yaml"
    assert check_models(manifest) == []
    committed = load_manifest(ROOT / "models" / "manifest.yaml")
    for role, spec in load_manifest(manifest).models.items():
        want = committed[role]
        assert [(t.name, t.dtype) for t in spec.inputs] == [(t.name, t.dtype) for t in want.inputs], role
        assert [t.name for t in spec.outputs] == [t.name for t in want.outputs], role
    cfg = make_cfg("go1", **{"perception.manifest": str(manifest), "onnx.providers": "cpu"})
    p = build_perception(cfg)
    goal = p.prepare_goal(Goal("image", "chair", image=np.full((64, 64, 3), 200, np.uint8)))
    assert len(goal.embedding) == 512
    rgb = np.random.default_rng(0).integers(0, 255, (240, 424, 3), dtype=np.uint8)
    out = p.perceive(PerceptionInput(rgb, np.full((240, 424), 2.0, np.float32), 0.0), goal, True)
    assert out.goal_detections is not None and 0.0 <= out.relevance <= 1.0
    assert "yolo_ms" in out.timings_ms


def test_yolo_world_onnx_equals_ultralytics_inference_on_the_exact_vocabulary(tmp_path):
    """Random-init YOLO-World-v2-s: the exported graph, fed exactly N text features, against
    Ultralytics' own PyTorch inference with the head set to those N classes (what set_classes
    leaves behind, without its CLIP download), for N = 1, 5 and 20, on the same image."""
    torch = pytest.importorskip("torch")
    pytest.importorskip("ultralytics")
    import onnxruntime as ort
    from ultralytics import YOLO

    from models.export import export_yolo_world

    torch.manual_seed(123)  # the same random init for the exported model and the reference
    export_yolo_world(None, tmp_path, 32, 640)
    sess = ort.InferenceSession(str(tmp_path / "yolo_world.onnx"), providers=["CPUExecutionProvider"])
    torch.manual_seed(123)
    ref = YOLO("yolov8s-worldv2.yaml").model.float().eval()
    diffs = {}
    image = torch.rand(1, 3, 640, 640, generator=torch.Generator().manual_seed(7))
    for n in (1, 5, 20):
        gen = torch.Generator().manual_seed(n)
        feats = torch.nn.functional.normalize(torch.randn(1, n, 512, generator=gen), dim=-1)
        head = ref.model[-1]
        head.nc = n
        with torch.no_grad():
            want = ref.predict(image, txt_feats=feats)[0].numpy()
        got = sess.run(None, {"images": image.numpy(), "txt_feats": feats.numpy()})[0]
        assert got.shape == want.shape == (1, 4 + n, 8400)
        diffs[n] = (
            float(np.abs(got[:, :4] - want[:, :4]).max()),
            float(np.abs(got[:, 4:] - want[:, 4:]).max()),
        )
        head.nc = 32
    print("max |diff| (boxes, class scores) by vocabulary size:", diffs)
    assert all(b <= 1e-3 and c <= 1e-3 for b, c in diffs.values()), diffs


def test_the_clip_source_picks_the_activation_its_weights_were_trained_with():
    """OpenAI's CLIP uses QuickGELU, open_clip's LAION models plain GELU; the same state dict loads
    strictly into both and gives other features, so the export must be told which (--clip-source)."""
    torch = pytest.importorskip("torch")
    from models.clip_arch import CLIP, QuickGELU

    sizes = {
        "embed_dim": 32,
        "vision_layers": 1,
        "vision_width": 64,
        "transformer_width": 64,
        "transformer_heads": 2,
        "transformer_layers": 1,
    }
    torch.manual_seed(0)
    openai = CLIP(source="openai", **sizes).eval()
    laion = CLIP(source="laion", **sizes).eval()
    laion.load_state_dict(openai.state_dict(), strict=True)  # same names and shapes: loads silently
    assert isinstance(openai.transformer.resblocks[0].mlp.gelu, QuickGELU)
    assert isinstance(laion.transformer.resblocks[0].mlp.gelu, torch.nn.GELU)
    image = torch.randn(2, 3, 224, 224)
    tokens = torch.randint(1, 400, (2, 77))
    tokens[:, 10] = 49407
    with torch.no_grad():
        d_img = (openai.encode_image(image) - laion.encode_image(image)).abs().max().item()
        d_txt = (openai.encode_text(tokens) - laion.encode_text(tokens)).abs().max().item()
    assert d_img > 1e-3 and d_txt > 1e-3  # the wrong activation: other features
    with pytest.raises(ValueError, match="CLIP source 'other'"):
        CLIP(source="other", **sizes)
