"""Record a run's observation stream and decisions; replay the observations through the runtime.

A recording is a directory (no pickle anywhere), format ``anygoal-recording`` version 2:

- ``meta.json``: the format and version, the effective config, the number of agents, the event
  types the writer used.
- ``events.jsonl``: one JSON object per line, flushed as it goes (a crash loses at most the
  current step). ``goal`` records start a subtask; ``step`` records carry the actions and traces
  of every agent, the goal they belong to and the SHA-256 of their observation file, and with a
  VLM the judge's answers under ``judge`` (one list per agent, ``judge_record.answer_record``).
- ``obs/NNNNNN.npz``: the exact arrays each agent was given (depth, pose, stamp, relevance,
  detection masks); ``obs/goal_NNNNNN.npy`` for image goals.
- ``manifest.json``, written when the recorder closes: what the recording holds (each goal with its
  step count and how it ended, the total steps, the event counts by type, the line count and
  SHA-256 of ``events.jsonl``) and whether the run finished.

Replay first checks the recording against its manifest (a cut, reordered, edited or partial
recording is refused with one line saying what is missing; so is a line with a missing key or a
value of the wrong type, naming the line and the key, and an observation or image file that does
not load, naming the file), then feeds the observations to a
fresh Team and compares every action and trace; the judge's recorded answers stand in for the
VLM (``judge_record.ReplayJudge``), and an answer asked for but not recorded, or recorded but
never asked for, is a mismatch. New kinds of events (e.g. the VLM's answers) get
their own ``type`` and a reader in ``_READERS``; a version the reader does not know is refused.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import sys
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from edge.config.loader import ConfigError, load_recorded, to_dict
from edge.config.schema import EdgeConfig
from edge.decision.actions import Action
from edge.decision.agent import Observation, StepResult
from edge.decision.goals import Goal
from edge.geometry.transforms import Pose2D
from edge.mapping.goal_projector import GoalDetection
from edge.runtime.mcap_codec import DecodeError, need, need_fields, within
from sim_harness.judge_record import ReplayJudge
from sim_harness.team import Team

FORMAT = "anygoal-recording"
VERSION = 2
EVENT_TYPES = ("goal", "step")


class RecordingError(ValueError):
    """A recording that cannot be replayed as a whole; ``str()`` is the one line to show."""


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _pack_dets(prefix: str, dets, out: dict) -> None:
    if dets is None:
        out[f"{prefix}_n"] = np.array(-1)
        return
    out[f"{prefix}_n"] = np.array(len(dets))
    if dets:
        out[f"{prefix}_masks"] = np.packbits(np.stack([np.asarray(d.mask, bool) for d in dets]), axis=-1)
        out[f"{prefix}_conf"] = np.array([float(d.confidence) for d in dets])
        out[f"{prefix}_labels"] = np.array([str(d.label) for d in dets])
        out[f"{prefix}_match"] = np.array(
            [np.nan if d.match_score is None else float(d.match_score) for d in dets]
        )
        if all(d.embedding is not None for d in dets):
            out[f"{prefix}_emb"] = np.stack([np.asarray(d.embedding) for d in dets])


def _unpack_dets(prefix: str, z, shape) -> tuple[GoalDetection, ...] | None:
    n = int(z[f"{prefix}_n"])
    if n == -1:
        return None
    if n == 0:
        return ()
    masks = np.unpackbits(z[f"{prefix}_masks"], axis=-1, count=shape[1]).astype(bool)
    files = set(z.files)
    match = z[f"{prefix}_match"] if f"{prefix}_match" in files else np.full(n, np.nan)
    emb = z[f"{prefix}_emb"] if f"{prefix}_emb" in files else None
    return tuple(
        GoalDetection(
            masks[i],
            float(z[f"{prefix}_conf"][i]),
            str(z[f"{prefix}_labels"][i]),
            embedding=None if emb is None else emb[i],
            match_score=None if math.isnan(float(match[i])) else float(match[i]),
        )
        for i in range(n)
    )


def end_of(actions: list[str | None]) -> str:
    """How a subtask's last recorded step ended it: a STOP, every agent done, or the harness's cap."""
    if "STOP" in actions:
        return "stop"
    if all(a is None for a in actions):
        return "agents_done"
    return "step_cap"


class Recorder:
    """Writes a recording as the run goes; ``close()`` seals it with its manifest.

    ``close()`` called while an exception propagates (the runner closes in ``finally``) marks the
    recording unfinished, so it can never replay as a whole run.
    """

    def __init__(self, root: str | Path, cfg: EdgeConfig, n_agents: int):
        self.root = Path(root)
        (self.root / "obs").mkdir(parents=True, exist_ok=True)
        (self.root / "manifest.json").unlink(missing_ok=True)
        meta = {
            "format": FORMAT,
            "version": VERSION,
            "config": to_dict(cfg),
            "agents": n_agents,
            "event_types": list(EVENT_TYPES),
        }
        (self.root / "meta.json").write_text(json.dumps(meta))
        self._events = (self.root / "events.jsonl").open("wb")
        self._digest = hashlib.sha256()
        self._lines = 0
        self._step = 0
        self._goals: list[dict] = []  # what the manifest will list; "end" kept up to date per step
        self._counts = dict.fromkeys(EVENT_TYPES, 0)

    def goal(self, goal: Goal, stamp: float, max_steps: int) -> None:
        rec = {
            "type": "goal",
            "index": len(self._goals),
            "modality": goal.modality,
            "category": goal.category,
            "text": goal.text,
            "stamp": stamp,
            "max_steps": max_steps,
            "image": None,
        }
        if goal.image is not None:
            name = f"goal_{self._step:06d}.npy"
            buf = io.BytesIO()
            np.save(buf, goal.image, allow_pickle=False)
            (self.root / "obs" / name).write_bytes(buf.getvalue())
            rec["image"] = name
            rec["image_sha256"] = _sha256(buf.getvalue())
        self._goals.append(
            {
                "index": rec["index"],
                "category": goal.category,
                "modality": goal.modality,
                "steps": 0,
                "end": "no_steps",
            }
        )
        self._write(rec)

    def step(
        self,
        observations: list[Observation],
        results: list[StepResult],
        judged: list[list[dict]] | None = None,
    ) -> None:
        """``judged``: per agent, the judge's answers of this step (``Team.judged``)."""
        if not self._goals:
            raise RuntimeError("Recorder.step before any goal")
        arrays: dict[str, np.ndarray] = {}
        for i, o in enumerate(observations):
            arrays[f"a{i}_depth"] = np.asarray(o.depth)
            arrays[f"a{i}_pose"] = np.array([o.pose.x, o.pose.y, o.pose.yaw])
            arrays[f"a{i}_stamp"] = np.array(o.stamp)
            arrays[f"a{i}_relevance"] = np.array(np.nan if o.relevance is None else o.relevance)
            _pack_dets(f"a{i}_goal", o.goal_detections, arrays)
            _pack_dets(f"a{i}_obj", o.object_detections, arrays)
        buf = io.BytesIO()
        np.savez_compressed(buf, **arrays)
        (self.root / "obs" / f"{self._step:06d}.npz").write_bytes(buf.getvalue())
        actions = [None if r.action is None else r.action.name for r in results]
        rec = {
            "type": "step",
            "index": self._step,
            "goal": len(self._goals) - 1,
            "obs_sha256": _sha256(buf.getvalue()),
            "actions": actions,
            "traces": [r.trace for r in results],
        }
        if judged and any(judged):
            rec["judge"] = judged
        self._write(rec)
        self._goals[-1]["steps"] += 1
        self._goals[-1]["end"] = end_of(actions)  # the last step says how the goal ended
        self._step += 1

    def _write(self, rec: dict) -> None:
        line = (json.dumps(rec) + "\n").encode()
        self._events.write(line)
        self._events.flush()
        self._digest.update(line)
        self._lines += 1
        self._counts[rec["type"]] += 1

    def close(self, error: str | None = None) -> None:
        """Seal the recording. ``error``: why the run stopped early (taken from the exception being
        raised when this is called from a ``finally`` block)."""
        if self._events.closed:
            return
        exc = sys.exc_info()[1]
        if error is None and exc is not None:
            error = f"{type(exc).__name__}: {exc}"
        self._events.close()
        if error is not None and self._goals:
            self._goals[-1]["end"] = "interrupted"
        manifest = {
            "format": FORMAT,
            "version": VERSION,
            "complete": error is None,
            "error": error,
            "goals": self._goals,
            "steps": self._step,
            "counts": self._counts,
            "events": {"lines": self._lines, "sha256": self._digest.hexdigest()},
        }
        tmp = self.root / "manifest.json.tmp"
        tmp.write_text(json.dumps(manifest))
        tmp.replace(self.root / "manifest.json")

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()  # an exception leaving the block is the one close() sees being raised


