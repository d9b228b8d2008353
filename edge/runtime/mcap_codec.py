"""The JSON encodings of an MCAP recording's ``std_msgs/String`` records, and their checked decoding.

Every ``*_from_json`` checks what it reads: a missing key, a value of the wrong type or an unknown
name raises :class:`DecodeError` saying which key (``goal_detections[0]: mask: missing key 'runs'``);
the reader adds the file, the topic and the message index. Stamps travel as integer nanoseconds
(``seconds_to_ns`` is exact both ways for the stamps that occur).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import numpy as np

from edge.decision.actions import Action
from edge.decision.judge import answer_from_json, answer_to_json
from edge.mapping.goal_projector import GoalDetection
from edge.perception.interface import PerceptionOutput
from edge.runtime.interfaces import (
    ActionCommand,
    GoalEvent,
    PerceptionRecord,
    SafetyEvent,
    VLMAnswerRecord,
)

GOAL_EVENT_KINDS = ("accepted", "rejected", "started", "finished")
SAFETY_EVENT_KINDS = ("estop", "hold", "resume")


class RecordingError(ValueError):
    """A recording that cannot be read or replayed; ``str()`` names the file and what is wrong."""


class DecodeError(RecordingError):
    """One record is malformed; ``str()`` says which key and how (the reader adds where)."""


def seconds_to_ns(t: float) -> int:
    """Exact: the integer nanoseconds nearest to the float ``t`` (so ns -> s returns ``t``)."""
    n, d = float(t).as_integer_ratio()
    return (2 * n * 10**9 + d) // (2 * d)


def ns_to_seconds(ns: int) -> float:
    return ns / 10**9  # int / int is correctly rounded in Python


# --- checked access ------------------------------------------------------------------------

_REQUIRED = object()


def _short(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


_KINDS: dict[str, tuple[Callable[[Any], bool], str]] = {
    "int": (_is_int, "an integer"),
    "num": (_is_num, "a number"),
    "str": (lambda v: isinstance(v, str), "a string"),
    "bool": (lambda v: isinstance(v, bool), "true or false"),
    "list": (lambda v: isinstance(v, list), "a list"),
    "obj": (lambda v: isinstance(v, dict), "an object"),
}


def need(r: Any, key: str, kind: str, *, optional: bool = False, default: Any = _REQUIRED) -> Any:
    """``r[key]``, checked to be of ``kind`` (``_KINDS``); ``optional``: None is allowed too;
    ``default``: what an absent key reads as (else absence is an error)."""
    if not isinstance(r, dict):
        raise DecodeError(f"expected a JSON object, got {_short(r)}")
    if key not in r:
        if default is not _REQUIRED:
            return default
        raise DecodeError(f"missing key {key!r}")
    v = r[key]
    if v is None and optional:
        return None
    check, what = _KINDS[kind]
    if not check(v):
        raise DecodeError(f"key {key!r}: expected {what}{' or null' * optional}, got {_short(v)}")
    return float(v) if kind == "num" else v


def need_fields(r: Any, fields: tuple[tuple[str, str, bool], ...]) -> None:
    """``need`` each (key, kind, optional) of ``fields``."""
    for key, kind, optional in fields:
        need(r, key, kind, optional=optional)


def within(where: str, fn: Callable, *args: Any) -> Any:
    """``fn(*args)``, its DecodeError (or a KeyError, TypeError, ValueError of a decoder that does
    not check) prefixed by ``where``."""
    try:
        return fn(*args)
    except DecodeError as exc:
        raise DecodeError(f"{where}: {exc}") from None
    except KeyError as exc:
        raise DecodeError(f"{where}: missing key {exc}") from None
    except (TypeError, ValueError) as exc:
        raise DecodeError(f"{where}: {exc}") from None


def need_json(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise DecodeError(f"not JSON ({exc})") from None


# --- masks and records -------------------------------------------------------------------------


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
    shape_list, runs_list = need(rec, "shape", "list"), need(rec, "runs", "list")
    if not all(_is_int(v) and v >= 0 for v in shape_list + runs_list):
        raise DecodeError("mask shape and runs must be integers >= 0")
    shape = tuple(shape_list)
    runs = np.asarray(runs_list, dtype=np.int64)
    if runs.sum() != int(np.prod(shape)):
        raise DecodeError(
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
    emb = need(r, "embedding", "obj", optional=True, default=None)
    box = need(r, "box", "list", optional=True)
    if box is not None and not all(_is_num(v) for v in box):
        raise DecodeError(f"key 'box': expected numbers, got {_short(box)}")
    return GoalDetection(
        within("mask", rle_decode, need(r, "mask", "obj")),
        need(r, "confidence", "num"),
        need(r, "label", "str"),
        None if emb is None else within("embedding", lambda: np.asarray(emb["values"], dtype=emb["dtype"])),
        need(r, "match_score", "num", optional=True),
        None if box is None else tuple(box),
    )


def _dets(r: dict[str, Any], key: str, optional: bool) -> tuple[GoalDetection, ...] | None:
    items = need(r, key, "list", optional=optional)
    if items is None:
        return None
    return tuple(within(f"{key}[{i}]", _det_from_record, d) for i, d in enumerate(items))


def perception_to_json(rec: PerceptionRecord) -> dict[str, Any]:
    out = rec.output
    src = {} if out.detected_on is None else {"detected_on_ns": seconds_to_ns(out.detected_on.stamp)}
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
        **src,  # an async detector's result: the stamp of the frame it was computed on
    }


def perception_from_json(r: dict[str, Any]) -> PerceptionRecord:
    out = PerceptionOutput(
        _dets(r, "goal_detections", optional=True),
        _dets(r, "object_detections", optional=False),
        need(r, "relevance", "num", optional=True),
        dict(need(r, "timings_ms", "obj", optional=True, default=None) or {}),
    )
    return PerceptionRecord(
        need(r, "frame_seq", "int"), ns_to_seconds(need(r, "stamp_ns", "int")), need(r, "detect", "bool"), out
    )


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
    a = need(r, "answer", "obj", optional=True)
    answer = None if a is None else within("answer", answer_from_json, need(a, "decision_id", "int"), a)
    return VLMAnswerRecord(
        need(r, "decision_id", "int"),
        ns_to_seconds(need(r, "stamp_ns", "int")),
        answer,
        need(r, "status", "str"),
        need(r, "detail", "obj", optional=True),
        need(r, "late", "bool", default=False),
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
    name = need(r, "action", "str", optional=True)
    if name is not None and name not in Action.__members__:
        raise DecodeError(f"key 'action': unknown action {name!r}")
    return ActionCommand(
        action=None if name is None else Action[name],
        status=need(r, "status", "str"),
        seq=need(r, "seq", "int"),
        stamp=ns_to_seconds(need(r, "stamp_ns", "int")),
        frame_seq=need(r, "frame_seq", "int"),
        goal_id=need(r, "goal_id", "str"),
        period_s=need(r, "period_s", "num"),
        trace=need(r, "trace", "obj", optional=True),
        latency_s=need(r, "latency_s", "num", default=0.0),
    )


def goal_event_to_json(e: GoalEvent) -> dict[str, Any]:
    return {
        "kind": e.kind,
        "request": None if e.request is None else e.request.to_record(),
        "reason": e.reason,
        "stamp_ns": seconds_to_ns(e.stamp),
        "raw": e.raw,
    }


_REQUEST_FIELDS = (
    ("kind", "str", False),
    ("name", "str", False),
    ("text", "str", True),
    ("image_path", "str", True),
    ("id", "str", False),
    ("max_steps", "int", True),
    ("max_wall_s", "num", True),
    ("preempt", "bool", False),
    ("source", "str", False),
)


def _check_request(r: dict[str, Any]) -> dict[str, Any]:
    need_fields(r, _REQUEST_FIELDS)
    if r["kind"] not in ("object", "description", "image"):
        raise DecodeError(f"key 'kind': unknown goal kind {r['kind']!r}")
    return r


def goal_event_from_json(r: dict[str, Any]) -> dict[str, Any]:
    """The record itself (tools read it as a dict), checked: what a replay reads is there."""
    kind = need(r, "kind", "str")
    if kind not in GOAL_EVENT_KINDS:
        raise DecodeError(f"key 'kind': unknown goal event {kind!r}")
    request = need(r, "request", "obj", optional=True)
    if request is not None:
        within("request", _check_request, request)
    elif kind != "rejected":
        raise DecodeError(f"key 'request': a {kind!r} goal event needs its request")
    need_fields(r, (("reason", "str", False), ("stamp_ns", "int", False)))
    _check_position(r)
    return r


def safety_to_json(e: SafetyEvent) -> dict[str, Any]:
    return {
        "kind": e.kind,
        "engaged": e.engaged,
        "reason": e.reason,
        "causes": list(e.causes),
        "stamp_ns": seconds_to_ns(e.stamp),
    }


def safety_from_json(r: dict[str, Any]) -> dict[str, Any]:
    kind = need(r, "kind", "str")
    if kind not in SAFETY_EVENT_KINDS:
        raise DecodeError(f"key 'kind': unknown safety event {kind!r}")
    need_fields(r, (("engaged", "bool", False), ("reason", "str", False), ("stamp_ns", "int", False)))
    if not all(isinstance(c, str) for c in need(r, "causes", "list")):
        raise DecodeError("key 'causes': expected a list of strings")
    _check_position(r)
    return r


def _check_position(r: dict[str, Any]) -> None:
    need(r, "after_frame_ns", "int", optional=True, default=None)
    need(r, "stepped", "bool", default=False)


def status_from_json(r: dict[str, Any]) -> dict[str, Any]:
    pos = need(r, "position", "obj", default=None)
    if pos is not None:
        within("position", _check_position, pos)
        key = need(pos, "key", "list")
        if len(key) != 4 or not all(_is_int(v) for v in key[:3]) or not isinstance(key[3], list):
            raise DecodeError(
                f"position: key 'key': expected [goals, e-stops, decisions, causes], got {_short(key)}"
            )
    return r


def _jsonable(obj: Any) -> Any:
    """Traces may hold numpy scalars; JSON wants plain numbers."""
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def dumps(record: Any) -> str:
    return json.dumps(record, sort_keys=True, separators=(",", ":"), default=_jsonable)
