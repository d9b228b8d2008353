"""What a librealsense ``.db3`` recording holds, read beside the SDK, so a playback can tell a damaged
frame from the end of the file and restart past it.

The recording is a ROS 2 sqlite bag; it is opened read-only with the standard library and only the
depth stream's metadata strings are read (``Frame number=..;timestamp=..;``): where each depth frame
lies in the file (bag time, ns from the first message) and its SDK timestamp (ms), which is what
the delivered frames carry. Nothing in the file is executed or unpickled.
"""

from __future__ import annotations

import bisect
import re
import sqlite3
import struct
from dataclasses import dataclass
from pathlib import Path

_STAMP = re.compile(r"(?:^|;)timestamp=([-+0-9.eE]+);")


@dataclass(frozen=True)
class RecordedFrames:
    at_ns: tuple[int, ...]  # each depth frame's place in the file, in file order
    stamp_ms: tuple[float, ...]  # its SDK timestamp

    def __len__(self) -> int:
        return len(self.at_ns)

    def index_of(self, stamp_ms: float) -> int:
        """The recorded frame a delivered frame is (nearest SDK timestamp)."""
        i = bisect.bisect_left(self.stamp_ms, stamp_ms)
        if i > 0 and (i == len(self) or stamp_ms - self.stamp_ms[i - 1] <= self.stamp_ms[i] - stamp_ms):
            return i - 1
        return i

    def index_at(self, at_ns: float) -> int:
        """The last frame at or before a place in the file (-1 before the first)."""
        return bisect.bisect_right(self.at_ns, at_ns) - 1


def damaged_index(
    frames: RecordedFrames, last_delivered: int, reached_ns: float | None, known: set[int]
) -> int:
    """Which frame stopped the playback: the one after the last delivered, or (real time, where
    the SDK drops frames nobody took in time) the one at the place the playback had reached; one
    already known to be damaged means the restart past it delivered nothing, so the next one."""
    k = last_delivered + 1
    if reached_ns is not None:
        k = max(k, frames.index_at(reached_ns))
    while k in known:
        k += 1
    return k


def read_recorded_frames(path: Path) -> RecordedFrames | None:
    """The depth frames of a ``.db3``; None for a file that is not one (the SDK's own error then)."""
    try:
        db = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True)
    except sqlite3.Error:
        return None
    try:
        t0 = db.execute("SELECT min(timestamp) FROM messages").fetchone()[0]
        rows = db.execute(
            "SELECT m.timestamp, m.data FROM messages m JOIN topics t ON m.topic_id = t.id "
            "WHERE t.name LIKE '%/Depth\\_%/image/metadata' ESCAPE '\\' ORDER BY m.timestamp"
        ).fetchall()
    except sqlite3.Error:
        return None
    finally:
        db.close()
    at, stamps = [], []
    for ts, data in rows:
        m = _STAMP.search(_cdr_string(data))
        if m is not None:
            at.append(int(ts - t0))
            stamps.append(float(m.group(1)))
    if t0 is None or not at or stamps != sorted(stamps):
        return None
    return RecordedFrames(tuple(at), tuple(stamps))


def _cdr_string(data: bytes) -> str:
    """A serialised ``std_msgs/String``: 4 bytes of encapsulation, a uint32 length, the text."""
    if len(data) < 8:
        return ""
    (n,) = struct.unpack_from("<I", data, 4)
    return bytes(data[8 : 8 + n]).decode("utf-8", "replace").rstrip("\x00")