@dataclass(frozen=True)
class ReplayReport:
    steps: int
    mismatches: list[str]
    problem: str | None = None  # why the recording cannot be replayed as a whole run

    @property
    def identical(self) -> bool:
        return self.problem is None and not self.mismatches


def load_observations(z, n_agents: int) -> list[Observation]:
    obs = []
    for i in range(n_agents):
        depth = z[f"a{i}_depth"]
        x, y, yaw = (float(v) for v in z[f"a{i}_pose"])
        rel = float(z[f"a{i}_relevance"])
        obs.append(
            Observation(
                depth=depth,
                pose=Pose2D(x, y, yaw),
                stamp=float(z[f"a{i}_stamp"]),
                goal_detections=_unpack_dets(f"a{i}_goal", z, depth.shape),
                object_detections=_unpack_dets(f"a{i}_obj", z, depth.shape) or (),
                relevance=None if math.isnan(rel) else rel,
            )
        )
    return obs


def _observations(path: Path, n_agents: int) -> list[Observation]:
    with np.load(path, allow_pickle=False) as z:
        return load_observations(z, n_agents)


def _read_json(path: Path, what: str) -> dict:
    if not path.is_file():
        raise RecordingError(f"{path}: missing ({what})")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RecordingError(f"{path}: unreadable ({exc})") from None
    if not isinstance(doc, dict):
        raise RecordingError(f"{path}: expected a JSON object")
    return doc


