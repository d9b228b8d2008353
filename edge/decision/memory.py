"""Object memory: every confident detection is remembered, so a later goal for something already
seen is driven to directly instead of re-explored (beyond the paper; ``memory.enabled: false``
reproduces it). A remembered place that turns out empty on arrival is forgotten."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from edge.config.schema import MemoryConfig
from edge.decision.goals import Goal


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
        """Object goals match by name (any instance will do); image and description goals need
        one exact instance, so only an embedding similarity above the threshold matches them."""
        best, best_key = None, None
        for e in self.entries:
            if goal.modality == "object":
                if e.label != goal.label:
                    continue
                key = e.confidence
            else:
                if goal.embedding is None or e.embedding is None:
                    continue
                g = np.asarray(goal.embedding, dtype=np.float64)
                sim = float(g @ e.embedding / (np.linalg.norm(g) * np.linalg.norm(e.embedding) + 1e-12))
                if sim < self.cfg.match_threshold:
                    continue
                key = sim
            if best_key is None or key > best_key:
                best, best_key = e, key
        return best

    def forget(self, entry: MemoryEntry) -> None:
        self.entries = [e for e in self.entries if e is not entry]

    # --- lifelong checkpoints -------------------------------------------------------------------

    def export_state(self) -> tuple[dict, dict[str, np.ndarray]]:
        """(JSON-able meta, arrays): one meta record per entry, embeddings as arrays."""
        entries, arrays = [], {}
        for i, e in enumerate(self.entries):
            entries.append(
                {
                    "label": e.label,
                    "x": e.x,
                    "y": e.y,
                    "confidence": e.confidence,
                    "step": e.step,
                    "sightings": e.sightings,
                    "embedding": e.embedding is not None,
                }
            )
            if e.embedding is not None:
                arrays[f"embedding_{i}"] = np.asarray(e.embedding, dtype=np.float64)
        return {"kind": "object-memory/1", "entries": entries}, arrays

    def import_state(self, meta: dict, arrays: dict[str, np.ndarray]) -> None:
        if meta.get("kind") != "object-memory/1":
            raise ValueError(f"object memory state kind {meta.get('kind')!r}, expected 'object-memory/1'")
        entries = []
        for i, rec in enumerate(meta.get("entries", [])):
            emb = None
            if rec.get("embedding"):
                if f"embedding_{i}" not in arrays:
                    raise ValueError(f"object memory entry {i} ({rec.get('label')!r}) lacks its embedding")
                emb = np.asarray(arrays[f"embedding_{i}"], dtype=np.float64)
            entries.append(
                MemoryEntry(
                    str(rec["label"]),
                    float(rec["x"]),
                    float(rec["y"]),
                    float(rec["confidence"]),
                    int(rec["step"]),
                    emb,
                    int(rec["sightings"]),
                )
            )
        self.entries = entries
