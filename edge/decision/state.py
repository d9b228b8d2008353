"""What the agent's policies share: the step's input and output, and the one piece of state they
all read and change, ``GoalState`` (the current goal's session, target and evidence).

``GoalState`` is passed to every policy call explicitly; a policy keeps only what is its own
(a planner cache, a detector's window, a counter) and never reads another policy's attributes.
It is replaced wholesale on a goal switch (``Agent.start_goal``), so nothing of one goal leaks
into the next. Every cell in it is a lattice cell, valid however far the map grows.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from edge.decision.actions import Action
from edge.decision.confirm import Refusal
from edge.decision.goals import GoalSession
from edge.decision.memory import MemoryEntry
from edge.decision.places import Place
from edge.decision.stop_evidence import Sighting
from edge.deferred import Deferred, ImageSource
from edge.geometry.transforms import Pose2D
from edge.mapping.goal_projector import GoalDetection, SourceFrame
from edge.mapping.tiles import Layer, Rect, TileStore

Cell = tuple[int, int]


@dataclass(frozen=True)
class Observation:
    """One synchronised sensor sample. ``goal_detections`` is None when the detector did not run.
    ``detected_on``: where the detections were computed on an older frame, that frame (posed).
    ``rgb`` may be given as a callable, evaluated at its first read (``edge.deferred``): a
    simulator's colour costs nothing on the steps where no judge looks at it."""

    depth: np.ndarray
    pose: Pose2D
    stamp: float
    rgb: ImageSource = Deferred()  # noqa: RUF009 (a descriptor, see edge.deferred)
    goal_detections: tuple[GoalDetection, ...] | None = None
    object_detections: tuple[GoalDetection, ...] = ()
    relevance: float | None = None
    detected_on: SourceFrame | None = None


@dataclass(frozen=True)
class StepResult:
    """``action`` is None when the goal's budget is spent (the subtask ends without a STOP)."""

    action: Action | None
    status: str  # "running", "stopped", "budget_exhausted:<why>"
    target: tuple[int, int] | None  # lattice cell, announced to peers (allocation)
    trace: dict[str, Any] | None = None


@dataclass
class Target:
    cell: Cell  # lattice cell
    kind: str  # "frontier", "revisit", "goal", "memory"
    score: float = 0.0


@dataclass
class GoalState:
    """Everything about the current goal that changes between steps; replaced wholesale on a goal switch."""

    session: GoalSession
    seen: TileStore  # lattice cells in view since this goal started (for re-visiting)
    target: Target | None = None
    last_eval: int | None = None
    force_eval: str | None = None
    blacklist: list[Cell] = dataclasses.field(default_factory=list)  # targets that proved unreachable
    exhausted: list[Cell] = dataclasses.field(default_factory=list)  # frontiers that stayed, reached
    memory_target: MemoryEntry | None = None
    goal_index: int = 0
    sightings: list[Sighting] = dataclasses.field(default_factory=list)  # this goal's accepted detections
    goal_hold_until: int | None = None  # no driving to goal candidates before this step (shuttled there)
    refused: list[Refusal] = dataclasses.field(default_factory=list)  # stops the judge said No to
    places: list[Place] = dataclasses.field(default_factory=list)  # candidates and their views (verify)
    # per detector frame, the coarse cells of each detection under another label (verify.rival_ratio):
    # kept from the goal's start, so what a candidate was called before its first goal detection counts
    rival_frames: list[tuple[frozenset[tuple[int, int]], ...]] = dataclasses.field(default_factory=list)
    # spots the judge said No to once and was asked about again (vlm.confirm_second_look)
    asked_again: list[tuple[float, float]] = dataclasses.field(default_factory=list)


def bool_store(geometry) -> TileStore:
    """An empty tiled boolean layer ``on`` over the map's lattice (``MapGeometry``)."""
    return TileStore(geometry.tile, {"on": Layer(np.bool_, False)}, geometry.limit)


def mark_seen(st: GoalState | None, frame) -> None:
    """Add a frame's visible cells (``ProjectedFrame``, or None) to what this goal has seen."""
    if st is not None and frame is not None and frame.visible.size:
        seen = st.seen
        w = seen.read(frame.window)
        w["on"] |= frame.visible
        seen.write(frame.window, w, frame.visible)


def point(cell: Cell) -> Rect:
    return (cell[0], cell[0] + 1, cell[1], cell[1] + 1)


def cells_rect(rows: np.ndarray, cols: np.ndarray) -> Rect:
    return (int(rows.min()), int(rows.max()) + 1, int(cols.min()), int(cols.max()) + 1)
