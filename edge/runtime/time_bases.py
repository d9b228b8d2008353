"""Two clocks are the most common silent failure of a robot bring-up: frames stamped by the camera
driver (or a recording's own time) and poses stamped by another clock never pair, so the runtime
would run without one decision and exit 0. This check turns that into exit 5 with both seen."""

from __future__ import annotations

from edge.runtime.errors import PoseError

WINDOW_S = 10.0  # frames and poses that mostly do not pair within this: two clocks


class TimeBaseCheck:
    """Counts the mapping stage's frames that found (or did not find) a pose at their stamp."""

    def __init__(self, startup_timeout_s: float):
        self.startup_timeout_s = startup_timeout_s
        self.paired = self.unpaired = 0
        self.done = False

    def frame(self, elapsed_s: float, stamp: float, paired: bool, newest_pose: float | None) -> None:
        """PoseError when poses arrive but, ``startup_timeout_s`` into the run, no frame found one,
        or when more than half of the frames of the first ``WINDOW_S`` did not."""
        if paired:
            self.paired += 1
        else:
            self.unpaired += 1
        if self.done or newest_pose is None:
            return
        failed = self.paired == 0 and elapsed_s > self.startup_timeout_s
        if elapsed_s >= WINDOW_S:
            self.done = True
            failed = failed or self.unpaired > self.paired
        if failed:
            raise PoseError(
                f"{self.unpaired} of {self.paired + self.unpaired} frames found no pose: frames stamped "
                f"{_stamp(stamp)} s, poses {_stamp(newest_pose)} s: poses must be in the "
                "frames' time base (the recording's, in playback)"
            )


def _stamp(t: float) -> str:
    return f"{t:.2e}" if abs(t) >= 1e5 else f"{t:.1f}"
