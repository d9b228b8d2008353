"""Goals and the lifelong goal stream: what to find, and how much each search may spend."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MODALITIES = ("object", "image", "description")


@dataclass(frozen=True)
class Goal:
    """One subtask. ``category`` is the object name (GOAT carries it for every modality);
    ``embedding`` is the goal's CLIP embedding (image or text) where perception provides one."""

    modality: str
    category: str
    text: str | None = None
    image: np.ndarray | None = None
    embedding: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.modality not in MODALITIES:
            raise ValueError(f"Goal.modality must be one of {', '.join(MODALITIES)}, got {self.modality!r}")
        if not self.category or not self.category.strip():
            raise ValueError("Goal.category must be a non-empty object name")
        if self.modality == "description" and not (self.text and self.text.strip()):
            raise ValueError(f"a description goal needs Goal.text (category {self.category!r})")
        if self.modality == "image" and self.image is None:
            raise ValueError(f"an image goal needs Goal.image (category {self.category!r})")

    @property
    def label(self) -> str:
        return self.category.strip().lower()

    def describe(self) -> str:
        if self.modality == "description":
            return f"description: {self.text}"
        return f"{self.modality}: {self.category}"


@dataclass
class GoalSession:
    """Budget bookkeeping for the current goal; time comes from observation stamps (injected)."""

    goal: Goal
    start_stamp: float
    max_steps: int
    max_wall_s: float | None
    steps: int = 0

    def exhausted(self, stamp: float) -> str | None:
        if self.steps >= self.max_steps:
            return "step_budget"
        if self.max_wall_s is not None and stamp - self.start_stamp >= self.max_wall_s:
            return "wall_clock"
        return None
