"""The robot process's sections of the config (``edge run``): actuation, the ROS 2 node, the RealSense
camera and its recordings, the pipeline's rates and safety, goals, and the team across machines.
``edge.config.schema`` gathers them with the navigation sections into ``EdgeConfig``."""

from __future__ import annotations

from dataclasses import dataclass

from edge.config.params import param


@dataclass(frozen=True)
class ActuationConfig:
    """A discrete action as the robot executes it: a constant-rate twist for distance / rate seconds."""

    linear_speed_mps: float = param(
        0.6,
        "FORWARD speed on /cmd_vel (0.25 m in 0.42 s: inside the 2 Hz period)",
        lo=0.0,
        lo_open=True,
        hi=3.0,
    )
    angular_speed_dps: float = param(
        72.0, "TURN_LEFT / TURN_RIGHT yaw rate on /cmd_vel (30 deg in 0.42 s)", lo=0.0, lo_open=True, hi=360
    )
    publish_hz: float = param(
        20.0, "twist republish rate while an action runs (base controllers time out)", lo=1, hi=500
    )
    zero_repeats: int = param(3, "zero twists sent when an action ends or is halted", lo=1, hi=100)


@dataclass(frozen=True)
class RosConfig:
    """The ROS 2 node: names, frames and topics (standard message types; docs/ros.md)."""

    node_name: str = param("anygoal_edge", "ROS 2 node name")
    namespace: str = param("", "node namespace ('' = global topic names)")
    map_frame: str = param("map", "frame of poses, the occupancy grid and markers")
    base_frame: str = param("base_link", "the robot's body frame")
    pose_topic: str = param("/vicon/unitree/unitree", "pose input (the paper's Vicon bridge)")
    pose_type: str = param(
        "pose",
        "pose message type: geometry_msgs/PoseStamped, nav_msgs/Odometry, or read from the graph",
        choices=("pose", "odom", "auto"),
    )
    color_topic: str = param("/camera/camera/color/image_raw", "RGB input (realsense-ros names)")
    depth_topic: str = param(
        "/camera/camera/aligned_depth_to_color/image_raw", "depth aligned to colour (16UC1 mm or 32FC1 m)"
    )
    camera_info_topic: str = param("/camera/camera/color/camera_info", "intrinsics of the colour stream")
    goal_topic: str = param("/anygoal/goal", "goals as std_msgs/String: an object name, or JSON/YAML")
    goal_image_topic: str = param("/anygoal/goal_image", "image goals as sensor_msgs/Image")
    estop_topic: str = param(
        "/anygoal/estop",
        "std_msgs/Bool: true engages the emergency stop (subscribed best-effort: every publisher matches)",
    )
    estop_heartbeat_s: float = param(
        0.0,
        "hold as if engaged when no e-stop message came within this (0 = off; set it where the e-stop "
        "source publishes periodically, as radio and joystick bridges do)",
        lo=0,
        hi=60,
    )
    action_topic: str = param("/cmd/discrete_action", "std_msgs/UInt8 discrete action out")
    cmd_vel_topic: str = param("/cmd_vel", "geometry_msgs/Twist out")
    cmd_vel: bool = param(
        True, "publish the twist profile (false: a controller consumes the discrete action)"
    )
    map_topic: str = param("/map/occupancy", "nav_msgs/OccupancyGrid out (transient local)")
    targets_topic: str = param("/map/targets", "visualization_msgs/MarkerArray out")
    status_topic: str = param("/diagnostics", "diagnostic_msgs/DiagnosticArray out")
    trace_topic: str = param("/anygoal/decision_trace", "std_msgs/String JSON decision traces out")
    goal_events_topic: str = param(
        "/anygoal/goal_events", "std_msgs/String JSON: accepted/rejected/started/finished"
    )
    vlm_topic: str = param("/anygoal/vlm", "std_msgs/String JSON VLM answers out (the paper's /vlm/query)")
    map_publish_hz: float = param(1.0, "occupancy grid publish rate", lo=0.01, hi=60)
    status_hz: float = param(1.0, "status publish rate", lo=0.01, hi=60)


@dataclass(frozen=True)
class PlaybackConfig:
    """``edge run --source playback``: what a damaged recording may cost before the run fails."""

    max_bad_frames: int = param(
        0,
        "damaged frames skipped in a recording before the run ends non-zero (exit 9, naming the count)",
        lo=0,
        hi=1000000,
    )


@dataclass(frozen=True)
class RealSenseConfig:
    """The live camera and .db3 playback (same SDK path); resolution comes from ``camera``."""

    serial: str = param("", "device serial number ('' = the first RealSense found)")
    fps: int = param(15, "stream rate (the paper: 424x240 @ 15 fps)", lo=1, hi=90)
    filters: str = param(
        "threshold,spatial,temporal",
        "depth post-processing, in order, from: threshold, spatial, temporal, hole_filling ('' = none)",
    )
    max_range_m: float = param(
        10.0, "threshold filter: depth beyond this is no return (min: camera.min_depth_m)", lo=0.2, hi=65
    )
    spatial_alpha: float = param(0.5, "spatial filter smooth alpha", lo=0.25, hi=1.0)
    spatial_delta: int = param(20, "spatial filter smooth delta (depth step kept as an edge)", lo=1, hi=50)
    temporal_alpha: float = param(0.4, "temporal filter smooth alpha", lo=0.0, hi=1.0)
    temporal_delta: int = param(20, "temporal filter smooth delta", lo=1, hi=100)
    hole_filling_mode: int = param(1, "0 fill from left, 1 farthest around, 2 nearest around", lo=0, hi=2)
    frame_timeout_s: float = param(5.0, "no frameset for this long: the camera is gone", lo=0.1, hi=120)


