"""Record a run's inputs and decisions to MCAP (ROS 2 CDR, standard message types) and read them back.

Written with ``rosbags`` (pure Python: no ROS install needed to record or replay), as a rosbag2
directory (``metadata.yaml`` + one zstd-chunked ``.mcap``), so ``ros2 bag info/play``, Foxglove and
the mcap CLI open it. Topics (names from the ``ros`` config section):

| topic                         | type                        | what                                     |
|-------------------------------|-----------------------------|------------------------------------------|
| ``/anygoal/config``           | std_msgs/String             | the effective config (JSON), first        |
| ``ros.color_topic``           | sensor_msgs/Image rgb8      | every frame perception ran on (or all)   |
| ``ros.depth_topic``           | sensor_msgs/Image 32FC1     | aligned depth in metres, lossless        |
| ``ros.camera_info_topic``     | sensor_msgs/CameraInfo      | the intrinsics of each frame             |
| ``ros.pose_topic``            | geometry_msgs/PoseStamped   | every pose (for tools)                   |
| ``/anygoal/pose2d``           | geometry_msgs/Pose2D        | the same pose exactly (x, y, yaw float64;|
|                               |                             | a quaternion cannot round-trip a yaw)    |
| ``/anygoal/frame_pose``       | geometry_msgs/Pose2D        | a pose attached to a frame (same stamp)  |
| ``ros.goal_events_topic``     | std_msgs/String             | goal events (JSON)                       |
| ``ros.goal_image_topic``      | sensor_msgs/Image rgb8      | the pixels of accepted image goals       |
| ``/anygoal/perception``       | std_msgs/String             | perception output per used frame (JSON,  |
|                               |                             | masks run-length encoded)                |
| ``ros.vlm_topic``             | std_msgs/String             | each frontier decision's VLM answer      |
| ``ros.action_topic``          | std_msgs/UInt8              | the discrete action, as the sink got it  |
| ``ros.trace_topic``           | std_msgs/String             | each decision with its trace (JSON)      |
| ``/anygoal/mapped``           | std_msgs/String             | each mapping step: its frame's stamp and |
|                               |                             | the pose it was mapped at (JSON, exact)  |
| ``/anygoal/status``           | std_msgs/String             | status records (JSON), with ``position`` |
| ``/anygoal/safety``           | std_msgs/String             | e-stop states as they arrived; each hold,|
|                               |                             | change of hold causes and resume (JSON)  |

``ros.cmd_vel_topic`` is not recorded: the twist the ROS sink publishes is a pure function of the
discrete action (``edge.ros.actuation.twist_profile`` of the recorded config) until the next
action or hold, and zero from a hold on; so the discrete actions and the safety events pin it down.

**One time base.** Every message's log time is in the frames' time base (sensor stamps, ns, converted
exactly): frames, perception, decisions and mapping steps at their frame's stamp, poses at theirs,
and what happens on the runtime's own clock (config, goal events, status, safety events) at the
stamp of the newest frame that had arrived: written at the first frame's stamp when it came
before any frame. The runtime-clock time of a goal or safety event stays in its JSON
(``stamp_ns``; a goal image's header carries its goal event's ``stamp_ns``, which pairs them).

**Positions.** Goal, safety and status records say where in the frame stream they happened
(:class:`Position`): ``after_frame_ns`` (the newest frame that had arrived, null before any),
``stepped`` (its mapping step was done); a status also carries ``key``: the goal events other than
rejections, the e-stop states and the decisions so far, and the causes of the hold in force.

Hooks only queue messages: a thread of the recorder's own serialises and writes them, so the
pipeline never waits on disk. Reading checks every record: a damaged chunk, a cut file or a
malformed record is a :class:`RecordingError` naming the file, the topic and the message index
(0-based, in log-time order on that topic).
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from edge.config.loader import ConfigError, load_recorded, to_dict
from edge.config.schema import EdgeConfig
from edge.decision.actions import Action
from edge.geometry.intrinsics import Intrinsics
from edge.geometry.transforms import Pose2D
from edge.ros import messages as m
from edge.ros.kit import RosbagsKit
from edge.runtime.interfaces import (
    ActionCommand,
    CameraFrame,
    GoalEvent,
    GoalRequest,
    MapSnapshot,
    PerceptionRecord,
    PoseSample,
    RuntimeEvents,
    SafetyEvent,
    VLMAnswerRecord,
)
from edge.runtime.mcap_codec import (  # noqa: F401  (the encodings, importable from here as before)
    DecodeError,
    RecordingError,
    action_from_json,
    action_to_json,
    dumps,
    goal_event_from_json,
    goal_event_to_json,
    need,
    need_json,
    ns_to_seconds,
    perception_from_json,
    perception_to_json,
    rle_decode,
    rle_encode,
    safety_from_json,
    safety_to_json,
    seconds_to_ns,
    status_from_json,
    vlm_from_json,
    vlm_to_json,
)

log = logging.getLogger(__name__)

FORMAT = "anygoal-mcap/2"
READABLE_FORMATS = ("anygoal-mcap/1", FORMAT)  # /1: no safety topic, no status positions
CONFIG_TOPIC = "/anygoal/config"
POSE2D_TOPIC = "/anygoal/pose2d"
FRAME_POSE_TOPIC = "/anygoal/frame_pose"
PERCEPTION_TOPIC = "/anygoal/perception"
STATUS_TOPIC = "/anygoal/status"
MAPPED_TOPIC = "/anygoal/mapped"
SAFETY_TOPIC = "/anygoal/safety"
CAMERA_FRAME_ID = "camera_color_optical_frame"


class Position:
    """Where a runtime is in its event stream; fed from the event hooks (the recorder's, and the
    replay's own), so a recording and its replay describe a moment the same way.

    At the same ``key`` the runtime's state in the fields a replay compares of a status (state,
    goal, queued goals, goals finished, decisions) is the same: they are functions of the goal
    events, the decisions and the hold in force."""

    def __init__(self) -> None:
        self.frame_ns: int | None = None
        self.stepped = False
        self.goals = self.estops = self.actions = 0
        self.causes: tuple[str, ...] = ()

    def on_frame(self, ns: int) -> None:
        self.frame_ns, self.stepped = ns, False

    def on_map(self, ns: int) -> None:
        if ns == self.frame_ns:
            self.stepped = True

    def on_goal(self, event: GoalEvent) -> None:
        self.goals += event.kind != "rejected"

    def on_action(self) -> None:
        self.actions += 1

    def on_safety(self, event: SafetyEvent) -> None:
        if event.kind == "estop":
            self.estops += 1
        else:
            self.causes = tuple(event.causes) if event.kind == "hold" else ()

    def here(self) -> dict[str, Any]:
        return {"after_frame_ns": self.frame_ns, "stepped": self.stepped}

    def key(self) -> list:
        return [self.goals, self.estops, self.actions, list(self.causes)]


class RecordTaker(RuntimeEvents):
    """The records of the runtime's own clock (goal events, safety events, statuses), each with
    its position, as a recording holds them: ``take(topic, record)`` gets each. The recorder
    writes them; a replay collects its own to compare."""

    def __init__(self, cfg: EdgeConfig):
        self.position = Position()
        self._goal_topic = cfg.ros.goal_events_topic

    def take(self, topic: str, record: dict[str, Any]) -> None:
        raise NotImplementedError

    def on_frame(self, frame: CameraFrame) -> None:
        self.position.on_frame(seconds_to_ns(frame.stamp))

    def on_map(self, snapshot: MapSnapshot) -> None:
        self.position.on_map(seconds_to_ns(snapshot.stamp))

    def on_action(self, command: ActionCommand) -> None:
        self.position.on_action()

    def on_goal(self, event: GoalEvent) -> None:
        rec = {**goal_event_to_json(event), **self.position.here()}
        self.position.on_goal(event)
        self.take(self._goal_topic, rec)

    def on_safety(self, event: SafetyEvent) -> None:
        rec = {**safety_to_json(event), **self.position.here()}
        self.position.on_safety(event)
        self.take(SAFETY_TOPIC, rec)

    def on_status(self, status: dict[str, Any]) -> None:
        self.take(STATUS_TOPIC, {**status, "position": {**self.position.here(), "key": self.position.key()}})


# --- the recorder ----------------------------------------------------------------------------


class McapRecorder(RecordTaker):
    """Runtime hooks -> one rosbag2/MCAP recording at ``path`` (a new directory).

    ``frames="used"`` (default) writes the frames perception ran on, which include every frame
    mapped (what a replay needs), at the perception rate instead of the camera's (2 Hz rather than
    15 fps on the Go1: a 424x240 frame costs ~0.3 MB and ~30 ms of the writer thread);
    ``frames="all"`` writes every frame that arrived."""

    def __init__(
        self,
        path: str | Path,
        cfg: EdgeConfig,
        max_queue: int = 512,
        compress: bool = True,
        frames: str = "used",
        hold_frames: int = 8,
    ):
        from rosbags.rosbag2 import Writer
        from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin

        if frames not in ("used", "all"):
            raise ValueError(f"McapRecorder frames must be 'used' or 'all', got {frames!r}")
        super().__init__(cfg)
        self.path = Path(path)
        self.cfg = cfg
        self.frames = frames
        self.hold_frames = hold_frames
        self._held: dict[int, CameraFrame] = {}
        self.kit = RosbagsKit()
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        if compress:
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._writer.set_custom_data("format", FORMAT)
        self._writer.open()
        self._conns: dict[tuple[str, str], Any] = {}
        self._queue: queue.Queue = queue.Queue(max_queue)
        self.dropped = 0
        self.written = 0
        self.error: BaseException | None = None
        self._closed = False
        self._now_ns: int | None = None  # the newest frame's stamp: the recording's clock
        self._early: list[tuple[str, Callable]] = []  # runtime-clock messages before any frame
        self._thread = threading.Thread(target=self._run, name="mcap-recorder", daemon=True)
        self._thread.start()
        self.take(CONFIG_TOPIC, {"format": FORMAT, "config": to_dict(cfg)})

    # Hooks build nothing heavy: a closure that makes the message runs on the writer thread.

    def _put(self, topic: str, ns: int, make) -> None:
        if self._closed:
            return
        try:
            self._queue.put_nowait((topic, ns, make))
        except queue.Full:
            self.dropped += 1
            if self.dropped in (1, 10, 100) or self.dropped % 1000 == 0:
                log.warning("MCAP recorder: disk too slow, %d messages dropped so far", self.dropped)

    def _put_now(self, topic: str, make) -> None:
        """A message of the runtime's clock, logged at the recording's present (the newest frame)."""
        if self._now_ns is None:
            self._early.append((topic, make))
        else:
            self._put(topic, self._now_ns, make)

    def _flush_early(self, ns: int) -> None:
        for topic, make in self._early:
            self._put(topic, ns, make)
        self._early.clear()

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            if self.error is not None:
                continue
            topic, ns, make = item
            try:
                msg = make(self.kit)
                key = (topic, msg.__msgtype__)
                conn = self._conns.get(key)
                if conn is None:
                    conn = self._writer.add_connection(topic, msg.__msgtype__, typestore=self.kit.typestore)
                    self._conns[key] = conn
                self._writer.write(conn, ns, self.kit.serialize(msg))
                self.written += 1
            except Exception as exc:  # a broken recording must not take the robot down
                self.error = exc
                log.error("MCAP recorder stopped writing %s: %s", self.path, exc)

    def on_frame(self, frame: CameraFrame) -> None:
        super().on_frame(frame)
        ns = seconds_to_ns(frame.stamp)
        if self._now_ns is None:
            self._flush_early(ns)
        self._now_ns = ns if self._now_ns is None else max(self._now_ns, ns)
        if self.frames == "all":
            self._write_frame(frame, ns)
        else:  # held until perception says the runtime used it (it takes the newest: keep a few)
            self._held[ns] = frame
            while len(self._held) > self.hold_frames:
                self._held.pop(next(iter(self._held)))

    def _write_frame(self, frame: CameraFrame, ns: int) -> None:
        ros = self.cfg.ros
        if frame.rgb is not None:
            self._put(ros.color_topic, ns, lambda k: m.image_msg(k, frame.rgb, ns, CAMERA_FRAME_ID, "rgb8"))
        depth = np.asarray(frame.depth, dtype=np.float32)
        self._put(ros.depth_topic, ns, lambda k: m.image_msg(k, depth, ns, CAMERA_FRAME_ID, "32FC1"))
        self._put(
            ros.camera_info_topic, ns, lambda k: m.camera_info_msg(k, frame.intrinsics, ns, CAMERA_FRAME_ID)
        )
        if frame.pose is not None:
            p = frame.pose.pose
            self._put(
                FRAME_POSE_TOPIC, ns, lambda k: k.new("geometry_msgs/msg/Pose2D", x=p.x, y=p.y, theta=p.yaw)
            )

    def on_pose(self, sample: PoseSample) -> None:
        ros, ns, p = self.cfg.ros, seconds_to_ns(sample.stamp), sample.pose
        self._put(ros.pose_topic, ns, lambda k: m.pose_stamped_msg(k, p, ns, ros.map_frame))
        self._put(POSE2D_TOPIC, ns, lambda k: k.new("geometry_msgs/msg/Pose2D", x=p.x, y=p.y, theta=p.yaw))

    def take(self, topic: str, record: dict[str, Any]) -> None:
        text = dumps(record)
        self._put_now(topic, lambda k: m.string_msg(k, text))

    def on_goal(self, event: GoalEvent) -> None:
        super().on_goal(event)
        req = event.request
        if event.kind == "accepted" and req is not None and req.image is not None:
            img, ns = req.image, seconds_to_ns(event.stamp)  # the goal event's stamp_ns pairs them
            self._put_now(
                self.cfg.ros.goal_image_topic,
                lambda k: m.image_msg(k, img, ns, req.goal_id or req.name, "rgb8"),
            )

    def on_perception(self, record: PerceptionRecord) -> None:
        rec = perception_to_json(record)
        frame = self._held.pop(rec["stamp_ns"], None)
        if frame is not None:
            self._write_frame(frame, rec["stamp_ns"])
        self._put(PERCEPTION_TOPIC, rec["stamp_ns"], lambda k: m.string_msg(k, dumps(rec)))

    def on_vlm_answer(self, record: VLMAnswerRecord) -> None:
        rec = vlm_to_json(record)
        self._put(self.cfg.ros.vlm_topic, rec["stamp_ns"], lambda k: m.string_msg(k, dumps(rec)))

    def on_action(self, command: ActionCommand) -> None:
        super().on_action(command)
        rec = action_to_json(command)
        ns = rec["stamp_ns"]
        if command.action is not None:
            action = command.action
            self._put(self.cfg.ros.action_topic, ns, lambda k: m.action_msg(k, action))
        self._put(self.cfg.ros.trace_topic, ns, lambda k: m.string_msg(k, dumps(rec)))

    def on_map(self, snapshot: MapSnapshot) -> None:
        super().on_map(snapshot)
        ns = seconds_to_ns(snapshot.stamp)
        p = snapshot.pose
        rec = {"stamp_ns": ns, "pose": None if p is None else [p.x, p.y, p.yaw]}
        self._put(MAPPED_TOPIC, ns, lambda k: m.string_msg(k, dumps(rec)))

    def close(self) -> None:
        """Write what is queued and finish the file (metadata, MCAP summary)."""
        if self._closed:
            return
        self._flush_early(0)  # no frame ever came: nothing else has a time either
        self._closed = True
        self._queue.put(None)
        self._thread.join()
        self._writer.close()
        if self.dropped:
            log.warning("MCAP recording %s is missing %d dropped messages", self.path, self.dropped)


# --- reading -----------------------------------------------------------------------------------


@dataclass
class Recording:
    """Everything a replay needs, in log-time order per topic (the order message indices count)."""

    path: Path
    config: EdgeConfig
    format: str = FORMAT
    frames: list[CameraFrame] = field(default_factory=list)
    poses: list[PoseSample] = field(default_factory=list)
    goal_events: list[dict[str, Any]] = field(default_factory=list)
    goal_images: dict[int, np.ndarray] = field(default_factory=dict)  # goal event stamp_ns -> RGB
    perception: list[PerceptionRecord] = field(default_factory=list)
    vlm: list[VLMAnswerRecord] = field(default_factory=list)
    actions: list[ActionCommand] = field(default_factory=list)  # the decision traces
    discrete_actions: list[Action] = field(default_factory=list)  # ros.action_topic, as published
    mapped: list[tuple[int, Pose2D | None]] = field(default_factory=list)  # frame stamp ns, pose used
    statuses: list[dict[str, Any]] = field(default_factory=list)
    safety: list[dict[str, Any]] = field(default_factory=list)
    # the goal and safety events in the order they happened: ("goal" | "safety", index)
    timeline: list[tuple[str, int]] = field(default_factory=list)

    def goal_requests(self) -> list[tuple[int | None, GoalRequest]]:
        """The accepted goals, in order, as requests the runtime can take again, each with the
        stamp (ns) of the last frame that had arrived when it was accepted (None: before any)."""
        out = []
        for e in self.goal_events:
            if e["kind"] != "accepted":
                continue
            r = e["request"]
            image = None
            if r["kind"] == "image":
                image = self.goal_images.get(int(e["stamp_ns"]))
                if image is None:
                    raise RecordingError(
                        f"{self.path}: image goal {r['id'] or r['name']!r} has no recorded pixels"
                    )
            out.append(
                (
                    e.get("after_frame_ns"),
                    GoalRequest(
                        kind=r["kind"],
                        name=r["name"],
                        text=r["text"],
                        image=image,
                        image_path=r["image_path"],
                        goal_id=r["id"],
                        max_steps=r["max_steps"],
                        max_wall_s=r["max_wall_s"],
                        preempt=r["preempt"],
                        source=r["source"],
                    ),
                )
            )
        return out


def _why(exc: BaseException) -> str:
    if isinstance(exc, (DecodeError, m.MessageError)):
        return str(exc)
    if isinstance(exc, KeyError):
        return f"missing key {exc}"
    return f"{type(exc).__name__}: {exc}"


class _Loader:
    """One pass over the messages, each decoded by its topic's reader (``rd_*``)."""

    def __init__(self, rec: Recording):
        ros = rec.config.ros
        self.rec = rec
        self.color: dict[int, np.ndarray] = {}
        self.info: dict[int, Intrinsics] = {}
        self.frame_pose: dict[int, Pose2D] = {}
        self.depth: list[tuple[int, int, np.ndarray]] = []  # ns, message index, metres
        self.readers = {
            ros.color_topic: self.rd_color,
            ros.depth_topic: self.rd_depth,
            ros.camera_info_topic: self.rd_info,
            FRAME_POSE_TOPIC: self.rd_frame_pose,
            POSE2D_TOPIC: self.rd_pose,
            ros.goal_events_topic: lambda ns, msg, i: self.timed(
                "goal", rec.goal_events, goal_event_from_json(need_json(msg.data))
            ),
            ros.goal_image_topic: self.rd_goal_image,
            PERCEPTION_TOPIC: lambda ns, msg, i: rec.perception.append(
                perception_from_json(need_json(msg.data))
            ),
            ros.vlm_topic: lambda ns, msg, i: rec.vlm.append(vlm_from_json(need_json(msg.data))),
            ros.trace_topic: lambda ns, msg, i: rec.actions.append(action_from_json(need_json(msg.data))),
            ros.action_topic: lambda ns, msg, i: rec.discrete_actions.append(m.action_from_msg(msg)),
            MAPPED_TOPIC: self.rd_mapped,
            STATUS_TOPIC: lambda ns, msg, i: rec.statuses.append(status_from_json(need_json(msg.data))),
            SAFETY_TOPIC: lambda ns, msg, i: self.timed(
                "safety", rec.safety, safety_from_json(need_json(msg.data))
            ),
        }

    def timed(self, kind: str, records: list, record: dict[str, Any]) -> None:
        self.rec.timeline.append((kind, len(records)))
        records.append(record)

    def rd_color(self, ns: int, msg, i: int) -> None:
        self.color[ns] = m.image_from_msg(msg)[0]

    def rd_depth(self, ns: int, msg, i: int) -> None:
        self.depth.append((ns, i, m.depth_from_msg(msg)))

    def rd_info(self, ns: int, msg, i: int) -> None:
        self.info[ns] = m.intrinsics_from_camera_info(msg)

    def rd_frame_pose(self, ns: int, msg, i: int) -> None:
        self.frame_pose[ns] = Pose2D(msg.x, msg.y, msg.theta)

    def rd_pose(self, ns: int, msg, i: int) -> None:
        self.rec.poses.append(PoseSample(Pose2D(msg.x, msg.y, msg.theta), ns_to_seconds(ns)))

    def rd_goal_image(self, ns: int, msg, i: int) -> None:
        self.rec.goal_images[m.stamp_ns(msg.header.stamp)] = m.image_from_msg(msg)[0]

    def rd_mapped(self, ns: int, msg, i: int) -> None:
        r = need_json(msg.data)
        pose = need(r, "pose", "list", optional=True)
        if pose is not None and (len(pose) != 3 or not all(isinstance(v, (int, float)) for v in pose)):
            raise DecodeError(f"key 'pose': expected [x, y, yaw], got {pose!r}")
        self.rec.mapped.append((need(r, "stamp_ns", "int"), None if pose is None else Pose2D(*pose)))

    def frames(self) -> None:
        """Depth, colour, intrinsics and pose of one stamp -> one CameraFrame, in stamp order."""
        rec, depth_topic = self.rec, self.rec.config.ros.depth_topic
        for seq, (ns, i, d) in enumerate(sorted(self.depth, key=lambda t: t[0])):
            where = f"{rec.path}: topic {depth_topic} message {i}"
            if ns not in self.info:
                raise RecordingError(f"{where}: no {rec.config.ros.camera_info_topic} message at its stamp")
            t = ns_to_seconds(ns)
            pose = self.frame_pose.get(ns)
            try:
                frame = CameraFrame(
                    rgb=self.color.get(ns),
                    depth=d,
                    stamp=t,
                    intrinsics=self.info[ns],
                    seq=seq,
                    pose=None if pose is None else PoseSample(pose, t),
                )
            except ValueError as exc:
                raise RecordingError(f"{where}: {exc}") from None
            rec.frames.append(frame)


