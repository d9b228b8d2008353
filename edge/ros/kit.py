"""Message kits: one way to build ROS 2 messages for two back ends.

The node publishes rclpy's generated classes; the MCAP recorder writes ``rosbags`` typestore
classes (pure Python, CDR-compatible, no ROS install needed). Both take every field as a keyword,
so ``edge.ros.messages`` builds each message once, through a kit, for either back end. Kits differ
only in how an unbounded primitive sequence (``int8[] data``) is given: rclpy wants an
``array.array``, rosbags a numpy array. Neither kit imports anything until it is used.
"""

from __future__ import annotations

import array
import importlib
from typing import Any, Protocol

import numpy as np

# The ROS 2 distribution of the PyPI wheels (rclpy 9.x, rcl 10.x) and of the recorder's typestore.
ROS_DISTRO = "kilted"

_TYPECODES = {
    np.dtype(np.int8): "b",
    np.dtype(np.uint8): "B",
    np.dtype(np.int16): "h",
    np.dtype(np.uint16): "H",
    np.dtype(np.int32): "i",
    np.dtype(np.uint32): "I",
    np.dtype(np.int64): "q",
    np.dtype(np.uint64): "Q",
    np.dtype(np.float32): "f",
    np.dtype(np.float64): "d",
}


class MessageKit(Protocol):
    def new(self, msgtype: str, **fields: Any) -> Any:
        """A message of ``msgtype`` ("nav_msgs/msg/OccupancyGrid") with every field given."""
        ...

    def seq(self, values: np.ndarray) -> Any:
        """The value of an unbounded primitive sequence field holding ``values``."""
        ...

    def byte(self, value: int) -> Any:
        """The value of a ``byte`` field (rclpy: ``bytes`` of length 1; rosbags: ``int``)."""
        ...


class RclpyKit:
    """rclpy's generated message classes (needs the ROS 2 message wheels, not rclpy itself)."""

    def __init__(self) -> None:
        self._classes: dict[str, type] = {}

    def cls(self, msgtype: str) -> type:
        found = self._classes.get(msgtype)
        if found is None:
            pkg, kind, name = msgtype.split("/")
            found = getattr(importlib.import_module(f"{pkg}.{kind}"), name)
            self._classes[msgtype] = found
        return found

    def new(self, msgtype: str, **fields: Any) -> Any:
        return self.cls(msgtype)(**fields)

    def seq(self, values: np.ndarray) -> Any:
        a = np.ascontiguousarray(values)
        return array.array(_TYPECODES[a.dtype], a.tobytes())

    def byte(self, value: int) -> Any:
        return bytes([value])


class RosbagsKit:
    """``rosbags`` typestore classes of the wheels' distribution, for CDR files without ROS."""

    def __init__(self) -> None:
        from rosbags.typesys import Stores, get_typestore

        self.typestore = get_typestore(Stores.ROS2_KILTED)

    def new(self, msgtype: str, **fields: Any) -> Any:
        return self.typestore.types[msgtype](**fields)

    def seq(self, values: np.ndarray) -> Any:
        return np.ascontiguousarray(values)

    def byte(self, value: int) -> Any:
        return int(value)

    def serialize(self, msg: Any) -> bytes:
        return bytes(self.typestore.serialize_cdr(msg, msg.__msgtype__))

    def deserialize(self, data: bytes, msgtype: str) -> Any:
        return self.typestore.deserialize_cdr(data, msgtype)
