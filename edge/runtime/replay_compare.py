"""What ``edge replay`` compares: every output topic of a recording against what the replay produced.

Each difference is one line naming the topic, the message index (0-based, in log-time order on
that topic, as the reader counts) and the first field that differs:
``/cmd/discrete_action message 3: data: replay 2 (TURN_LEFT), recorded 1 (FORWARD)``.

| topic                     | compared                                                            |
|---------------------------|---------------------------------------------------------------------|
| ``ros.action_topic``      | every discrete action (``data``)                                    |
| ``ros.trace_topic``       | every field of each decision but ``latency_s`` (frame arrival to    |
|                           | command on the runtime clock: wall time on a robot) and             |
|                           | ``frame_seq`` (a robot counts every camera frame, a replay the      |
|                           | frames it feeds: frames are identified by their stamp)              |
| ``ros.goal_events_topic`` | ``kind``, ``request``, ``reason`` of each event but rejections      |
|                           | (a rejected goal is not sent again: its input is kept truncated)    |
| ``/anygoal/status``       | ``STATUS_FIELDS`` of each status at a ``position.key`` the replay's |
|                           | own statuses reached (all of them for a lockstep recording; a       |
|                           | robot's statuses tick on its wall clock, so only some there)        |

Not compared, and why: stage timings, latencies, uptime, drop and frame counters, checkpoint and
watchdog counters of a status (wall-clock timing); its ``holds`` and ``hold_reason`` (how often
and why the robot held for *stale* data depends on when data arrived; e-stop holds show in
``state`` and in the decisions); the hold and resume events of ``/anygoal/safety`` (the same
reason: the e-stop states there are inputs, replayed); ``ros.cmd_vel_topic`` (not recorded: a pure
function of the discrete actions and holds, see ``recording_mcap``).
"""

from __future__ import annotations

import json
import math
from typing import Any

from edge.runtime.interfaces import ActionCommand
from edge.runtime.mcap_codec import action_to_json, dumps
from edge.runtime.recording_mcap import STATUS_TOPIC, Recording

STATUS_FIELDS = ("state", "goal", "queued_goals", "goals_finished", "decisions")
TRACE_IGNORED = ("latency_s", "frame_seq")
GOAL_EVENT_FIELDS = ("kind", "request", "reason")
_ABSENT = object()


def normalized(value: Any) -> Any:
    """As a recording holds it: through JSON once (tuples become lists, numpy scalars numbers)."""
    return json.loads(dumps(value))


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