def _open(path: Path):
    from rosbags.rosbag2 import Reader

    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:  # rosbags raises several kinds for a file that is not a bag
        raise RecordingError(f"{path}: not a readable rosbag2/MCAP recording ({exc})") from None
    return reader


def _scan(path: Path, reader, connections, kit: RosbagsKit, readers: dict[str, Callable]) -> None:
    """Every message of ``connections`` to its topic's reader; any failure is one RecordingError
    naming the topic and the message's index on it."""
    counts: dict[str, int] = {}
    it = iter(reader.messages(connections=connections))
    while True:
        try:
            conn, ns, raw = next(it)
        except StopIteration:
            return
        except Exception as exc:  # a damaged chunk (zstd, CRC) or a cut file: find where
            raise RecordingError(_locate_damage(path, reader, connections, exc)) from None
        i = counts.get(conn.topic, 0)
        counts[conn.topic] = i + 1
        fn = readers.get(conn.topic)
        if fn is None:
            continue
        try:
            fn(ns, kit.deserialize(raw, conn.msgtype), i)
        except Exception as exc:
            raise RecordingError(f"{path}: topic {conn.topic} message {i}: {_why(exc)}") from None


def _locate_damage(path: Path, reader, connections, exc: BaseException) -> str:
    """Read topic by topic (each reads only the chunks holding it) to name the first message lost."""
    for conn in connections:
        n = 0
        try:
            for _ in reader.messages(connections=[conn]):
                n += 1
        except Exception as lost:
            return f"{path}: topic {conn.topic} message {n}: unreadable ({_why(lost)})"
    return f"{path}: unreadable ({_why(exc)})"


