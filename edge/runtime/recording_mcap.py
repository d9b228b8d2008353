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
| ``ros.action_topic``          | std_msgs/UInt8              | the discrete action                      |
| ``ros.trace_topic``           | std_msgs/String             | each decision with its trace (JSON)      |
| ``/anygoal/mapped``           | std_msgs/String             | each mapping step: its frame's stamp and |
|                               |                             | the pose it was mapped at (JSON, exact)  |
| ``/anygoal/status``           | std_msgs/String             | status records (JSON)                    |

Every message's log time is its stamp (ns, converted exactly). Hooks only queue messages: a
thread of the recorder's own serialises and writes them, so the pipeline never waits on disk.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from edge.config.loader import apply_overrides, to_dict
from edge.config.schema import EdgeConfig
from edge.decision.actions import Action
from edge.decision.judge import answer_from_json, answer_to_json
from edge.geometry.intrinsics import Intrinsics
from edge.geometry.transforms import Pose2D
from edge.mapping.goal_projector import GoalDetection
from edge.perception.interface import PerceptionOutput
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
    VLMAnswerRecord,
)

log = logging.getLogger(__name__)

FORMAT = "anygoal-mcap/1"
CONFIG_TOPIC = "/anygoal/config"
POSE2D_TOPIC = "/anygoal/pose2d"
FRAME_POSE_TOPIC = "/anygoal/frame_pose"
PERCEPTION_TOPIC = "/anygoal/perception"
STATUS_TOPIC = "/anygoal/status"
MAPPED_TOPIC = "/anygoal/mapped"
CAMERA_FRAME_ID = "camera_color_optical_frame"


class RecordingError(ValueError):
    """A recording that cannot be read or replayed; ``str()`` names the file and what is wrong."""


def seconds_to_ns(t: float) -> int:
    """Exact: the integer nanoseconds nearest to the float ``t`` (so ns -> s returns ``t``)."""
    n, d = float(t).as_integer_ratio()
    return (2 * n * 10**9 + d) // (2 * d)


def ns_to_seconds(ns: int) -> float:
    return ns / 10**9  # int / int is correctly rounded in Python


# --- masks and records as JSON -------------------------------------------------------------


def rle_encode(mask: np.ndarray) -> dict[str, Any]:
    """Row-major run lengths, starting with a run of False (possibly empty)."""
    flat = np.asarray(mask, dtype=bool).ravel()
    change = np.flatnonzero(np.diff(flat.astype(np.int8))) + 1
    bounds = np.concatenate([[0], change, [flat.size]])
    runs = np.diff(bounds).tolist()
    if flat.size and flat[0]:
        runs = [0, *runs]
    return {"shape": list(np.shape(mask)), "runs": runs}


def rle_decode(rec: dict[str, Any]) -> np.ndarray:
    shape = tuple(int(v) for v in rec["shape"])
    runs = np.asarray(rec["runs"], dtype=np.int64)
    if runs.sum() != int(np.prod(shape)):
        raise RecordingError(
            f"mask runs add up to {int(runs.sum())} pixels, shape {shape} has {int(np.prod(shape))}"
        )
    values = np.arange(len(runs)) % 2 == 1
    return np.repeat(values, runs).reshape(shape)


def _det_record(d: GoalDetection) -> dict[str, Any]:
    emb = None
    if d.embedding is not None:
        e = np.asarray(d.embedding)
        emb = {"dtype": str(e.dtype), "values": [float(v) for v in e.ravel()]}
    return {
        "mask": rle_encode(d.mask),
        "confidence": float(d.confidence),
        "label": d.label,
        "match_score": None if d.match_score is None else float(d.match_score),
        "box": None if d.box is None else [float(v) for v in d.box],
        "embedding": emb,
    }


def _det_from_record(r: dict[str, Any]) -> GoalDetection:
    emb = r.get("embedding")
    return GoalDetection(
        rle_decode(r["mask"]),
        r["confidence"],
        r["label"],
        None if emb is None else np.asarray(emb["values"], dtype=emb["dtype"]),
        r["match_score"],
        None if r["box"] is None else tuple(r["box"]),
    )


def perception_to_json(rec: PerceptionRecord) -> dict[str, Any]:
    out = rec.output
    return {
        "frame_seq": rec.frame_seq,
        "stamp_ns": seconds_to_ns(rec.stamp),
        "detect": rec.detect,
        "goal_detections": None
        if out.goal_detections is None
        else [_det_record(d) for d in out.goal_detections],
        "object_detections": [_det_record(d) for d in out.object_detections],
        "relevance": out.relevance,
        "timings_ms": out.timings_ms,
    }


def perception_from_json(r: dict[str, Any]) -> PerceptionRecord:
    gd = r["goal_detections"]
    out = PerceptionOutput(
        None if gd is None else tuple(_det_from_record(d) for d in gd),
        tuple(_det_from_record(d) for d in r["object_detections"]),
        r["relevance"],
        dict(r.get("timings_ms") or {}),
    )
    return PerceptionRecord(int(r["frame_seq"]), ns_to_seconds(int(r["stamp_ns"])), bool(r["detect"]), out)