def first_difference(a: Any, b: Any, path: str = "") -> tuple[str, Any, Any] | None:
    """(path, a's value, b's value) of the first leaf where JSON values ``a`` and ``b`` differ
    (keys in sorted order, list items in order), or None when they are the same."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            sub = f"{path}.{k}" if path else str(k)
            if k not in a or k not in b:
                return sub, a.get(k, _ABSENT), b.get(k, _ABSENT)
            d = first_difference(a[k], b[k], sub)
            if d is not None:
                return d
        return None
    if isinstance(a, list) and isinstance(b, list):
        for i, (x, y) in enumerate(zip(a, b, strict=False)):
            d = first_difference(x, y, f"{path}[{i}]")
            if d is not None:
                return d
        if len(a) != len(b):
            return f"{path} (length)", len(a), len(b)
        return None
    return None if _same(a, b) else (path or "value", a, b)


def _show(v: Any) -> str:
    if v is _ABSENT:
        return "absent"
    text = json.dumps(v, sort_keys=True) if not isinstance(v, str) else repr(v)
    return text if len(text) <= 80 else text[:77] + "..."


def _differs(where: str, replay: Any, recorded: Any) -> str | None:
    d = first_difference(replay, recorded)
    if d is None:
        return None
    path, a, b = d
    return f"{where}: {path}: replay {_show(a)}, recorded {_show(b)}"


class Report:
    """Mismatch lines per topic, at most ``limit`` each (then how many more)."""

    def __init__(self, limit: int):
        self.limit = limit
        self.lines: list[str] = []
        self.compared: dict[str, int] = {}
        self._per: dict[str, int] = {}

    def check(self, topic: str, line: str | None) -> None:
        self.compared[topic] = self.compared.get(topic, 0) + 1
        if line is not None:
            self.add(topic, line)

    def add(self, topic: str, line: str) -> None:
        n = self._per[topic] = self._per.get(topic, 0) + 1
        if n <= self.limit:
            self.lines.append(line)

    def counts(self, topic: str, replayed: int, recorded: int) -> None:
        if replayed != recorded:
            self.add(topic, f"{topic}: {replayed} messages replayed, {recorded} recorded")

    def finish(self) -> list[str]:
        out = list(self.lines)
        for topic, n in self._per.items():
            if n > self.limit:
                out.append(f"{topic}: {n - self.limit} more differences not listed")
        return out


def compare_actions(report: Report, topic: str, replayed: list[ActionCommand], recorded: list) -> None:
    sent = [c.action for c in replayed if c.action is not None]
    for i, (a, b) in enumerate(zip(sent, recorded, strict=False)):
        bad = (
            None
            if a == b
            else f"{topic} message {i}: data: replay {int(a)} ({a.name}), recorded {int(b)} ({b.name})"
        )
        report.check(topic, bad)
    report.counts(topic, len(sent), len(recorded))


def _decision(c: ActionCommand) -> dict[str, Any]:
    rec = normalized(action_to_json(c))
    for k in TRACE_IGNORED:
        rec.pop(k, None)
    return rec


def compare_traces(
    report: Report, topic: str, replayed: list[ActionCommand], recorded: list[ActionCommand]
) -> None:
    for i, (a, b) in enumerate(zip(replayed, recorded, strict=False)):
        where = f"{topic} message {i} (decision {b.seq}, frame at {b.stamp!r})"
        report.check(topic, _differs(where, _decision(a), _decision(b)))
    report.counts(topic, len(replayed), len(recorded))


def compare_goal_events(report: Report, topic: str, replayed: list[dict], recorded: list[dict]) -> None:
    kept = [(i, e) for i, e in enumerate(recorded) if e["kind"] != "rejected"]
    for (i, b), a in zip(kept, replayed, strict=False):
        pick = lambda e: {k: e.get(k) for k in GOAL_EVENT_FIELDS}  # noqa: E731
        report.check(topic, _differs(f"{topic} message {i} ({b['kind']})", pick(normalized(a)), pick(b)))
    report.counts(topic, len(replayed), len(kept))


def _key(status: dict) -> tuple | None:
    pos = status.get("position")
    if not isinstance(pos, dict):
        return None
    g, e, a, causes = pos["key"]
    return g, e, a, tuple(causes)


def compare_statuses(report: Report, replayed: list[dict], recorded: list[dict]) -> tuple[int, int]:
    """(compared, recorded) statuses: each recorded one against the replay's at the same key."""
    mine: dict[tuple, dict] = {}
    for s in replayed:
        mine.setdefault(_key(normalized(s)), normalized(s))
    compared = 0
    for i, b in enumerate(recorded):
        a = mine.get(_key(b))
        if a is None or _key(b) is None:
            continue
        compared += 1
        pick = lambda s: {k: s.get(k, _ABSENT) for k in STATUS_FIELDS}  # noqa: E731
        report.check(STATUS_TOPIC, _differs(f"{STATUS_TOPIC} message {i}", pick(a), pick(b)))
    return compared, len(recorded)


def compare_outputs(
    rec: Recording, commands: list[ActionCommand], outputs, limit: int
) -> tuple[list[str], dict[str, int], tuple[int, int]]:
    """Every compared topic of ``rec`` against the replay's ``commands`` and ``outputs``
    (a ``RecordTaker`` of the replay): (mismatch lines, messages compared per topic, statuses)."""
    ros = rec.config.ros
    report = Report(limit)
    compare_actions(report, ros.action_topic, commands, rec.discrete_actions)
    compare_traces(report, ros.trace_topic, commands, rec.actions)
    compare_goal_events(report, ros.goal_events_topic, outputs.goal_events, rec.goal_events)
    statuses = compare_statuses(report, outputs.statuses, rec.statuses)
    return report.finish(), report.compared, statuses