def _check_format(path: Path, doc: dict) -> None:
    if doc.get("format") != FORMAT or doc.get("version") != VERSION:
        got = f"{doc.get('format', 'anygoal-recording')} version {doc.get('version', 1)}"
        raise RecordingError(f"{path}: {got}; this replay reads {FORMAT} version {VERSION} (record again)")


@dataclass
class _Expect:
    """What the events must contain, from the manifest, checked line by line."""

    manifest: dict
    agents: int = 1
    goals: list[dict] = field(default_factory=list)  # as read from the events
    steps: int = 0
    last_actions: list = field(default_factory=list)


def verify(root: str | Path) -> tuple[dict, dict, list[dict]]:
    """(meta, manifest, events) of a recording that holds everything its manifest says, or
    RecordingError naming the first thing missing or out of place."""
    root = Path(root)
    if not root.is_dir():
        raise RecordingError(f"{root}: not a recording directory")
    meta = _read_json(root / "meta.json", "the recording's config")
    _check_format(root / "meta.json", meta)
    man_path = root / "manifest.json"
    manifest = _read_json(man_path, "the recording was never closed: the run did not finish")
    _check_format(man_path, manifest)
    _check_manifest(man_path, manifest)
    if not manifest.get("complete"):
        g = manifest["goals"][-1]["index"] if manifest.get("goals") else None
        where = "" if g is None else f" during goal {g} after {manifest['steps']} steps"
        raise RecordingError(f"{root}: partial recording: the run stopped{where} ({manifest.get('error')})")
    ev_path = root / "events.jsonl"
    if not ev_path.is_file():
        raise RecordingError(f"{ev_path}: missing (the goals and steps)")
    raw = ev_path.read_bytes()
    lines = raw.splitlines()
    want_goals = manifest["goals"]
    exp = _Expect(manifest, _agents(root / "meta.json", meta))
    events = []
    for no, line in enumerate(lines, 1):
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            raise RecordingError(
                f"{ev_path}:{no}: not a JSON line (cut or edited; the manifest lists "
                f"{manifest['events']['lines']} lines)"
            ) from None
        kind = rec.get("type") if isinstance(rec, dict) else None
        reader = _READERS.get(kind)
        if reader is None:
            raise RecordingError(
                f"{ev_path}:{no}: unknown event type {kind!r} (format {VERSION} has {', '.join(EVENT_TYPES)})"
            )
        reader.check(rec, exp, f"{ev_path}:{no}", root)
        events.append(rec)
    _close_goal(exp, f"{ev_path}:{len(lines)}")
    if len(exp.goals) < len(want_goals):
        g = want_goals[len(exp.goals)]
        raise RecordingError(
            f"{ev_path}: cut after line {len(lines)} of {manifest['events']['lines']}: goals "
            f"{g['index']}-{want_goals[-1]['index']} of {len(want_goals)} missing "
            f"(from {g['modality']} {g['category']!r}, {g['steps']} steps)"
        )
    if len(lines) != manifest["events"]["lines"] or _sha256(raw) != manifest["events"]["sha256"]:
        raise RecordingError(
            f"{ev_path}: content differs from the manifest's digest ({len(lines)} lines, manifest "
            f"{manifest['events']['lines']}): edited or reordered"
        )
    return meta, manifest, events


