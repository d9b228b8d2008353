"""``perception.async_detector: true``: the detector in its own worker, off the 2 Hz tick.

On a CPU the detector (YOLO-World, the masks, one batched CLIP pass over the crops) can take
longer than the mapping period. ``AsyncDetector`` wraps a perception so that the tick only waits
for what it needs on every frame (the CLIP relevance of the view), and the detector works
beside it:

- ``perceive(frame, goal, detect)`` computes this frame's relevance in the caller's thread. A
  frame the pipeline would detect on (``detect``) goes into a one-slot box for the worker; a
  frame still waiting there when a newer one comes is superseded, so the worker always starts on
  the newest frame it was given.
- The worker runs the detector on that frame and keeps its result, stamped with that frame's
  stamp and depth (``SourceFrame``).
- The next ``perceive`` hands the finished result out, once, as this tick's detections with
  ``detected_on`` = their own frame. The result is taken *before* the tick's frame is given to
  the worker, so a result always comes from an older frame than the tick's. A tick without a
  new result carries no detections (``goal_detections`` None: evidence does not decay).

The pose invariant: a detection is projected with the depth and the pose of the frame it was
computed on. The depth travels with the result; the runtime adds the pose at the result's own
stamp from its pose history (``edge.runtime.poses.posed``: no pose there, the result is dropped,
never paired with a newer pose), and the mapper projects the masks with that frame's depth at
that pose and decays evidence in that frame's view (``Mapper.update(detected_on=...)``). The
tick's own depth, pose and relevance go to occupancy and the value map as always.

A goal switch (``prepare_goal``) waits for a detection in flight and discards it and any result
not yet handed out: nothing of one goal's detector reaches the next.

Threads: the inner perception's relevance and detector run concurrently (onnxruntime sessions
allow concurrent runs; ``OnnxPerception`` changes detector state only in ``prepare_goal``, which
never overlaps the worker). Only the robot process wraps its perception
(``edge.runtime.perception.build_robot_perception``); the simulator and replays stay synchronous
and lockstep, and ``async_detector: false`` (the default) leaves the pipeline as it was.

What it gives up (the go1_cpu profile's price): detections are up to one detector period old
when they reach the map (the age is in the output's ``timings_ms['detection_age_ms']``), and the
detector sees at most one frame per period; a moving robot keeps its evidence in the right place
(own pose) but sees a goal that crossed the view between two detector frames later or not at all.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from typing import Any

import numpy as np

from edge.decision.goals import Goal
from edge.mapping.goal_projector import SourceFrame
from edge.perception.interface import Perception, PerceptionInput, PerceptionOutput

log = logging.getLogger("edge.perception")


@dataclass(frozen=True)
class _Job:
    frame: PerceptionInput
    goal: Goal
    epoch: int


@dataclass(frozen=True)
class _Result:
    stamp: float
    depth: np.ndarray
    epoch: int
    output: PerceptionOutput


class AsyncDetector:
    """Implements ``edge.perception.Perception`` around another one (see the module docstring)."""

    def __init__(self, inner: Perception):
        self.inner = inner
        self.name = inner.name
        self._cv = threading.Condition()
        self._detecting = threading.Lock()  # held while the inner detector runs, or a goal is prepared
        self._pending: _Job | None = None
        self._done: _Result | None = None
        self._running = False
        self._epoch = 0
        self._goals: tuple[Goal | None, Goal | None] = (
            None,
            None,
        )  # the goal last prepared, as given and returned
        self._closed = False
        self._thread: threading.Thread | None = None
        self.counts = dict.fromkeys(
            ("queued", "superseded", "finished", "applied", "unapplied", "discarded", "errors"), 0
        )

    def describe(self) -> dict[str, Any]:
        d = dict(self.inner.describe())
        d["summary"] = (
            f"{d.get('summary', '')}; detector asynchronous (each result reaches the map up to one "
            "detector period later, at its own frame's depth and pose)"
        )
        d["params"] = {**d.get("params", {}), "async_detector": True}
        return d

    def stats(self) -> dict[str, int]:
        with self._cv:
            return dict(self.counts)

    # --- the perception thread ---------------------------------------------------------------

    def prepare_goal(self, goal: Goal) -> Goal:
        with self._cv:
            self._epoch += 1
            self.counts["discarded"] += (self._pending is not None) + (self._done is not None)
            self._pending = self._done = None
        with self._detecting:  # a detection in flight finishes first; its result is discarded
            prepared = self.inner.prepare_goal(goal)
        self._goals = (goal, prepared)
        return prepared

    def perceive(self, frame: PerceptionInput, goal: Goal, detect: bool) -> PerceptionOutput:
        if not any(goal is g for g in self._goals):
            goal = self.prepare_goal(goal)
        out = self.inner.perceive(frame, goal, False)  # this frame's relevance
        with self._cv:
            done, self._done = self._done, None  # taken before this frame can be queued: older
            if detect and not self._closed:
                self.counts["superseded"] += self._pending is not None
                self.counts["queued"] += 1
                self._pending = _Job(frame, goal, self._epoch)
                self._start()
                self._cv.notify_all()
            if done is not None:
                self.counts["applied"] += 1
        if done is None:
            return PerceptionOutput(None, (), out.relevance, timings_ms=dict(out.timings_ms))
        timings = {**out.timings_ms, **{f"async_{k}": v for k, v in done.output.timings_ms.items()}}
        timings["detection_age_ms"] = (frame.stamp - done.stamp) * 1e3
        return PerceptionOutput(
            done.output.goal_detections,
            done.output.object_detections,
            out.relevance,
            timings_ms=timings,
            detected_on=SourceFrame(done.stamp, done.depth),
        )

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Until the worker has nothing queued or running (tests, benchmarks); False on timeout."""
        with self._cv:
            return self._cv.wait_for(lambda: self._pending is None and not self._running, timeout)

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._pending = None
            self._cv.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    # --- the worker --------------------------------------------------------------------------

    def _start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._work, name="edge-detector", daemon=True)
            self._thread.start()

    def _detect(self, frame: PerceptionInput, goal: Goal) -> PerceptionOutput:
        only = getattr(self.inner, "detect_only", None)
        if only is not None:
            return only(frame, goal)
        return self.inner.perceive(frame, goal, True)

    def _work(self) -> None:
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._pending is not None or self._closed)
                if self._closed:
                    return
                job, self._pending = self._pending, None
                self._running = True
            out = None
            try:
                with self._detecting:
                    if job.epoch == self._epoch:
                        out = self._detect(job.frame, job.goal)
            except Exception as exc:
                log.error("async detector failed on the frame at %r: %s", job.frame.stamp, exc)
                with self._cv:
                    self.counts["errors"] += 1
            with self._cv:
                self._running = False
                if out is not None and job.epoch == self._epoch:
                    self.counts["unapplied"] += self._done is not None
                    self.counts["finished"] += 1
                    self._done = _Result(job.frame.stamp, job.frame.depth, job.epoch, out)
                elif out is not None:
                    self.counts["discarded"] += 1
                self._cv.notify_all()
