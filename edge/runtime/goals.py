"""The goal stream while running: a queue behind the current goal, preemption, per-goal budgets,
goals files for scripted runs, and the goal part of the lifelong checkpoint.

All state lives on the loop thread; ``Runtime.submit`` brings goals from other threads here.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from edge.config.schema import EdgeConfig
from edge.runtime.clock import Clock
from edge.runtime.errors import GoalFileError
from edge.runtime.interfaces import GoalError, GoalEvent, GoalRequest, parse_goal, printable

log = logging.getLogger("edge.runtime.goals")


@dataclass
class ActiveGoal:
    """The goal being pursued; ``gen`` changes with every goal switch. ``steps_before`` and
    ``elapsed_before`` are what an earlier run of this process spent on it (restored)."""

    gen: int
    request: GoalRequest
    steps_before: int = 0
    elapsed_before: float = 0.0

    def budget(self, cfg: EdgeConfig) -> tuple[int, float | None]:
        """(max actions, max seconds) left for this goal; the request overrides the profile."""
        steps = self.request.max_steps if self.request.max_steps is not None else cfg.nav.max_steps
        wall = self.request.max_wall_s if self.request.max_wall_s is not None else cfg.nav.max_wall_s
        steps = max(0, steps - self.steps_before)
        if wall is not None:
            wall = max(1e-6, wall - self.elapsed_before)
        return steps, wall


class GoalManager:
    def __init__(self, cfg: EdgeConfig, emit: Callable[[GoalEvent], None], clock: Clock):
        self.cfg = cfg
        self.emit = emit
        self.clock = clock
        self.current: ActiveGoal | None = None
        self.queue: deque[GoalRequest] = deque()
        self.replayed: set[str] = set()  # sources of scripted goals already accepted (not re-run)
        self._gen = 0
        self.finished = 0

    def submit(
        self, raw: Any, source: str = "", base_dir: str | Path | None = None, replayable: bool = False
    ) -> GoalRequest:
        """Parse, validate and queue a goal (loop thread). Raises GoalError after logging it.
        ``replayable``: the source is a goals file, remembered so a restart does not re-run it."""
        try:
            req = parse_goal(raw, source, base_dir, self.cfg.goals.max_text_chars)
            if not req.preempt and len(self.queue) >= self.cfg.runtime.goal_queue:
                raise GoalError(f"goal queue is full ({self.cfg.runtime.goal_queue} waiting)", source)
        except GoalError as exc:
            self.reject(exc, raw)
            raise
        if replayable:
            self.replayed.add(req.source)
        self.accept(req)
        return req

    def reject(self, exc: GoalError, raw: Any) -> None:
        text = printable(raw if isinstance(raw, str) else repr(raw))
        log.warning("goal rejected: %s", exc)
        self.emit(GoalEvent("rejected", None, exc.reason, self.clock.now(), text))

    def accept(self, req: GoalRequest) -> None:
        log.info("goal accepted: %s%s", req.describe(), " (preempts)" if req.preempt else "")
        self.emit(GoalEvent("accepted", req, "", self.clock.now()))
        if req.preempt:
            self.queue.clear()
            if self.current is not None:
                self._end("preempted")
            self.queue.append(req)
        else:
            self.queue.append(req)
        if self.current is None:
            self._next()

    def finish(self, gen: int, reason: str) -> None:
        """The goal of generation ``gen`` ended (STOP, budget, failure); a stale ``gen`` is ignored."""
        if self.current is None or self.current.gen != gen:
            return
        self._end(reason)
        self._next()

    def _end(self, reason: str) -> None:
        cur = self.current
        self.current = None
        self.finished += 1
        log.info("goal finished (%s): %s", reason, cur.request.describe())
        self.emit(GoalEvent("finished", cur.request, reason, self.clock.now()))

    def _next(self, steps_before: int = 0, elapsed_before: float = 0.0) -> None:
        if not self.queue:
            return
        self._gen += 1
        self.current = ActiveGoal(self._gen, self.queue.popleft(), steps_before, elapsed_before)
        log.info("goal started: %s", self.current.request.describe())
        self.emit(GoalEvent("started", self.current.request, "", self.clock.now()))

    # --- checkpoint ------------------------------------------------------------------------

    def export_state(self, progress: tuple[int, int, float] | None) -> tuple[dict, dict[str, np.ndarray]]:
        """``progress``: (gen, actions spent, seconds spent) of the agent's current goal."""
        arrays: dict[str, np.ndarray] = {}

        def record(req: GoalRequest, key: str) -> dict:
            rec = req.to_record()
            if req.image is not None:
                arrays[key] = req.image
            return rec

        cur = None
        if self.current is not None:
            steps, elapsed = self.current.steps_before, self.current.elapsed_before
            if progress is not None and progress[0] == self.current.gen:
                steps, elapsed = steps + progress[1], elapsed + progress[2]
            cur = {
                "request": record(self.current.request, "current_image"),
                "steps": steps,
                "elapsed_s": elapsed,
            }
        queue = [record(r, f"queue_image_{i}") for i, r in enumerate(self.queue)]
        return {"kind": "goals/1", "current": cur, "queue": queue, "replayed": sorted(self.replayed)}, arrays

    def import_state(self, meta: dict, arrays: dict[str, np.ndarray]) -> None:
        if meta.get("kind") != "goals/1":
            raise ValueError(f"goal state kind {meta.get('kind')!r}, expected 'goals/1'")
        self.replayed |= set(meta.get("replayed", []))
        cur = meta.get("current")
        for i, rec in enumerate(meta.get("queue", [])):
            self.queue.append(_from_record(rec, arrays.get(f"queue_image_{i}")))
        if cur is not None:
            self.queue.appendleft(_from_record(cur["request"], arrays.get("current_image")))
            if self.current is None:
                self._next(int(cur["steps"]), float(cur["elapsed_s"]))
        elif self.current is None:
            self._next()