def _agents(path: Path, meta: dict) -> int:
    n = meta.get("agents")
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise RecordingError(f"{path}: 'agents' must be a whole number >= 1, got {n!r}")
    return n


def _checked(where: str, check, *args) -> None:
    """``check(*args)``; a malformed field is one RecordingError naming the line and the key."""
    try:
        check(*args)
    except DecodeError as exc:
        raise RecordingError(f"{where}: {exc}") from None


_GOAL_FIELDS = (
    ("index", "int", False),
    ("modality", "str", False),
    ("category", "str", False),
    ("text", "str", True),
    ("stamp", "num", False),
    ("max_steps", "int", False),
    ("image", "str", True),
)


def _check_goal_fields(rec: dict) -> None:
    need_fields(rec, _GOAL_FIELDS)
    if rec["modality"] not in ("object", "description", "image"):
        raise DecodeError(f"key 'modality': unknown goal modality {rec['modality']!r}")
    if rec["image"] is not None:
        need(rec, "image_sha256", "str")


def _check_answer(r: dict) -> None:
    need_fields(r, (("decision", "int", False), ("n_frontiers", "int", True), ("status", "str", False)))
    need(r, "late", "bool", default=False)
    if "detail" not in r:
        raise DecodeError("missing key 'detail'")
    a = need(r, "answer", "obj", optional=True)
    if a is not None:
        within("answer", lambda: (need(a, "p_vlm", "list"), need(a, "gate", "num"), need(a, "source", "str")))


def _check_step_fields(rec: dict, n: int) -> None:
    need_fields(rec, (("index", "int", False), ("goal", "int", False), ("obs_sha256", "str", False)))
    actions, traces = need(rec, "actions", "list"), need(rec, "traces", "list")
    if len(actions) != n or len(traces) != n:
        raise DecodeError(f"{len(actions)} actions and {len(traces)} traces for {n} agents")
    bad = [a for a in actions if a is not None and a not in Action.__members__]
    if bad:
        raise DecodeError(f"key 'actions': unknown action {bad[0]!r}")
    if not all(t is None or isinstance(t, dict) for t in traces):
        raise DecodeError("key 'traces': expected an object or null per agent")
    judged = need(rec, "judge", "list", default=None)
    if judged is not None:
        if len(judged) != n or not all(isinstance(j, list) for j in judged):
            raise DecodeError(f"key 'judge': expected a list of answers per agent ({n})")
        for i, answers in enumerate(judged):
            for k, r in enumerate(answers):
                within(f"judge[{i}][{k}]", _check_answer, r)


def _load(path: Path, what: str, load):
    """Arrays from an observation or image file; a file that is not one is a RecordingError."""
    try:
        return load(path)
    except KeyError as exc:
        raise RecordingError(
            f"{path}: {what}: missing an array ({exc.args[0] if exc.args else exc})"
        ) from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise RecordingError(f"{path}: {what}: unreadable ({exc})") from None


def _check_manifest(path: Path, m: dict) -> None:
    ev = m.get("events")
    ok = (
        isinstance(m.get("goals"), list)
        and all(
            isinstance(g, dict) and {"index", "category", "modality", "steps", "end"} <= set(g)
            for g in m["goals"]
        )
        and isinstance(m.get("steps"), int)
        and isinstance(ev, dict)
        and isinstance(ev.get("lines"), int)
        and isinstance(ev.get("sha256"), str)
    )
    if not ok:
        raise RecordingError(f"{path}: malformed manifest (needs goals, steps and events.lines/sha256)")


def _close_goal(exp: _Expect, where: str) -> None:
    """The goal read last must have the step count and ending the manifest gives it."""
    if not exp.goals:
        return
    got = exp.goals[-1]
    want = exp.manifest["goals"][got["index"]]
    if got["steps"] != want["steps"]:
        raise RecordingError(
            f"{where}: goal {got['index']} has {got['steps']} of its {want['steps']} steps "
            f"(cut or lines missing)"
        )
    end = end_of(exp.last_actions) if got["steps"] else "no_steps"
    if end != want["end"]:
        raise RecordingError(f"{where}: goal {got['index']} ends by {end}, the manifest says {want['end']}")


