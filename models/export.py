"""Export the onboard models to ONNX and write their manifest (extra ``export``: torch, ultralytics, onnx).

    python -m models.export --yolo-world yolov8s-worldv2.pt --mobile-sam mobile_sam.pt \\
        --clip ViT-B-32.pt --out models/             # a user's checkpoints -> models/*.onnx + manifest.yaml
    python -m models.export --random-init --out out/models-random   # same architectures, no weights (offline)

What it writes (file names are the manifest's; the runtime reads names and shapes from there):
- ``yolo_world.onnx``: ``images`` (1, 3, H, W) float32 in [0, 1] (letterboxed) and ``txt_feats``
  (1, N, 512) L2-normalised CLIP text embeddings of the bare class names -> ``output0`` (1, 4 + N,
  anchors). H, W (any multiple of 32) and N (1 to ``--slots``) are dynamic: one file serves 640 and
  320, and the runtime feeds exactly its vocabulary (``models/yolo_world_head.py``). The vocabulary
  is an input: a new goal name costs one CLIP text pass, not a new export.
- ``sam_encoder.onnx`` / ``sam_decoder.onnx``: MobileSAM's TinyViT encoder and the prompt decoder
  with the official SAM ONNX signature (see ``models/sam_decoder.py``).
- ``clip_image.onnx`` / ``clip_text.onnx``: the projected CLIP ViT-B/32 towers, batch dynamic.

Every file is run in onnxruntime on the export inputs and compared with torch; the largest
difference is printed and a mismatch fails the export. Ultralytics (AGPL-3.0) is imported here
only, never by ``edge/``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

OPSET = 17
DEFAULT_SLOTS = 32


def _progress(msg: str) -> None:
    print(f"[export {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def _onnx_export(module, args, path: Path, input_names, output_names, dynamic_axes) -> None:
    import torch

    with torch.no_grad():
        torch.onnx.export(
            module,
            args,
            str(path),
            input_names=input_names,
            output_names=output_names,
            dynamic_axes=dynamic_axes,
            opset_version=OPSET,
            do_constant_folding=True,
            dynamo=False,
        )


def _set_metadata(path: Path, meta: dict[str, str]) -> None:
    import onnx

    model = onnx.load(str(path))
    for k, v in meta.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v
    onnx.save(model, str(path))


def _compare(path: Path, feeds: dict, expected, atol: float, rtol: float = 1e-3) -> float:
    """Run ``path`` in onnxruntime on ``feeds`` and compare every output with torch's."""
    import numpy as np
    import onnxruntime as ort

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got = sess.run(None, {k: v.numpy() if hasattr(v, "numpy") else v for k, v in feeds.items()})
    worst = 0.0
    for g, e in zip(got, expected, strict=False):
        e = e.detach().numpy()
        if g.shape != e.shape:
            raise SystemExit(f"export check failed: {path.name} output shape {g.shape} != torch {e.shape}")
        diff = float(np.max(np.abs(g - e))) if g.size else 0.0
        tol = atol + rtol * float(np.max(np.abs(e))) if e.size else atol
        if not diff <= tol:
            raise SystemExit(
                f"export check failed: {path.name} differs from torch by {diff:.3g} (> {tol:.3g})"
            )
        worst = max(worst, diff)
    _progress(f"{path.name}: onnxruntime matches torch (max |diff| {worst:.2e})")
    return worst


# --- the models -----------------------------------------------------------------------------------


def _reuse(path: Path, keep: bool) -> bool:
    if keep and path.is_file():
        _progress(f"{path.name}: kept (--keep-existing)")
        return True
    return False


