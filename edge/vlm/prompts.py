"""The four-stage prompt chain (paper Appendix "VLM Prompt Templates"), written from its descriptions,
and the stop confirmation (``CONFIRM_SYSTEM``: not in the paper; ``vlm.confirm_stops``).

Every prompt starts with the GOAT context header (subtask index, goal, modality, remaining budget),
followed by the robot's pose and each marker's map-frame position in metres: a spatial VLM can
ground the letters in metric space with them, and the simulated VLM reads them to know what each
letter points at (``POSE_RE``, ``MARKER_RE`` parse exactly what ``header`` writes).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence

from edge.decision.goals import Goal
from edge.geometry.transforms import Pose2D

POSE_RE = re.compile(r"\[Robot\] x=(-?\d+\.\d+) m, y=(-?\d+\.\d+) m, heading (-?\d+\.\d+) deg")
MARKER_RE = re.compile(r"\b([A-D]) at \((-?\d+\.\d+), (-?\d+\.\d+)\)")
SUBTASK_RE = re.compile(r"\[Mission context\] Subtask (\d+)\.")

PLACEMENT = {
    "bed": "in a bedroom",
    "nightstand": "next to a bed in a bedroom",
    "wardrobe": "in a bedroom",
    "toilet": "in a bathroom",
    "bathtub": "in a bathroom",
    "washbasin": "in a bathroom",
    "sink": "in a kitchen or bathroom",
    "shower": "in a bathroom",
    "towel": "in a bathroom",
    "stove": "in a kitchen",
    "oven": "in a kitchen",
    "refrigerator": "in a kitchen",
    "microwave": "on a kitchen counter",
    "kitchen cabinet": "in a kitchen",
    "dining table": "in a dining room or kitchen",
    "chair": "at a table in a dining room, kitchen or office",
    "sofa": "in a living room",
    "couch": "in a living room",
    "armchair": "in a living room",
    "tv": "in a living room or bedroom",
    "tv stand": "in a living room",
    "coffee table": "in front of a sofa",
    "bookshelf": "in a living room or office",
    "desk": "in an office or bedroom",
    "office chair": "at a desk in an office",
    "filing cabinet": "in an office",
    "plant": "near a window or in a living room",
    "lamp": "beside a bed or sofa",
    "shoe rack": "near the entrance or in a hallway",
    "coat rack": "near the entrance or in a hallway",
    "washing machine": "in a laundry room or bathroom",
    "stair": "in a hallway or stairwell",
    "handrail": "along stairs in a hallway or stairwell",
    "picture": "on a wall in a living room or hallway",
}


def placement_hint(category: str) -> str:
    return PLACEMENT.get(category.strip().lower(), "in the kind of room where people usually keep or use it")


def goal_text(goal: Goal) -> str:
    if goal.modality == "description":
        return f"{goal.category} ({goal.text})"
    if goal.modality == "image":
        return f"the {goal.category} shown in the goal photo"
    return goal.category


def as_written(pose: Pose2D, points: Sequence[tuple[float, float]]):
    """The pose and marker positions exactly as ``header`` writes them (what a reader of the
    prompt knows): metres to 2 decimals, heading to 0.1 degree."""
    heading = round(math.degrees(math.atan2(math.sin(pose.yaw), math.cos(pose.yaw))), 1)
    written = Pose2D(round(pose.x, 2), round(pose.y, 2), math.radians(heading))
    return written, [(round(x, 2), round(y, 2)) for x, y in points]


def header(
    goal: Goal,
    goal_index: int,
    steps_left: int,
    pose: Pose2D | None = None,
    markers: Sequence[tuple[str, tuple[float, float]]] = (),
) -> str:
    text = (
        f"[Mission context] Subtask {goal_index + 1}. Current goal: {goal_text(goal)}. "
        f"Goal given as: {goal.modality}. Remaining budget: {steps_left} steps.\n"
    )
    if pose is not None:
        heading = math.degrees(math.atan2(math.sin(pose.yaw), math.cos(pose.yaw)))
        text += (
            f"[Robot] x={pose.x:.2f} m, y={pose.y:.2f} m, heading {heading:.1f} deg "
            "(map frame: x forward at start, y left, heading counter-clockwise from +x).\n"
        )
    if markers:
        where = "; ".join(f"{letter} at ({x:.2f}, {y:.2f})" for letter, (x, y) in markers)
        text += f"[Markers] Map-frame positions in metres: {where}.\n"
    return text


CAPTION_SYSTEM = (
    "You help a robot find a target object indoors. Describe the current view briefly: "
    "(1) the room type (kitchen, bedroom, living room, bathroom, hallway, stairwell or other); "
    "(2) the main objects you see, with direction and rough distance in metres; "
    "(3) openings such as doors, corridors or stairs, and which directions look unexplored; "
    "(4) whether the target is visible, and if not, whether this room or its objects suggest it is near. "
    "Use three to five sentences."
)

GATE_SYSTEM = (
    "Decide whether the robot should keep exploring in this direction to find the target. "
    "Answer Yes if the detector already reports the target with high confidence, if the room type is where "
    "the target usually is, or if objects that usually sit next to it are visible. Answer No if this room "
    "clearly cannot hold the target. Ignore doors, walls and light switches. "
    "Output ONLY: Yes or No. Nothing else."
)

FRONTIER_SYSTEM = (
    "You see a top-down map: black dots with capital letters A-D are unexplored frontiers, the arrow is "
    "the robot. Should the robot go to a new frontier (Yes) rather than return to a place it has already "
    "seen (No)? Prefer short trips, rooms where the target usually is, avoid dead ends and keep going in "
    "the same direction when it is still promising. Output ONLY: Yes or No. Nothing else."
)

SELECT_SYSTEM = (
    "You see the robot's camera view and a top-down map, both with frontier markers labelled with capital "
    "letters. For each marker estimate how far it is, how likely the target is there given where such "
    "objects are usually found, and how much likelihood each metre of travel buys. "
    "Answer with a single letter, the best marker. Output ONLY the letter."
)


CONFIRM_SYSTEM = (
    "The robot is about to stop because its detector reports the target in front of it, at marker A. "
    "Look at the object at marker A. Answer Yes only if it is the target itself (for a goal photo: the same "
    "object, not just the same kind; for a description: the object described). Answer No if it is a "
    "different object, another instance that does not match, or nothing. "
    "Output ONLY: Yes or No. Nothing else."
)


def gate_user(goal: Goal, detections: tuple[str, ...]) -> str:
    seen = ", ".join(sorted(set(detections))) or "none"
    return (
        f"- Target of navigation: {goal_text(goal)}\n"
        f'- Common-sense placement: A "{goal.category}" is typically found {placement_hint(goal.category)}.\n'
        f"- Scene objects (object detection): {seen}\n"
        "Decision:"
    )


def select_user(goal: Goal, letters: list[str]) -> str:
    return (
        f"Target: {goal_text(goal)}, typically found {placement_hint(goal.category)}. "
        f"Markers: {', '.join(letters)}. Which marker should the robot go to? "
        f"Answer with one of {'/'.join(letters)}."
    )


def confirm_user(goal: Goal) -> str:
    return f"- Target of navigation: {goal_text(goal)}\n- Is the object at marker A the target?\nDecision:"


def caption_user(goal: Goal) -> str:
    return f"Target: {goal_text(goal)}."


def frontier_user(goal: Goal, letters: list[str]) -> str:
    return f"Target: {goal_text(goal)}. Frontier markers: {', '.join(letters)}. Explore a new frontier?"
