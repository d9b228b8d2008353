"""Object memory: every confident detection is remembered, so a later goal for something already
seen is driven to directly instead of re-explored (beyond the paper; ``memory.enabled: false``
reproduces it). A remembered place that turns out empty on arrival is forgotten. Entries are world
coordinates of the map frame, which never moves, so they stay valid however far the map grows."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from edge.config.schema import MemoryConfig
from edge.decision.goals import Goal

MEMORY_FORMAT = "anygoal-object-memory/1"


@dataclass
class MemoryEntry:
    label: str
    x: float
    y: float
    confidence: float
    step: int
    embedding: np.ndarray | None = None
    sightings: int = 1


class ObjectMemory:
    def __init__(self, cfg: MemoryConfig):
        self.cfg = cfg
        self.entries: list[MemoryEntry] = []

    def remember(
        self,
        label: str,
        x: float,
        y: float,
        confidence: float,
        step: int,
        embedding: np.ndarray | None = None,
    ) -> None:
        if confidence < self.cfg.min_confidence:
            return
        label = label.strip().lower()
        for e in self.entries:
            if e.label == label and math.hypot(e.x - x, e.y - y) <= self.cfg.merge_radius_m:
                n = e.sightings
                e.x, e.y = (e.x * n + x) / (n + 1), (e.y * n + y) / (n + 1)
                e.sightings = n + 1
                e.confidence = max(e.confidence, confidence)
                e.step = step
                if embedding is not None:
                    e.embedding = (
                        embedding if e.embedding is None else (e.embedding * n + embedding) / (n + 1)
                    )
                return
        self.entries.append(MemoryEntry(label, x, y, confidence, step, embedding))

    def match(self, goal: Goal) -> MemoryEntry | None:
        """Object goals match by name (any instance will do). Image and description goals need one
        exact instance of their category: an image goal matches an entry whose (CLIP image)
        embedding is within the threshold of the photo's; a description goal (a text embedding,
        whose cosines with image embeddings live on another scale) takes the entry of its category
        that its text ranks highest."""
        best, best_key = None, None
        for e in self.entries:
            if goal.modality == "object":
                if e.label != goal.label:
                    continue
                key = e.confidence
            else:
                if goal.embedding is None or e.embedding is None or (e.label and e.label != goal.label):
                    continue
                g = np.asarray(goal.embedding, dtype=np.float64)
                sim = float(g @ e.embedding / (np.linalg.norm(g) * np.linalg.norm(e.embedding) + 1e-12))
                if goal.modality == "image" and sim < self.cfg.match_threshold:
                    continue
                key = sim
            if best_key is None or key > best_key:
                best, best_key = e, key
        return best

    def forget(self, entry: MemoryEntry) -> None:
        self.entries = [e for e in self.entries if e is not entry]

    # --- checkpoints -------------------------------------------------------------------------

    def export_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """(JSON-able metadata, named arrays): every entry; embeddings as one float64 array (rows
        in entry order, ``embedding_row`` -1 where an entry has none). No pickle."""
        rows = []
        emb = []
        for e in self.entries:
            k = -1
            if e.embedding is not None:
                k = len(emb)
                emb.append(np.asarray(e.embedding, dtype=np.float64).ravel())
            rows.append(
                {
                    "label": e.label,
                    "x": float(e.x),
                    "y": float(e.y),
                    "confidence": float(e.confidence),
                    "step": int(e.step),
                    "sightings": int(e.sightings),
                    "embedding_row": k,
                }
            )
        dims = {v.size for v in emb}
        if len(dims) > 1:
            raise ValueError(f"object memory: embeddings of different sizes {sorted(dims)} cannot be stored")
        arrays = {
            "embeddings": np.stack(emb) if emb else np.zeros((0, 0), dtype=np.float64),
        }
        return {"format": MEMORY_FORMAT, "entries": rows}, arrays

    def import_state(self, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        """Replace the entries with a checkpoint's. Raises ValueError naming the bad field first."""
        where = "object memory state"
        if not isinstance(meta, dict) or meta.get("format") != MEMORY_FORMAT:
            got = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
            raise ValueError(f"{where}: format {got!r} is not {MEMORY_FORMAT!r}")
        emb = np.asarray(arrays.get("embeddings", np.zeros((0, 0), np.float32)))
        if emb.ndim != 2 or not np.issubdtype(emb.dtype, np.floating) or not np.isfinite(emb).all():
            raise ValueError(
                f"{where}: 'embeddings' must be a finite 2-D float array, got {emb.dtype} {emb.shape}"
            )
        entries = []
        for i, row in enumerate(meta.get("entries", [])):
            try:
                label = str(row["label"])
                x, y, conf = float(row["x"]), float(row["y"]), float(row["confidence"])
                step, seen, k = int(row["step"]), int(row["sightings"]), int(row["embedding_row"])
            except (KeyError, TypeError, ValueError) as exc:
                raise ValueError(f"{where}: entry {i} is malformed ({exc!r})") from None
            if not all(math.isfinite(v) for v in (x, y, conf)) or not 0.0 <= conf <= 1.0 or seen < 1:
                raise ValueError(f"{where}: entry {i} ({label!r}) has an out-of-range value")
            if not -1 <= k < emb.shape[0]:
                raise ValueError(f"{where}: entry {i} ({label!r}) names embedding row {k} of {emb.shape[0]}")
            vec = None if k < 0 else emb[k].astype(np.float64)
            entries.append(MemoryEntry(label, x, y, conf, step, vec, seen))
        self.entries = entries
