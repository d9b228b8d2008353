"""The model manifest: which ONNX files the robot runs, their hashes, signatures and preprocessing.

``models/manifest.yaml`` names five roles (``ROLES``). Each entry gives the file (relative to the
manifest), its sha256, every input and output with shape and dtype, and the preprocessing
constants the runtime must apply. ``check_manifest`` validates the files on disk and returns one
line per problem; ``check_signature`` compares a loaded session with its entry. The runtime runs
both at start (``build_perception``), ``edge models check`` runs them for a person.

A shape dimension is an integer (must match exactly) or a name (any size; the graph may be
dynamic there or fixed). ``dims`` gives each named dimension its range ``[min, opt, max]``: the
TensorRT optimisation profile, so an engine is built once per model and never rebuilt at run time.

Per model also: ``precision`` (``fp16`` or ``fp32``; TensorRT only: MobileSAM's encoder is known to
break under FP16, so the SAM models default to fp32, the detector and CLIP to fp16); the CLIP towers'
``source`` and the detector's ``text_clip`` (``openai`` or ``laion``: YOLO-World v2 was trained on
OpenAI ViT-B/32 text features, and another CLIP's features make its scores wrong); and the
detector's ``text_slots`` (``exact``: a dynamic number of text features, fed exactly the vocabulary;
``padded``: a fixed count, unused slots zero, accepted only when stated, with a warning, because
YOLO-World's text-guided neck still sees the zero slots).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from edge.config.paths import expand_home
from edge.perception.errors import ModelError

ROLES = ("yolo_world", "sam_encoder", "sam_decoder", "clip_image", "clip_text")
DTYPES = ("float32", "float16", "int64", "int32", "uint8", "bool")
# onnxruntime's type strings for the dtypes above.
ORT_DTYPES = {
    "tensor(float)": "float32",
    "tensor(float16)": "float16",
    "tensor(int64)": "int64",
    "tensor(int32)": "int32",
    "tensor(uint8)": "uint8",
    "tensor(bool)": "bool",
}
YOLO_KINDS = ("open_vocab", "fixed_vocab")
PRECISIONS = ("fp16", "fp32")
DEFAULT_PRECISION = {
    "yolo_world": "fp16",
    "sam_encoder": "fp32",
    "sam_decoder": "fp32",
    "clip_image": "fp16",
    "clip_text": "fp16",
}
CLIP_SOURCES = ("openai", "laion")
TEXT_SLOTS = ("exact", "padded")


@dataclass(frozen=True)
class TensorSpec:
    name: str
    shape: tuple[int | str, ...]
    dtype: str

    def describe(self) -> str:
        return f"{self.name} [{', '.join(str(d) for d in self.shape)}] {self.dtype}"


@dataclass(frozen=True)
class ModelSpec:
    role: str
    path: Path
    sha256: str | None
    inputs: tuple[TensorSpec, ...]
    outputs: tuple[TensorSpec, ...]
    preprocess: dict[str, Any] = field(default_factory=dict)
    kind: str | None = None  # yolo_world only: open_vocab (txt_feats input) or fixed_vocab
    precision: str = "fp32"
    clip_source: str | None = None  # clip towers: their source; yolo_world: the CLIP it was trained on
    text_slots: str | None = None  # yolo_world open_vocab: exact (dynamic N) or padded (fixed N)
    dims: dict[str, tuple[int, int, int]] = field(default_factory=dict)  # name -> (min, opt, max)

    def input(self, name: str) -> TensorSpec:
        return next(t for t in self.inputs if t.name == name)


@dataclass(frozen=True)
class Manifest:
    path: Path
    models: dict[str, ModelSpec]
    weights: str = "unknown"  # where the weights came from (the export writes it: every report names it)

    def __getitem__(self, role: str) -> ModelSpec:
        return self.models[role]


def _tensor(where: str, doc: Any) -> TensorSpec:
    if not isinstance(doc, dict) or not {"name", "shape", "dtype"} <= set(doc):
        raise ModelError(f"{where}: expected a mapping with name, shape and dtype, got {doc!r}")
    shape = doc["shape"]
    if not isinstance(shape, list) or not all(
        (isinstance(d, int) and not isinstance(d, bool) and d > 0) or (isinstance(d, str) and d)
        for d in shape
    ):
        raise ModelError(f"{where}.shape: expected a list of positive integers or names, got {shape!r}")
    if doc["dtype"] not in DTYPES:
        raise ModelError(f"{where}.dtype: expected one of {', '.join(DTYPES)}, got {doc['dtype']!r}")
    return TensorSpec(str(doc["name"]), tuple(shape), doc["dtype"])


def load_manifest(path: str | Path) -> Manifest:
    """Parse and validate the manifest's structure (not the files); raises ModelError."""
    try:
        path = expand_home(path, "manifest")
    except ValueError as exc:
        raise ModelError(str(exc)) from None
    if not path.is_file():
        raise ModelError(f"{path}: manifest not found (set perception.manifest, or run models/export.py)")
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise ModelError(f"{path}: not a readable YAML manifest ({str(exc).splitlines()[0]})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("models"), dict):
        raise ModelError(f"{path}: expected a top-level 'models' mapping")
    models = {}
    for role in ROLES:
        entry = doc["models"].get(role)
        where = f"{path}: models.{role}"
        if not isinstance(entry, dict):
            raise ModelError(f"{where}: missing (the manifest needs {', '.join(ROLES)})")
        for key in ("file", "inputs", "outputs"):
            if key not in entry:
                raise ModelError(f"{where}.{key}: missing")
        sha = entry.get("sha256")
        if sha is not None and (not isinstance(sha, str) or len(sha) != 64):
            raise ModelError(f"{where}.sha256: expected 64 hex digits or null, got {sha!r}")
        kind = entry.get("kind")
        if role == "yolo_world" and kind not in YOLO_KINDS:
            raise ModelError(f"{where}.kind: expected one of {', '.join(YOLO_KINDS)}, got {kind!r}")
        for key in ("inputs", "outputs"):
            if not isinstance(entry[key], list) or not entry[key]:
                raise ModelError(f"{where}.{key}: expected a non-empty list")
        pre = entry.get("preprocess") or {}
        if not isinstance(pre, dict):
            raise ModelError(f"{where}.preprocess: expected a mapping, got {pre!r}")
        precision = entry.get("precision", DEFAULT_PRECISION[role])
        if precision not in PRECISIONS:
            raise ModelError(f"{where}.precision: expected one of {', '.join(PRECISIONS)}, got {precision!r}")
        source_key = "text_clip" if role == "yolo_world" else "source"
        source = entry.get(source_key)
        if source is not None and source not in CLIP_SOURCES:
            raise ModelError(
                f"{where}.{source_key}: expected one of {', '.join(CLIP_SOURCES)}, got {source!r}"
            )
        slots = entry.get("text_slots")
        if slots is not None and slots not in TEXT_SLOTS:
            raise ModelError(f"{where}.text_slots: expected one of {', '.join(TEXT_SLOTS)}, got {slots!r}")
        models[role] = ModelSpec(
            role=role,
            path=(path.parent / str(entry["file"])).resolve(),
            sha256=sha.lower() if sha else None,
            inputs=tuple(_tensor(f"{where}.inputs[{i}]", t) for i, t in enumerate(entry["inputs"])),
            outputs=tuple(_tensor(f"{where}.outputs[{i}]", t) for i, t in enumerate(entry["outputs"])),
            preprocess=dict(pre),
            kind=kind,
            precision=precision,
            clip_source=source if role in ("yolo_world", "clip_image", "clip_text") else None,
            text_slots=slots,
            dims=_dims(f"{where}.dims", entry.get("dims")),
        )
    return Manifest(path, models, str(doc.get("weights") or "unknown"))


def _dims(where: str, doc: Any) -> dict[str, tuple[int, int, int]]:
    if doc is None:
        return {}
    if not isinstance(doc, dict):
        raise ModelError(f"{where}: expected a mapping of dimension name -> [min, opt, max], got {doc!r}")
    out = {}
    for name, rng in doc.items():
        ok = isinstance(rng, list) and len(rng) == 3 and all(type(v) is int and v > 0 for v in rng)
        if not ok or not rng[0] <= rng[1] <= rng[2]:
            raise ModelError(
                f"{where}.{name}: expected [min, opt, max] positive integers in order, got {rng!r}"
            )
        out[str(name)] = (rng[0], rng[1], rng[2])
    return out


def check_clip_sources(manifest: Manifest) -> tuple[list[str], list[str]]:
    """(problems, warnings): the detector's text features must come from the CLIP it was trained
    with (a refusal otherwise); a matcher CLIP of another source only weakens matching (a warning)."""
    m = manifest.models
    want = m["yolo_world"].clip_source if m["yolo_world"].kind == "open_vocab" else None
    problems, warnings = [], []
    if want is None:
        return problems, warnings
    text = m["clip_text"].clip_source
    if text is None:
        warnings.append(
            f"{manifest.path}: models.clip_text.source is not stated; assuming it is models.yolo_world."
            f"text_clip ({want!r}) (re-export with python -m models.export --clip-source)"
        )
    elif text != want:
        problems.append(
            f"{manifest.path}: models.clip_text.source = {text!r} but models.yolo_world.text_clip = "
            f"{want!r}: the detector's text features must come from the CLIP it was trained with "
            f"(export the CLIP with --clip-source {want})"
        )
    image = m["clip_image"].clip_source
    if image is not None and image != want:
        warnings.append(
            f"{manifest.path}: models.clip_image.source = {image!r} differs from the detector's CLIP "
            f"({want!r}): matching and relevance use another embedding space than detection"
        )
    return problems, warnings


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def check_files(manifest: Manifest) -> list[str]:
    """Missing files and hash mismatches, one line each (signatures need a session: ``check_signature``)."""
    problems = []
    for role, spec in manifest.models.items():
        if not spec.path.is_file():
            problems.append(f"{spec.path}: missing (manifest models.{role}.file)")
        elif spec.sha256 is None:
            problems.append(f"{spec.path}: no sha256 in the manifest (models.{role}.sha256)")
        else:
            actual = sha256_file(spec.path)
            if actual != spec.sha256:
                problems.append(
                    f"{spec.path}: sha256 {actual[:12]}... does not match the manifest's "
                    f"{spec.sha256[:12]}... (models.{role}.sha256)"
                )
    return problems


def _dims_match(want: tuple[int | str, ...], got: list[Any]) -> bool:
    if len(want) != len(got):
        return False
    return all(isinstance(w, str) or not isinstance(g, int) or w == g for w, g in zip(want, got, strict=True))


def check_signature(spec: ModelSpec, session: Any) -> list[str]:
    """Compare a session's inputs and outputs (by name) with the manifest entry, one line per problem."""
    problems = []
    for side, wanted, actual in (
        ("inputs", spec.inputs, session.get_inputs()),
        ("outputs", spec.outputs, session.get_outputs()),
    ):
        by_name = {a.name: a for a in actual}
        for i, t in enumerate(wanted):
            a = by_name.get(t.name)
            where = f"{spec.path}: {side[:-1]} '{t.name}' (models.{spec.role}.{side}[{i}])"
            if a is None:
                have = ", ".join(sorted(by_name)) or "none"
                problems.append(f"{where}: not in the graph (it has {have})")
                continue
            dtype = ORT_DTYPES.get(a.type, a.type)
            if dtype != t.dtype:
                problems.append(f"{where}: dtype {dtype} in the graph, manifest says {t.dtype}")
            if not _dims_match(t.shape, list(a.shape)):
                problems.append(f"{where}: shape {list(a.shape)} in the graph, manifest says {list(t.shape)}")
        if side == "inputs":
            extra = sorted(set(by_name) - {t.name for t in wanted})
            if extra:
                problems.append(
                    f"{spec.path}: graph inputs {', '.join(extra)} are not in the manifest "
                    f"(models.{spec.role}.inputs)"
                )
    return problems


def _dim(d: Any, role: str, k: int) -> int | str:
    if isinstance(d, int) and d > 0:
        return d
    return d if isinstance(d, str) and d else f"{role}_dim{k}"


def describe_file(
    role: str,
    path: Path,
    manifest_dir: Path,
    preprocess: dict[str, Any] | None = None,
    kind: str | None = None,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """A manifest entry read off a real file: its sha256 and the signature onnxruntime sees;
    ``extra`` adds the fields the file cannot say (precision, source, text_slots, dims)."""
    import onnxruntime as ort

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])

    def tensors(items):
        return [
            {
                "name": t.name,
                "shape": [_dim(d, t.name, k) for k, d in enumerate(t.shape)],
                "dtype": ORT_DTYPES.get(t.type, t.type),
            }
            for t in items
        ]

    entry: dict[str, Any] = {
        "file": str(Path(path).resolve().relative_to(Path(manifest_dir).resolve())),
        "sha256": sha256_file(Path(path)),
    }
    if kind is not None:
        entry["kind"] = kind
    entry["inputs"] = tensors(sess.get_inputs())
    entry["outputs"] = tensors(sess.get_outputs())
    entry["preprocess"] = dict(preprocess or {})
    entry.update(extra or {})
    return entry


def write_manifest(
    path: Path, entries: dict[str, dict[str, Any]], header: str = "", weights: str = "unknown"
) -> None:
    """Write ``entries`` (role -> entry) as the manifest YAML, roles in canonical order."""
    doc = {"version": 1, "weights": weights, "models": {r: entries[r] for r in ROLES if r in entries}}
    text = yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=110)
    Path(path).write_text((header.rstrip() + "\n" if header else "") + text, encoding="utf-8")
