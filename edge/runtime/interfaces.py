"""The runtime's seams: what sources, sinks, the ROS node and the recorder exchange with the pipeline.

Kept stable on purpose: the RealSense sources, the ROS 2 node and the MCAP recorder are written
against this file alone.

Threading. The pipeline runs on one asyncio loop. Sources are async iterators; a source whose SDK
blocks or calls back from its own thread (``rs.pipeline.wait_for_frames``, rclpy callbacks) hands
items to the loop with :class:`ThreadBridge` (thread-safe, bounded, newest-wins). Sinks, the
e-stop and event hooks are called on the loop thread and must return at once (publish, or queue
the work for a thread of their own).

Time. Every ``stamp`` is seconds on one clock shared by frames and poses: ROS time (Unix epoch)
on the robot, the simulator's clock in simulation. A source converts device time at the edge.
Frames and poses are associated by these stamps; freshness (the 0.5 s hold) is judged by when
samples *arrive*, on the runtime's own clock, so an offset between the two clocks cannot hold the
robot or keep it moving.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import math
import re
import threading
from collections.abc import AsyncIterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from edge.config.paths import expand_home
from edge.config.schema import GoalsConfig
from edge.decision.actions import Action
from edge.decision.goals import MODALITIES, Goal
from edge.deferred import Deferred, ImageSource, pending
from edge.geometry.intrinsics import Intrinsics
from edge.geometry.transforms import Pose2D
from edge.perception.interface import PerceptionOutput

# --- samples -------------------------------------------------------------------------------


@dataclass(frozen=True)
class PoseSample:
    """base_link in the map frame at ``stamp``."""

    pose: Pose2D
    stamp: float


@dataclass(frozen=True)
class CameraFrame:
    """One aligned RGB-D frame as the camera delivered it.

    ``depth`` is aligned to colour (same pixel grid as ``rgb``) and described by ``intrinsics``.
    ``seq`` increases strictly per source. ``pose``: a source that knows the pose at exactly this
    frame (the simulator, a replay) attaches it; the runtime adds it to its pose buffer, so such a
    source needs no separate pose source. ``instance`` exists only in simulation (ground-truth ids
    for the simulator's perception; real perception never sees it). ``rgb`` may be deferred
    (``edge.deferred``): its alignment is then checked by whoever reads it, not here.
    """

    rgb: ImageSource = Deferred(required=True)  # noqa: RUF009 (a descriptor); (H, W, 3) uint8 RGB
    depth: np.ndarray  # (H, W) float32 metres, 0 = no return
    stamp: float
    intrinsics: Intrinsics
    seq: int
    pose: PoseSample | None = None
    instance: np.ndarray | None = None

    def __post_init__(self) -> None:
        d = self.depth
        if not isinstance(d, np.ndarray) or d.ndim != 2:
            raise ValueError(f"CameraFrame.depth must be a 2-D array, got {getattr(d, 'shape', type(d))}")
        if d.shape != (self.intrinsics.height, self.intrinsics.width):
            raise ValueError(
                f"CameraFrame.depth is {d.shape[1]}x{d.shape[0]} but the intrinsics describe "
                f"{self.intrinsics.width}x{self.intrinsics.height}"
            )
        if not pending(self, "rgb") and self.rgb is not None and self.rgb.shape[:2] != d.shape:
            raise ValueError(f"CameraFrame.rgb {self.rgb.shape} is not aligned to depth {d.shape}")
        if not math.isfinite(self.stamp):
            raise ValueError(f"CameraFrame.stamp must be finite, got {self.stamp!r}")


# --- goals ---------------------------------------------------------------------------------


class GoalError(ValueError):
    """A malformed goal. ``reason`` is the one line the runtime logs (and a ROS service returns);
    the runtime rejects the goal and goes on."""

    def __init__(self, reason: str, source: str = ""):
        reason = printable(reason, 300)
        super().__init__(f"{source}: {reason}" if source else reason)
        self.reason = reason
        self.source = source


IMAGE_GOAL_MIN_SIDE = 16
MAX_TEXT_CHARS = GoalsConfig().max_text_chars  # the schema's default (goals.max_text_chars)
# Control characters and the bidirectional overrides/isolates that can make a log line lie.
_UNSAFE = re.compile("[\x00-\x1f\x7f-\x9f\u061c\u200e\u200f\u202a-\u202e\u2066-\u2069]")


def printable(text: str, limit: int = 200) -> str:
    """``text`` as it may be logged or echoed: unsafe characters dropped, at most ``limit`` chars."""
    clean = _UNSAFE.sub("", text)
    return clean if len(clean) <= limit else clean[:limit] + f"... ({len(text)} chars)"


def _show(value: Any) -> str:
    return printable(repr(value), 60)


GOAL_KEYS = {"object", "description", "image", "name", "id", "max_steps", "max_wall_s", "preempt"}


@dataclass(frozen=True)
class GoalRequest:
    """A validated goal as it arrived, with everything needed to start it (an image goal's pixels
    are loaded at parse time, so a request that parsed can always start).

    ``name`` is the object category (the detector's vocabulary and the object memory's label).
    ``max_steps`` / ``max_wall_s`` override the profile's per-goal caps; ``preempt`` ends the
    current goal and clears the queue instead of queueing behind it.
    """

    kind: str  # "object" | "description" | "image"
    name: str
    text: str | None = None
    image: np.ndarray | None = field(default=None, repr=False)  # (H, W, 3) uint8 RGB
    image_path: str | None = None
    goal_id: str = ""
    max_steps: int | None = None
    max_wall_s: float | None = None
    preempt: bool = False
    source: str = ""

    def to_goal(self) -> Goal:
        return Goal(self.kind, self.name, text=self.text, image=self.image)

    def describe(self) -> str:
        """One line for logs and status: unsafe characters dropped, long text cut."""
        what = {"object": self.name, "description": self.text, "image": self.image_path or "<image>"}
        text = f"{self.kind}: {what[self.kind]}" + (f" [{self.goal_id}]" if self.goal_id else "")
        return printable(text)

    def to_record(self) -> dict[str, Any]:
        """JSON-able description (the image itself is not included; see ``image``)."""
        return {
            "kind": self.kind,
            "name": self.name,
            "text": self.text,
            "image_path": self.image_path,
            "image_shape": None if self.image is None else list(self.image.shape),
            "id": self.goal_id,
            "max_steps": self.max_steps,
            "max_wall_s": self.max_wall_s,
            "preempt": self.preempt,
            "source": self.source,
        }


def parse_goal(
    raw: Any, source: str = "", base_dir: str | Path | None = None, max_text_chars: int = MAX_TEXT_CHARS
) -> GoalRequest:
    """Validate one goal from a goals file, a ROS message or the API; raise GoalError with the reason.

    Accepted forms:
      - ``"chair"``: an object goal (a bare name; also JSON/YAML text of a mapping, as a
        ``std_msgs/String`` carries it);
      - ``{"object": "chair"}``;
      - ``{"description": "the red chair by the window", "name": "chair"}``;
      - ``{"image": "photos/mug.jpg" | ndarray, "name": "mug"}``;
      plus optional ``id``, ``max_steps``, ``max_wall_s``, ``preempt``.
    ``name`` is required for object goals; a description without one uses its sentence as the
    detector prompt, an image without one is labelled "object". Relative image paths resolve
    against ``base_dir`` (the goals file's folder). A name or description longer than
    ``max_text_chars`` is rejected (and never echoed whole into a log line).
    """
    if isinstance(raw, GoalRequest):
        return raw
    if isinstance(raw, (str, bytes)) and len(raw) > 8 * max_text_chars + 1024:
        raise GoalError(f"goal text is {len(raw)} characters, over the limit for a goal", source)
    if isinstance(raw, bytes):
        try:
            raw = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise GoalError(f"goal is not UTF-8 text ({exc.reason})", source) from None
    if isinstance(raw, str):
        raw = _goal_from_text(raw, source)
    if not isinstance(raw, Mapping):
        raise GoalError(f"a goal must be a name or a mapping, got {type(raw).__name__}", source)
    unknown = sorted(set(map(str, raw)) - GOAL_KEYS)
    if unknown:
        allowed = ", ".join(sorted(GOAL_KEYS))
        raise GoalError(f"unknown goal key(s) {', '.join(unknown)}; allowed: {allowed}", source)
    kinds = [k for k in MODALITIES if k in raw]
    if len(kinds) != 1:
        raise GoalError(
            "a goal needs exactly one of 'object', 'description', 'image'"
            + (f" (got {', '.join(kinds)})" if kinds else ""),
            source,
        )
    kind = kinds[0]
    for key in ("object", "description", "name"):
        value = raw.get(key)
        if isinstance(value, str) and len(value) > max_text_chars:
            raise GoalError(
                f"goal '{key}' is {len(value)} characters, over goals.max_text_chars ({max_text_chars})",
                source,
            )
    name = raw.get("name")
    if name is not None and (not isinstance(name, str) or not name.strip()):
        raise GoalError(f"goal 'name' must be non-empty text, got {_show(name)}", source)
    text = image = path = None
    if kind == "object":
        obj = raw["object"]
        if not isinstance(obj, str) or not obj.strip():
            raise GoalError(f"'object' must be a non-empty object name, got {_show(obj)}", source)
        if name is not None and name.strip() != obj.strip():
            raise GoalError(f"'object' {_show(obj)} and 'name' {_show(name)} disagree", source)
        name = obj
    elif kind == "description":
        text = raw["description"]
        if not isinstance(text, str) or not text.strip():
            raise GoalError(f"'description' must be a non-empty sentence, got {_show(text)}", source)
        text = text.strip()
        name = name or text
    else:
        image, path = _goal_image(raw["image"], source, base_dir)
        name = name or "object"
    return GoalRequest(
        kind=kind,
        name=name.strip(),
        text=text,
        image=image,
        image_path=path,
        goal_id=_opt_id(raw.get("id"), source),
        max_steps=_opt_number(raw, "max_steps", int, 1, source),
        max_wall_s=_opt_number(raw, "max_wall_s", float, 1e-3, source),
        preempt=_opt_bool(raw.get("preempt", False), source),
        source=source,
    )


def _goal_from_text(text: str, source: str) -> Any:
    s = text.strip()
    if not s:
        raise GoalError("empty goal", source)
    if s[0] in "{[":
        try:
            return json.loads(s)
        except json.JSONDecodeError as exc:
            raise GoalError(f"goal is not valid JSON ({exc.msg} at column {exc.colno})", source) from None
    if ":" in s or "\n" in s:  # a YAML mapping written inline ("object: chair")
        import yaml

        try:
            return yaml.safe_load(s)
        except yaml.YAMLError as exc:
            raise GoalError(f"goal is not valid YAML ({str(exc).splitlines()[0]})", source) from None
    return {"object": s}


def _goal_image(value: Any, source: str, base_dir) -> tuple[np.ndarray, str | None]:
    if isinstance(value, np.ndarray):
        img, path = value, None
    elif isinstance(value, str) and value.strip():
        try:
            p = expand_home(value, "image goal path")
        except ValueError as exc:
            raise GoalError(str(exc), source) from None
        if not p.is_absolute() and base_dir is not None:
            p = Path(base_dir) / p
        if not p.is_file():
            raise GoalError(f"image goal file {str(p)!r} does not exist", source)
        import cv2

        bgr = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if bgr is None:
            raise GoalError(f"image goal file {str(p)!r} is not a readable image", source)
        img, path = np.ascontiguousarray(bgr[:, :, ::-1]), str(p)
    else:
        raise GoalError(f"'image' must be a file path or an RGB array, got {value!r}", source)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise GoalError(f"an image goal must be HxWx3 uint8 RGB, got {img.dtype} {img.shape}", source)
    if min(img.shape[:2]) < IMAGE_GOAL_MIN_SIDE:
        raise GoalError(
            f"image goal is {img.shape[1]}x{img.shape[0]}; at least {IMAGE_GOAL_MIN_SIDE} px a side", source
        )
    return img, path


def _opt_id(value: Any, source: str) -> str:
    if value is None:
        return ""
    if isinstance(value, bool) or not isinstance(value, (str, int)):
        raise GoalError(f"goal 'id' must be text or an integer, got {value!r}", source)
    return str(value)


def _opt_number(raw: Mapping, key: str, kind: type, lo: float, source: str):
    value = raw.get(key)
    if value is None:
        return None
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if ok and kind is int:
        ok = float(value).is_integer()
    if not ok or value < lo:
        want = "a positive integer" if kind is int else "a positive number of seconds"
        raise GoalError(f"goal '{key}' must be {want}, got {value!r}", source)
    return kind(value)


def _opt_bool(value: Any, source: str) -> bool:
    if not isinstance(value, bool):
        raise GoalError(f"goal 'preempt' must be true or false, got {value!r}", source)
    return value


@dataclass(frozen=True)
class GoalEvent:
    """``kind``: "accepted" (queued), "rejected" (``reason`` says why), "started", "finished"
    (``reason``: "stopped", "budget_exhausted:<why>", "preempted", "shutdown")."""

    kind: str
    request: GoalRequest | None
    reason: str = ""
    stamp: float = 0.0
    raw: str = ""  # what arrived, for a rejected goal (truncated)


# --- actions, e-stop, judge answers ---------------------------------------------------------


@dataclass(frozen=True)
class ActionCommand:
    """One decision. ``action`` None: the goal's budget is spent (stand still, no STOP).

    ``period_s`` is the decision period: a sink executing a timed twist profile should finish the
    motion within it, because the next decision judges the motion by the pose it sees then.
    """

    action: Action | None
    status: str  # "running", "stopped", "budget_exhausted:<why>"
    seq: int  # decision counter, runtime-wide
    stamp: float  # the frame the decision was made on
    frame_seq: int
    goal_id: str
    period_s: float
    trace: dict[str, Any] | None = None
    latency_s: float = 0.0  # frame arrival -> this command, on the runtime clock


@dataclass(frozen=True)
class EStopState:
    engaged: bool
    reason: str = ""
    heard: bool = False  # from a message (a heartbeat), not the assumed state before the first one


@dataclass(frozen=True)
class SafetyEvent:
    """``kind``: "estop" (an e-stop state arrived: ``engaged``, its ``reason``), "hold" (the robot
    began to hold, or holds for other ``causes`` now: "estop", "frame", "pose"; ``reason`` is the
    line the sink got) or "resume". ``stamp``: the runtime clock."""

    kind: str
    reason: str = ""
    causes: tuple[str, ...] = ()
    engaged: bool = False
    stamp: float = 0.0


@dataclass(frozen=True)
class VLMAnswerRecord:
    """What the judge returned for one frontier decision (None: no answer, ``status`` says why).
    Recorded so a replay can hand the same answers back (``edge.runtime.judges.ReplayJudge``)."""

    decision_id: int
    stamp: float
    answer: Any | None  # edge.decision.judge.JudgeAnswer
    status: str
    detail: dict[str, Any] | None = None
    late: bool = False  # a late answer to ``decision_id``, handed to the agent at the frame ``stamp``


@dataclass(frozen=True)
class PerceptionRecord:
    """Perception's output for one frame, as the mapping stage received it."""

    frame_seq: int
    stamp: float
    detect: bool
    output: PerceptionOutput


@dataclass(frozen=True)
class MapSnapshot:
    """What a node publishes at the mapping rate. ``occupancy`` is the ``nav_msgs/OccupancyGrid``
    int8 array (-1 unknown, 0..100), row = y, column = x, cell (0, 0) at ``origin_xy``."""

    stamp: float
    occupancy: np.ndarray
    resolution_m: float
    origin_xy: tuple[float, float]
    frontiers: tuple[tuple[float, float], ...] = ()  # world x, y of frontier anchors (last evaluation)
    target: tuple[float, float] | None = None
    target_kind: str | None = None  # "frontier", "goal", "memory", "revisit"
    goal_candidates: tuple[tuple[float, float], ...] = ()  # world x, y of goal-candidate cells
    pose: Pose2D | None = None
    frame_seq: int = -1
    # a safety hold (or a dropped action) came before this step: the agent was told its last
    # action may have been cut short (``Agent.interrupted``), which a replay must repeat
    interrupted: bool = False
    decided: bool = False  # a decision followed this mapping step


# --- protocols -------------------------------------------------------------------------------


@runtime_checkable
class FrameSource(Protocol):
    """``start`` raises ``edge.runtime.errors.SourceError`` when there is no camera (exit code 3).
    ``frames`` ends when the stream ends (a recording played out)."""

    name: str

    async def start(self) -> None: ...

    def frames(self) -> AsyncIterator[CameraFrame]: ...

    async def stop(self) -> None: ...


@runtime_checkable
class PoseSource(Protocol):
    name: str

    async def start(self) -> None: ...

    def poses(self) -> AsyncIterator[PoseSample]: ...

    async def stop(self) -> None: ...


@runtime_checkable
class GoalSource(Protocol):
    """Yields raw goals (anything ``parse_goal`` takes, or an already parsed GoalRequest); the
    runtime parses, logs and rejects malformed ones, and goes on. A ROS *service* that must answer
    accepted/rejected calls :meth:`GoalSubmitter.submit` instead."""

    name: str

    def goals(self) -> AsyncIterator[Any]: ...


class GoalSubmitter(Protocol):
    """The runtime's goal API, safe to call from any thread. Returns the queued request or raises
    GoalError (already logged and reported as a "rejected" GoalEvent)."""

    def submit(self, raw: Any, source: str = "") -> GoalRequest: ...

    def reject(self, reason: str, source: str, raw: Any = "") -> None:
        """A goal that could not be read at all (e.g. a malformed image message): logged and
        reported as a "rejected" GoalEvent."""


@runtime_checkable
class ActionSink(Protocol):
    """Called on the loop thread; every method returns at once."""

    name: str

    def send(self, command: ActionCommand) -> None:
        """Execute one decision (the discrete action, and on a robot its timed twist profile)."""
        ...

    def hold(self, reason: str) -> None:
        """Zero velocity now and until the next ``send`` (stale data, e-stop, no goal)."""
        ...

    def close(self) -> None:
        """Shutdown: a STOP and a zero twist."""
        ...


@runtime_checkable
class EStop(Protocol):
    """Yields the e-stop state: the first item is the state at start, then one per message received
    (``heard``; a repeated state is a heartbeat, see ``ros.estop_heartbeat_s``)."""

    name: str

    def states(self) -> AsyncIterator[EStopState]: ...


class RuntimeEvents:
    """Hooks the pipeline calls on the loop thread, in order of occurrence: the recorder and the
    ROS node subclass this and override what they need. A hook must return at once; an exception
    in a hook is logged and the hook is disabled, the pipeline goes on."""

    def on_frame(self, frame: CameraFrame) -> None:
        """Every frame that arrived (before any drop)."""

    def on_pose(self, sample: PoseSample) -> None:
        """Every pose that arrived (from a pose source or attached to a frame)."""

    def on_goal(self, event: GoalEvent) -> None:
        """Accepted, rejected, started and finished goals."""

    def on_perception(self, record: PerceptionRecord) -> None:
        """Perception's output for a frame the mapping stage will use."""

    def on_vlm_answer(self, record: VLMAnswerRecord) -> None:
        """Each frontier decision's judge answer (or its absence)."""

    def on_action(self, command: ActionCommand) -> None:
        """Each decision sent to the sink, with its decision trace."""

    def on_map(self, snapshot: MapSnapshot) -> None:
        """After each mapping update (at most ``map.update_hz``)."""

    def on_status(self, status: dict[str, Any]) -> None:
        """Per-stage timing and drop counters, safety state, goal state (``runtime.status_hz``)."""

    def on_safety(self, event: SafetyEvent) -> None:
        """Each e-stop state as it arrived, and each hold, change of hold causes and resume."""


# --- thread hand-off -------------------------------------------------------------------------


class ThreadBridge:
    """Hand items from any thread to an async consumer: bounded, newest-wins (an item pushed into
    a full bridge evicts the oldest and counts a drop). ``close()`` ends the iteration.

    Create it on the loop (or pass ``loop``); ``put`` is safe from any thread, including the
    loop's own.
    """

    def __init__(self, maxsize: int = 1, loop: asyncio.AbstractEventLoop | None = None):
        if maxsize < 1:
            raise ValueError(f"ThreadBridge maxsize must be >= 1, got {maxsize}")
        self._items: collections.deque = collections.deque(maxlen=maxsize)
        self._lock = threading.Lock()
        self._loop = loop or asyncio.get_running_loop()
        self._event = asyncio.Event()
        self._closed = False
        self.dropped = 0

    def put(self, item: Any) -> None:
        with self._lock:
            if self._closed:
                return
            if len(self._items) == self._items.maxlen:
                self.dropped += 1
            self._items.append(item)
        self._wake()

    def close(self) -> None:
        with self._lock:
            self._closed = True
        self._wake()

    def _wake(self) -> None:
        with contextlib.suppress(RuntimeError):  # the loop is closed: nobody is listening any more
            self._loop.call_soon_threadsafe(self._event.set)

    def __aiter__(self) -> ThreadBridge:
        return self

    async def __anext__(self) -> Any:
        while True:
            with self._lock:
                if self._items:
                    return self._items.popleft()
                if self._closed:
                    raise StopAsyncIteration
                self._event.clear()
            await self._event.wait()


# --- what a robot adapter hands the runtime ---------------------------------------------------


@dataclass
class RobotIO:
    """The robot side of ``edge run`` (the ROS 2 node): built by ``edge.runtime.ros.open_ros(cfg,
    submitter, options)``, which raises ``edge.runtime.errors.MiddlewareError`` when rclpy is
    missing or the node cannot start. Any field may be None/empty where the node does not
    provide it; ``close`` is called once, after the sink's ``close``."""

    sink: ActionSink | None = None
    pose_source: PoseSource | None = None
    frame_source: FrameSource | None = None  # camera frames from ROS topics (``edge run --source ros``)
    goal_sources: tuple[GoalSource, ...] = ()
    estop: EStop | None = None
    events: tuple[RuntimeEvents, ...] = ()
    close: Any = None  # Callable[[], None]