def vlm_to_json(rec: VLMAnswerRecord) -> dict[str, Any]:
    a = rec.answer
    return {
        "decision_id": rec.decision_id,
        "stamp_ns": seconds_to_ns(rec.stamp),
        "answer": None if a is None else {"decision_id": a.decision_id, **answer_to_json(a)},
        "status": rec.status,
        "detail": rec.detail,
        "late": rec.late,
    }


def vlm_from_json(r: dict[str, Any]) -> VLMAnswerRecord:
    a = r["answer"]
    answer = None if a is None else answer_from_json(int(a["decision_id"]), a)
    return VLMAnswerRecord(
        int(r["decision_id"]),
        ns_to_seconds(int(r["stamp_ns"])),
        answer,
        r["status"],
        r["detail"],
        bool(r.get("late", False)),
    )


def action_to_json(c: ActionCommand) -> dict[str, Any]:
    return {
        "seq": c.seq,
        "action": None if c.action is None else c.action.name,
        "status": c.status,
        "stamp_ns": seconds_to_ns(c.stamp),
        "frame_seq": c.frame_seq,
        "goal_id": c.goal_id,
        "period_s": c.period_s,
        "latency_s": c.latency_s,
        "trace": c.trace,
    }


def action_from_json(r: dict[str, Any]) -> ActionCommand:
    return ActionCommand(
        action=None if r["action"] is None else Action[r["action"]],
        status=r["status"],
        seq=int(r["seq"]),
        stamp=ns_to_seconds(int(r["stamp_ns"])),
        frame_seq=int(r["frame_seq"]),
        goal_id=r["goal_id"],
        period_s=float(r["period_s"]),
        trace=r["trace"],
        latency_s=float(r.get("latency_s", 0.0)),
    )


def goal_event_to_json(e: GoalEvent) -> dict[str, Any]:
    return {
        "kind": e.kind,
        "request": None if e.request is None else e.request.to_record(),
        "reason": e.reason,
        "stamp_ns": seconds_to_ns(e.stamp),
        "raw": e.raw,
    }


def _jsonable(obj: Any) -> Any:
    """Traces may hold numpy scalars; JSON wants plain numbers."""
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def dumps(record: Any) -> str:
    return json.dumps(record, sort_keys=True, separators=(",", ":"), default=_jsonable)


# --- the recorder ----------------------------------------------------------------------------


