"""``edge run``'s entry to the ROS 2 node (``edge.ros.node``); importing this imports no ROS."""

from __future__ import annotations


def open_ros(cfg, submitter, options=None):
    from edge.ros.node import open_ros as _open

    return _open(cfg, submitter, options)