@dataclass(frozen=True)
class RuntimeConfig:
    """The robot process (``edge run``): pipeline rates and queues, safety, checkpoints, watchdog."""

    staleness_s: float = param(
        0.5, "no fresh frame or pose for longer than this: zero velocity and hold", lo=0.01, hi=60
    )
    pose_tolerance_s: float = param(
        0.1, "a frame is paired with the pose at its stamp, interpolated or nearest within this", lo=0, hi=10
    )
    pose_buffer_s: float = param(5.0, "pose history kept for time association", lo=0.1, hi=600)
    perception_hz: float | None = param(
        None, "perception's own rate (newest frame each tick); null: map.update_hz", lo=0.1, hi=120
    )
    frame_queue: int = param(2, "frames buffered before perception; the oldest is dropped", lo=1, hi=64)
    perceived_queue: int = param(1, "perceived frames buffered before mapping (newest wins)", lo=1, hi=64)
    goal_queue: int = param(32, "goals waiting behind the current one; more are rejected", lo=1, hi=10000)
    checkpoint_interval_s: float = param(
        30.0, "lifelong checkpoint (maps, object memory, goals) every this many seconds", lo=0.01, hi=86400
    )
    checkpoint_dir: str | None = param(
        None, "checkpoint folder; null: $STATE_DIRECTORY (systemd) or ~/.local/state/anygoal-edge"
    )
    checkpoints: bool = param(True, "write and restore lifelong checkpoints")
    startup_timeout_s: float = param(
        10.0, "the first frame and the first pose must arrive within this after start", lo=0.1, hi=600
    )
    progress_timeout_s: float = param(
        10.0, "the watchdog is fed only if a mapping step completed within this", lo=0.1, hi=3600
    )
    safety_hz: float = param(
        50.0,
        "how often freshness and the e-stop are checked, on the loop and on the actuation path's own "
        "timer (zero velocity within staleness_s + one tick)",
        lo=20,
        hi=1000,
    )
    status_hz: float = param(1.0, "status (stage timings, drops, safety) export rate", lo=0.01, hi=100)
    shutdown_timeout_s: float = param(
        5.0,
        "on SIGTERM: longest wait for the step in flight before STOP and the last checkpoint",
        lo=0.1,
        hi=120,
    )


@dataclass(frozen=True)
class GoalsConfig:
    """What a goal may be, wherever it comes from (goals file, ROS topics, the API)."""

    max_text_chars: int = param(
        500, "longest goal name or description; a longer one is rejected with the reason", lo=1, hi=100000
    )


@dataclass(frozen=True)
class TeamConfig:
    """A decentralized team across machines (edge/team): each robot its own process, talking only
    over ROS 2 DDS (map deltas, frontier claims, goal events, heartbeats; docs/team.md).

    Frames: every robot maps in one shared world frame. ``frame: mocap`` (the paper's deployment)
    takes poses as given, already in the motion-capture frame; ``frame: initial_pose`` (as ROS's
    ``multirobot_map_merge`` with known initial poses) composes each pose with ``initial_pose``,
    this robot's odometry origin in the shared frame (x m, y m, yaw rad)."""

    enabled: bool = param(False, "join a team over ROS 2 (edge run); off: a lone robot")
    robot_id: str = param("robot0", "this robot's id ([A-Za-z0-9_], unique in the team; sets the order)")
    peers: str = param("", "comma-separated ids of the other robots; '' accepts any well-formed id")
    max_peers: int = param(8, "most peers tracked; messages from more robots are dropped", lo=1, hi=64)
    frame: str = param("mocap", "shared world frame", choices=("mocap", "initial_pose"))
    initial_pose: tuple[float, float, float] = param(
        (0.0, 0.0, 0.0), "with frame initial_pose: this robot's odometry origin in the world frame", length=3
    )
    heartbeat_hz: float = param(2.0, "heartbeat rate", lo=0.1, hi=100)
    heartbeat_timeout_s: float = param(
        3.0, "a peer silent this long is dropped: its claims expire, its tiles stay", lo=0.1, hi=3600
    )
    refresh_period_s: float = param(
        10.0, "full map refresh (every tile) this often, for late joiners and lost deltas", lo=0.5, hi=3600
    )
    max_tiles_per_message: int = param(
        8, "a delta or refresh is split into messages of this many tiles", lo=1, hi=4096
    )
    max_message_bytes: int = param(
        1_000_000,
        "larger incoming messages (or their decompressed payload) are dropped",
        lo=1024,
        hi=100_000_000,
    )
    max_messages_per_s: float = param(
        40.0, "per peer: more messages per second than this (a flood) are dropped", lo=1, hi=100000
    )
    map_topic: str = param("/team/map", "map deltas and refreshes (std_msgs/UInt8MultiArray)")
    claims_topic: str = param("/team/claims", "frontier claims (std_msgs/UInt8MultiArray)")
    goals_topic: str = param("/team/goal_events", "goal found / STOP / switch (std_msgs/UInt8MultiArray)")
    heartbeat_topic: str = param("/team/heartbeat", "heartbeats (std_msgs/UInt8MultiArray)")