class McapRecorder(RuntimeEvents):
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
        self._last_frame_ns: int | None = None  # orders goal events among frames (clocks differ)
        self._thread = threading.Thread(target=self._run, name="mcap-recorder", daemon=True)
        self._thread.start()
        self._put(
            CONFIG_TOPIC, 0, lambda k: m.string_msg(k, dumps({"format": FORMAT, "config": to_dict(cfg)}))
        )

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
        self._last_frame_ns = ns = seconds_to_ns(frame.stamp)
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

    def on_goal(self, event: GoalEvent) -> None:
        ros, ns = self.cfg.ros, seconds_to_ns(event.stamp)
        rec = goal_event_to_json(event)
        rec["after_frame_ns"] = self._last_frame_ns
        self._put(ros.goal_events_topic, ns, lambda k: m.string_msg(k, dumps(rec)))
        req = event.request
        if event.kind == "accepted" and req is not None and req.image is not None:
            img = req.image
            self._put(
                ros.goal_image_topic, ns, lambda k: m.image_msg(k, img, ns, req.goal_id or req.name, "rgb8")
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
        rec = action_to_json(command)
        ns = rec["stamp_ns"]
        if command.action is not None:
            action = command.action
            self._put(self.cfg.ros.action_topic, ns, lambda k: m.action_msg(k, action))
        self._put(self.cfg.ros.trace_topic, ns, lambda k: m.string_msg(k, dumps(rec)))

    def on_map(self, snapshot: MapSnapshot) -> None:
        ns = seconds_to_ns(snapshot.stamp)
        p = snapshot.pose
        rec = {"stamp_ns": ns, "pose": None if p is None else [p.x, p.y, p.yaw]}
        self._put(MAPPED_TOPIC, ns, lambda k: m.string_msg(k, dumps(rec)))

    def on_status(self, status: dict[str, Any]) -> None:
        ns = seconds_to_ns(float(status.get("stamp", 0.0)))
        text = dumps(status)
        self._put(STATUS_TOPIC, ns, lambda k: m.string_msg(k, text))

    def close(self) -> None:
        """Write what is queued and finish the file (metadata, MCAP summary)."""
        if self._closed:
            return
        self._closed = True
        self._queue.put(None)
        self._thread.join()
        self._writer.close()
        if self.dropped:
            log.warning("MCAP recording %s is missing %d dropped messages", self.path, self.dropped)


# --- reading -----------------------------------------------------------------------------------


@dataclass
class Recording:
    """Everything a replay needs, in stamp order per stream."""

    path: Path
    config: EdgeConfig
    frames: list[CameraFrame] = field(default_factory=list)
    poses: list[PoseSample] = field(default_factory=list)
    goal_events: list[dict[str, Any]] = field(default_factory=list)
    goal_images: dict[int, np.ndarray] = field(default_factory=dict)  # stamp ns -> RGB
    perception: list[PerceptionRecord] = field(default_factory=list)
    vlm: list[VLMAnswerRecord] = field(default_factory=list)
    actions: list[ActionCommand] = field(default_factory=list)
    mapped: list[tuple[int, Pose2D | None]] = field(default_factory=list)  # frame stamp ns, pose used

    def goal_requests(self) -> list[tuple[int | None, GoalRequest]]:
        """The accepted goals, in order, as requests the runtime can take again, each with the
        stamp (ns) of the last frame that had arrived when it was accepted (None: before any)."""
        out = []
        for e in self.goal_events:
            if e["kind"] != "accepted" or e["request"] is None:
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


def _messages(path: Path) -> Iterator[tuple[str, int, Any]]:
    from rosbags.rosbag2 import Reader

    kit = RosbagsKit()
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:  # rosbags raises several kinds for a file that is not a bag
        raise RecordingError(f"{path}: not a readable rosbag2/MCAP recording ({exc})") from None
    try:
        for conn, ns, raw in reader.messages():
            yield conn.topic, ns, kit.deserialize(raw, conn.msgtype)
    finally:
        reader.close()


def read_recording(path: str | Path) -> Recording:
    """Load a recording made by McapRecorder (a rosbag2 directory or its ``.mcap`` file)."""
    path = Path(path)
    if not path.exists():
        raise RecordingError(f"{path}: no such recording")
    msgs = list(_messages(path))
    cfg_msgs = [msg for topic, _, msg in msgs if topic == CONFIG_TOPIC]
    if not cfg_msgs:
        raise RecordingError(f"{path}: no {CONFIG_TOPIC} message: not an AnyGoal Edge recording")
    head = json.loads(cfg_msgs[0].data)
    if head.get("format") != FORMAT:
        raise RecordingError(f"{path}: format {head.get('format')!r}, this version reads {FORMAT!r}")
    cfg = apply_overrides(EdgeConfig(), head["config"], source=f"{path}:{CONFIG_TOPIC}")
    ros = cfg.ros
    rec = Recording(path, cfg)
    color: dict[int, np.ndarray] = {}
    info: dict[int, Intrinsics] = {}
    frame_pose: dict[int, Pose2D] = {}
    depth: list[tuple[int, np.ndarray]] = []
    for topic, ns, msg in msgs:
        if topic == ros.color_topic:
            color[ns] = m.image_from_msg(msg)[0]
        elif topic == ros.depth_topic:
            depth.append((ns, m.depth_from_msg(msg)))
        elif topic == ros.camera_info_topic:
            info[ns] = m.intrinsics_from_camera_info(msg)
        elif topic == FRAME_POSE_TOPIC:
            frame_pose[ns] = Pose2D(msg.x, msg.y, msg.theta)
        elif topic == POSE2D_TOPIC:
            rec.poses.append(PoseSample(Pose2D(msg.x, msg.y, msg.theta), ns_to_seconds(ns)))
        elif topic == ros.goal_events_topic:
            rec.goal_events.append(json.loads(msg.data))
        elif topic == ros.goal_image_topic:
            rec.goal_images[m.stamp_ns(msg.header.stamp)] = m.image_from_msg(msg)[0]
        elif topic == PERCEPTION_TOPIC:
            rec.perception.append(perception_from_json(json.loads(msg.data)))
        elif topic == ros.vlm_topic:
            rec.vlm.append(vlm_from_json(json.loads(msg.data)))
        elif topic == ros.trace_topic:
            rec.actions.append(action_from_json(json.loads(msg.data)))
        elif topic == MAPPED_TOPIC:
            r = json.loads(msg.data)
            rec.mapped.append((int(r["stamp_ns"]), None if r["pose"] is None else Pose2D(*r["pose"])))
    for seq, (ns, d) in enumerate(sorted(depth, key=lambda t: t[0])):
        if ns not in info:
            raise RecordingError(f"{path}: depth frame at {ns} ns has no camera_info")
        t = ns_to_seconds(ns)
        pose = frame_pose.get(ns)
        rec.frames.append(
            CameraFrame(
                rgb=color.get(ns),
                depth=d,
                stamp=t,
                intrinsics=info[ns],
                seq=seq,
                pose=None if pose is None else PoseSample(pose, t),
            )
        )
    rec.actions.sort(key=lambda c: c.seq)
    return rec