def read_recording(path: str | Path) -> Recording:
    """Load a recording made by McapRecorder (a rosbag2 directory or its ``.mcap`` file)."""
    path = Path(path)
    if not path.exists():
        raise RecordingError(f"{path}: no such recording")
    kit = RosbagsKit()
    reader = _open(path)
    try:
        heads: list[Any] = []
        config_conns = [c for c in reader.connections if c.topic == CONFIG_TOPIC]
        if not config_conns:
            raise RecordingError(f"{path}: no {CONFIG_TOPIC} message: not an AnyGoal Edge recording")
        _scan(
            path,
            reader,
            config_conns,
            kit,
            {CONFIG_TOPIC: lambda ns, msg, i: heads.append(need_json(msg.data))},
        )
        rec = _recording(path, heads[0])
        loader = _Loader(rec)
        others = [c for c in reader.connections if c.topic != CONFIG_TOPIC]
        _scan(path, reader, others, kit, loader.readers)
        loader.frames()
    finally:
        reader.close()
    return rec


def _recording(path: Path, head: Any) -> Recording:
    where = f"{path}: topic {CONFIG_TOPIC} message 0"
    fmt = head.get("format") if isinstance(head, dict) else None
    if fmt not in READABLE_FORMATS:
        raise RecordingError(
            f"{path}: format {fmt!r}, this version reads {', '.join(map(repr, READABLE_FORMATS))}"
        )
    try:
        cfg = load_recorded(need(head, "config", "obj"), source=f"{path}:{CONFIG_TOPIC}")
    except DecodeError as exc:
        raise RecordingError(f"{where}: {exc}") from None
    except ConfigError as exc:
        raise RecordingError(str(exc)) from None
    return Recording(path, cfg, fmt)