def export_yolo_world(checkpoint: str | None, out: Path, slots: int, imgsz: int, keep: bool = False) -> dict:
    pre = {"pad_value": 114, "scale": 1 / 255.0, "input_sizes": [640, 320]}
    if _reuse(out / "yolo_world.onnx", keep):
        return pre
    import torch
    from ultralytics import YOLO

    _progress(f"YOLO-World: building {'yolov8s-worldv2 (random init)' if checkpoint is None else checkpoint}")
    yolo = YOLO("yolov8s-worldv2.yaml" if checkpoint is None else checkpoint)
    model = yolo.model.float().eval()
    model.fuse(verbose=False) if hasattr(model, "fuse") else None
    head = model.model[-1]
    head.nc, head.export, head.format, head.dynamic = slots, True, "onnx", True
    model.names = {i: f"slot{i}" for i in range(slots)}
    from models.yolo_world_head import make_exact

    make_exact(head)  # the text-feature count stays dynamic: the runtime feeds exactly its vocabulary

    class Wrapper(torch.nn.Module):
        def __init__(self, m):
            super().__init__()
            self.m = m

        def forward(self, images, txt_feats):
            return self.m.predict(images, txt_feats=txt_feats)

    wrap = Wrapper(model).eval()
    torch.manual_seed(0)
    images = torch.rand(1, 3, imgsz, imgsz)
    feats = torch.nn.functional.normalize(torch.randn(1, slots, 512), dim=-1)
    with torch.no_grad():
        expected = wrap(images, feats)
    path = out / "yolo_world.onnx"
    _progress(f"YOLO-World: exporting {path} (1..{slots} text features, dynamic H x W)")
    _onnx_export(
        wrap,
        (images, feats),
        path,
        ["images", "txt_feats"],
        ["output0"],
        {
            "images": {2: "height", 3: "width"},
            "txt_feats": {1: "num_classes"},
            "output0": {1: "num_outputs", 2: "anchors"},
        },
    )
    _set_metadata(path, {"anygoal_role": "yolo_world", "kind": "open_vocab", "slots": str(slots)})
    _compare(path, {"images": images, "txt_feats": feats}, [expected], atol=1e-2)
    half = torch.rand(1, 3, imgsz // 2, imgsz // 2)
    few = feats[:, :5]
    with torch.no_grad():
        _compare(path, {"images": half, "txt_feats": few}, [wrap(half, few)], atol=1e-2)
    return pre


def export_mobile_sam(checkpoint: str | None, out: Path, keep: bool = False) -> tuple[dict, dict]:
    enc_pre = {"side": 1024, "mean": [123.675, 116.28, 103.53], "std": [58.395, 57.12, 57.375]}
    dec_pre = {"mask_threshold": 0.0, "box_labels": [2, 3]}
    if _reuse(out / "sam_encoder.onnx", keep) and _reuse(out / "sam_decoder.onnx", keep):
        return enc_pre, dec_pre
    import torch
    from ultralytics.models.sam.build import build_mobile_sam

    from edge.perception.models import SAM_DECODER_INPUTS, SAM_DECODER_OUTPUTS
    from models.sam_decoder import SamImageEncoder, SamPromptDecoder

    _progress(f"MobileSAM: building {'TinyViT (random init)' if checkpoint is None else checkpoint}")
    sam = build_mobile_sam(checkpoint).float().eval()
    torch.manual_seed(0)
    enc = SamImageEncoder(sam).eval()
    image = torch.randn(1, 3, 1024, 1024)
    with torch.no_grad():
        emb = enc(image)
    enc_path = out / "sam_encoder.onnx"
    _progress(f"MobileSAM: exporting {enc_path}")
    _onnx_export(enc, (image,), enc_path, ["image"], ["image_embeddings"], None)
    _set_metadata(enc_path, {"anygoal_role": "sam_encoder"})
    _compare(enc_path, {"image": image}, [emb], atol=1e-2)

    dec = SamPromptDecoder(sam).eval()
    coords = torch.tensor([[[100.0, 200.0], [400.0, 500.0]]])
    labels = torch.tensor([[2.0, 3.0]])
    mask_input = torch.zeros(1, 1, 256, 256)
    has_mask = torch.zeros(1)
    orig = torch.tensor([240.0, 424.0])
    args = (emb, coords, labels, mask_input, has_mask, orig)
    with torch.no_grad():
        expected = dec(*args)
    dec_path = out / "sam_decoder.onnx"
    _progress(f"MobileSAM: exporting {dec_path}")
    names = list(SAM_DECODER_INPUTS)
    _onnx_export(
        dec,
        args,
        dec_path,
        names,
        list(SAM_DECODER_OUTPUTS),
        {
            "point_coords": {1: "num_points"},
            "point_labels": {1: "num_points"},
            "masks": {2: "height", 3: "width"},
        },
    )
    _set_metadata(dec_path, {"anygoal_role": "sam_decoder"})
    _compare(dec_path, dict(zip(names, args, strict=True)), list(expected), atol=5e-2)
    return enc_pre, dec_pre


def export_clip(
    checkpoint: str | None, out: Path, keep: bool = False, source: str = "openai"
) -> tuple[dict, dict]:
    image_pre = {
        "side": 224,
        "mean": [0.48145466, 0.4578275, 0.40821073],
        "std": [0.26862954, 0.26130258, 0.27577711],
        "resize": "bicubic, shortest side, centre crop",
    }
    text_pre = {"context_length": 77, "tokenizer": "CLIP BPE (bpe_simple_vocab_16e6)"}
    if _reuse(out / "clip_image.onnx", keep) and _reuse(out / "clip_text.onnx", keep):
        return image_pre, text_pre
    import torch

    from edge.perception.tokenizer import default_tokenizer
    from models.clip_arch import ImageTower, TextTower, load_clip

    _progress(f"CLIP ViT-B/32 ({source}): building {'random init' if checkpoint is None else checkpoint}")
    torch.manual_seed(0)
    clip = load_clip(checkpoint, source)
    image_tower, text_tower = ImageTower(clip).eval(), TextTower(clip).eval()
    images = torch.randn(2, 3, 224, 224)
    tokens = torch.from_numpy(
        default_tokenizer().tokenize(["a photo of a chair", "a red sofa next to a lamp"])
    )
    with torch.no_grad():
        img_emb, txt_emb = image_tower(images), text_tower(tokens)
    ipath, tpath = out / "clip_image.onnx", out / "clip_text.onnx"
    _progress(f"CLIP: exporting {ipath}")
    _onnx_export(
        image_tower,
        (images,),
        ipath,
        ["image"],
        ["image_embeds"],
        {"image": {0: "batch"}, "image_embeds": {0: "batch"}},
    )
    _set_metadata(ipath, {"anygoal_role": "clip_image"})
    _compare(ipath, {"image": images}, [img_emb], atol=1e-3)
    _progress(f"CLIP: exporting {tpath}")
    _onnx_export(
        text_tower,
        (tokens,),
        tpath,
        ["tokens"],
        ["text_embeds"],
        {"tokens": {0: "batch"}, "text_embeds": {0: "batch"}},
    )
    _set_metadata(tpath, {"anygoal_role": "clip_text"})
    _compare(tpath, {"tokens": tokens}, [txt_emb], atol=1e-3)
    return image_pre, text_pre


def yolo_extra(slots: int) -> dict:
    """The detector's manifest fields: a dynamic text-feature count fed exactly, the CLIP it was
    trained with (YOLO-World v2: OpenAI ViT-B/32), FP16, and its engine profile's ranges."""
    return {
        "precision": "fp16",
        "text_clip": "openai",
        "text_slots": "exact",
        "dims": {"height": [320, 640, 640], "width": [320, 640, 640], "num_classes": [1, 8, slots]},
    }


def clip_extra(source: str) -> dict:
    return {"precision": "fp16", "source": source, "dims": {"batch": [1, 4, 16]}}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m models.export", description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--random-init", action="store_true", help="the same architectures without weights (offline)"
    )
    p.add_argument("--yolo-world", help="Ultralytics YOLO-World v2 checkpoint (yolov8s-worldv2.pt)")
    p.add_argument("--mobile-sam", help="MobileSAM checkpoint (mobile_sam.pt)")
    p.add_argument("--clip", help="CLIP ViT-B/32 weights (OpenAI ViT-B-32.pt or an open_clip state dict)")
    p.add_argument(
        "--clip-source",
        choices=("openai", "laion"),
        default="openai",
        help="where the --clip weights come from: openai (QuickGELU; what YOLO-World v2 was trained "
        "with) or laion (open_clip LAION, plain GELU); written into the manifest",
    )
    p.add_argument("--out", default="models", help="directory for the .onnx files and manifest.yaml")
    p.add_argument("--slots", type=int, default=DEFAULT_SLOTS, help="YOLO-World text slots (vocabulary size)")
    p.add_argument("--imgsz", type=int, default=640, help="trace size for YOLO-World (H, W stay dynamic)")
    p.add_argument("--keep-existing", action="store_true", help="reuse .onnx files already in --out")
    args = p.parse_args(argv)
    given = [args.yolo_world, args.mobile_sam, args.clip]
    if not args.random_init and not all(given):
        p.error("give --yolo-world, --mobile-sam and --clip checkpoints, or --random-init")
    if args.random_init and any(given):
        p.error("--random-init builds untrained models; do not combine it with checkpoints")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    from edge.perception.manifest import describe_file, write_manifest

    t0 = time.perf_counter()
    keep = args.keep_existing
    yolo_pre = export_yolo_world(args.yolo_world, out, args.slots, args.imgsz, keep)
    enc_pre, dec_pre = export_mobile_sam(args.mobile_sam, out, keep)
    img_pre, txt_pre = export_clip(args.clip, out, keep, args.clip_source)
    entries = {
        "yolo_world": describe_file(
            "yolo_world", out / "yolo_world.onnx", out, yolo_pre, "open_vocab", yolo_extra(args.slots)
        ),
        "sam_encoder": describe_file(
            "sam_encoder", out / "sam_encoder.onnx", out, enc_pre, extra={"precision": "fp32"}
        ),
        "sam_decoder": describe_file(
            "sam_decoder",
            out / "sam_decoder.onnx",
            out,
            dec_pre,
            extra={"precision": "fp32", "dims": {"num_points": [2, 2, 4]}},
        ),
        "clip_image": describe_file(
            "clip_image", out / "clip_image.onnx", out, img_pre, extra=clip_extra(args.clip_source)
        ),
        "clip_text": describe_file(
            "clip_text", out / "clip_text.onnx", out, txt_pre, extra=clip_extra(args.clip_source)
        ),
    }
    source = "RANDOM INIT (untrained: plumbing and latency only)" if args.random_init else "user checkpoints"
    header = (
        f"# Written by models/export.py ({source}); {time.strftime('%Y-%m-%d %H:%M:%S')}.\n"
        "# Checked at start by the runtime and by `edge models check --manifest THIS_FILE`."
    )
    weights = "RANDOM INIT" if args.random_init else ", ".join(Path(c).name for c in given)
    write_manifest(out / "manifest.yaml", entries, header, weights)
    sizes = {r: round((out / e["file"]).stat().st_size / 2**20, 1) for r, e in entries.items()}
    _progress(f"wrote {out / 'manifest.yaml'} in {time.perf_counter() - t0:.0f} s")
    print(
        json.dumps(
            {"manifest": str(out / "manifest.yaml"), "random_init": args.random_init, "size_mb": sizes}
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