class _GoalReader:
    @staticmethod
    def check(rec: dict, exp: _Expect, where: str, root: Path) -> None:
        _checked(where, _check_goal_fields, rec)
        _close_goal(exp, where)
        k = len(exp.goals)
        want = exp.manifest["goals"]
        if k >= len(want):
            raise RecordingError(f"{where}: goal {rec.get('index')} beyond the manifest's {len(want)} goals")
        if rec.get("index") != k or rec.get("category") != want[k]["category"]:
            raise RecordingError(
                f"{where}: goal {rec.get('index')} ({rec.get('category')!r}) where goal {k} "
                f"({want[k]['category']!r}) was expected (reordered or missing lines)"
            )
        if rec.get("image"):
            img = root / "obs" / rec["image"]
            if not img.is_file() or _sha256(img.read_bytes()) != rec.get("image_sha256"):
                raise RecordingError(f"{img}: missing or differs from its digest at {where}")
        exp.goals.append({"index": k, "steps": 0})

    @staticmethod
    def replay(rec: dict, team: Team, root: Path, n: int, where: str) -> list[str]:
        image = None
        if rec["image"]:
            image = _load(root / "obs" / rec["image"], "goal image", lambda p: np.load(p, allow_pickle=False))
        team.start_goal(
            Goal(rec["modality"], rec["category"], rec["text"], image), rec["stamp"], rec["max_steps"]
        )
        return []


class _StepReader:
    @staticmethod
    def check(rec: dict, exp: _Expect, where: str, root: Path) -> None:
        _checked(where, _check_step_fields, rec, exp.agents)
        if not exp.goals:
            raise RecordingError(f"{where}: step {rec.get('index')} before any goal (lines missing)")
        if rec.get("index") != exp.steps or rec.get("goal") != exp.goals[-1]["index"]:
            raise RecordingError(
                f"{where}: step {rec.get('index')} of goal {rec.get('goal')} where step {exp.steps} of "
                f"goal {exp.goals[-1]['index']} was expected (reordered or missing lines)"
            )
        obs = root / "obs" / f"{exp.steps:06d}.npz"
        if not obs.is_file():
            raise RecordingError(f"{obs}: missing (the observations of step {exp.steps})")
        if _sha256(obs.read_bytes()) != rec.get("obs_sha256"):
            raise RecordingError(f"{obs}: differs from the digest recorded at {where}")
        exp.goals[-1]["steps"] += 1
        exp.steps += 1
        exp.last_actions = rec.get("actions")

    @staticmethod
    def replay(rec: dict, team: Team, root: Path, n: int, where: str) -> list[str]:
        judges = [j for j in team.judges if isinstance(j, ReplayJudge)]
        for i, j in enumerate(judges):
            j.expect((rec.get("judge") or [[]] * n)[i], where)
        obs = _load(
            root / "obs" / f"{rec['index']:06d}.npz",
            f"the observations of step {rec['index']}",
            lambda p: _observations(p, n),
        )
        results = team.step(obs)
        bad: list[str] = []
        for j in judges:
            j.expect([], where)  # every answer recorded for this step was asked for
            bad.extend(j.drain())
        actions = [None if r.action is None else r.action.name for r in results]
        if actions != rec["actions"]:
            bad.append(f"{where}: step {rec['index']}: actions {actions} != recorded {rec['actions']}")
        elif json.dumps([r.trace for r in results]) != json.dumps(rec["traces"]):
            bad.append(f"{where}: step {rec['index']}: decision trace differs")
        return bad


_READERS = {"goal": _GoalReader, "step": _StepReader}


def replay(root: str | Path, max_report: int = 10) -> ReplayReport:
    """Check the recording is whole, then feed its observations to fresh agents: every action and
    trace must match. A recording that is not whole is reported in ``problem`` and not replayed."""
    root = Path(root)
    try:
        meta, _, events = verify(root)
        cfg = load_recorded(meta["config"], source=str(root / "meta.json"))
    except (RecordingError, ConfigError) as exc:
        return ReplayReport(0, [], str(exc))
    n = int(meta["agents"])
    team = Team(cfg, n, judges=[ReplayJudge(i) for i in range(n)] if cfg.vlm.enabled else None)
    mismatches: list[str] = []
    steps = 0
    for line_no, rec in enumerate(events, 1):
        where = f"events.jsonl:{line_no}"
        try:
            mismatches.extend(_READERS[rec["type"]].replay(rec, team, root, n, where))
        except RecordingError as exc:  # an observation or image file that does not load
            return ReplayReport(steps, mismatches, str(exc))
        if rec["type"] == "step":
            steps += 1
        if len(mismatches) >= max_report:
            del mismatches[max_report:]
            break
    return ReplayReport(steps, mismatches)