def _from_record(rec: dict, image: np.ndarray | None) -> GoalRequest:
    req = GoalRequest(
        kind=rec["kind"],
        name=rec["name"],
        text=rec.get("text"),
        image=image,
        image_path=rec.get("image_path"),
        goal_id=rec.get("id") or "",
        max_steps=rec.get("max_steps"),
        max_wall_s=rec.get("max_wall_s"),
        source=rec.get("source") or "",
    )
    try:
        req.to_goal()  # the same checks a fresh goal passes
    except ValueError as exc:
        raise ValueError(f"checkpointed goal {rec!r} is invalid: {exc}") from None
    return replace(req, preempt=False)


# --- goals files ---------------------------------------------------------------------------


@dataclass(frozen=True)
class ScriptedGoal:
    raw: Any
    at_s: float  # seconds after start; 0: queued at once


def load_goal_script(path: str | Path) -> list[ScriptedGoal]:
    """A goals file: a YAML list (or ``goals:`` holding one) of goals as ``parse_goal`` takes them,
    each optionally with ``at_s`` (submit that many seconds after start). The file's structure is
    checked here (GoalFileError, exit 7); each goal is validated when it is submitted, and a
    malformed one is rejected with its reason while the others run."""
    p = Path(path)
    try:
        doc = yaml.safe_load(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise GoalFileError(f"goals file {str(p)!r}: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise GoalFileError(f"goals file {str(p)!r} is not valid YAML: {str(exc).splitlines()[0]}") from None
    if isinstance(doc, dict) and set(doc) == {"goals"}:
        doc = doc["goals"]
    if not isinstance(doc, list):
        raise GoalFileError(f"goals file {str(p)!r}: expected a list of goals (or 'goals:' holding one)")
    out = []
    for i, item in enumerate(doc):
        at = 0.0
        if isinstance(item, dict) and "at_s" in item:
            item = dict(item)
            at = item.pop("at_s")
            if isinstance(at, bool) or not isinstance(at, (int, float)) or not at >= 0:
                raise GoalFileError(f"goals file {str(p)!r}, goal {i}: at_s must be seconds >= 0, got {at!r}")
        out.append(ScriptedGoal(item, float(at)))
    return out


class ScriptedGoalSource:
    """Yields a goals file's goals at their ``at_s`` on the runtime clock (a GoalSource).
    ``replayable``: after a restart, goals this file already delivered are not queued again."""

    replayable = True

    def __init__(self, path: str | Path, clock: Clock):
        self.path = Path(path)
        self.name = str(self.path)
        self.base_dir = self.path.parent
        self.items = load_goal_script(self.path)
        self.clock = clock

    async def goals(self) -> AsyncIterator[Any]:
        t0 = self.clock.now()
        for item in sorted(self.items, key=lambda g: g.at_s):
            await self.clock.sleep_until(t0 + item.at_s)
            yield item.raw
