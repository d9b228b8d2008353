"""The team's messages over ROS 2 DDS: four topics of ``std_msgs/UInt8MultiArray`` (``data``: one
encoded message, see edge/team/protocol.py; ``layout`` empty). Every robot publishes and subscribes
the same four topics; a robot ignores its own messages.

| channel     | topic (``team`` config)   | QoS                                                      |
|-------------|---------------------------|----------------------------------------------------------|
| map         | ``/team/map``             | reliable, volatile, keep last 32 (the rolling refresh    |
|             |                           | repairs what is lost; no history replayed to joiners)    |
| claims      | ``/team/claims``          | reliable, volatile, keep last 10                         |
| goals       | ``/team/goal_events``     | reliable, transient local, keep last 20 (a late joiner   |
|             |                           | learns which goals the team already finished)            |
| heartbeat   | ``/team/heartbeat``       | best effort, volatile, keep last 5                       |

The node lives in its own rclpy context and executor thread (``edge.ros.node.RosNode``);
callbacks only queue the bytes (``Inbox``), the runtime's step takes them in (``TeamLink.poll``).
This is the ROS side of edge/team, so it lives here: edge/team stays below edge/ros.
"""

from __future__ import annotations

import array

from edge.config.schema import EdgeConfig
from edge.team.transport import CHANNELS, Inbox

MSGTYPE = "std_msgs/msg/UInt8MultiArray"
_QOS = {  # channel: (reliable, latched, depth)
    "map": (True, False, 32),
    "claims": (True, False, 10),
    "goals": (True, True, 20),
    "heartbeat": (False, False, 5),
}


def topics(cfg: EdgeConfig) -> dict[str, str]:
    t = cfg.team
    return {
        "map": t.map_topic,
        "claims": t.claims_topic,
        "goals": t.goals_topic,
        "heartbeat": t.heartbeat_topic,
    }


class RosTransport:
    def __init__(self, cfg: EdgeConfig, node=None, name: str | None = None):
        """``node``: an ``edge.ros.node.RosNode`` to share (``edge run`` on ROS); by default one of
        its own, named ``anygoal_team_<robot id>``."""
        from edge.ros.node import RosNode, qos

        self._own = node is None
        self.ros = node or RosNode(cfg, name or f"anygoal_team_{cfg.team.robot_id}")
        self.inbox = Inbox()
        self._cls = self.ros.kit.cls(MSGTYPE)
        self._pubs = {}
        self._subs = []
        for ch, topic in topics(cfg).items():
            reliable, latched, depth = _QOS[ch]
            profile = qos(reliable=reliable, latched=latched, depth=depth)
            self._pubs[ch] = self.ros.node.create_publisher(self._cls, topic, profile)
            self._subs.append(
                self.ros.node.create_subscription(self._cls, topic, self._callback(ch), profile)
            )

    def _callback(self, channel: str):
        def cb(msg) -> None:
            data = msg.data
            self.inbox.put(channel, data.tobytes() if isinstance(data, array.array) else bytes(data))

        return cb

    def send(self, channel: str, data: bytes) -> None:
        if channel not in CHANNELS:
            raise ValueError(f"unknown channel {channel!r}")
        msg = self._cls()
        msg.data = array.array("B", data)
        self._pubs[channel].publish(msg)

    def poll(self) -> list[tuple[str, bytes]]:
        return self.inbox.drain()

    def matched(self) -> int:
        """Subscriptions matched by this robot's map publisher (discovery progress)."""
        return self._pubs["map"].get_subscription_count()

    def close(self) -> None:
        if self._own:
            self.ros.close()
