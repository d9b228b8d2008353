"""``python -m sim_harness explain RUN_DIR``: why each failed subtask of a run failed, from its logs.

Reads only what a run wrote: ``subtasks.csv`` (outcomes), ``funnel.jsonl`` (per subtask: the steps
the goal was in view, from the simulator's truth, and the runtime's stop proposals, holds and end),
``detections.jsonl`` and ``confirms.jsonl``. Each failure gets its funnel: goal first in view,
first detected, first accepted by the projector, first STOP proposed at the goal, each stop
confirmation, holds, and how it ended; then the stage it got stuck at is counted per modality:

- ``never_in_view``: no goal pixel with valid depth was ever in the frame;
- ``in_view_not_detected``: in view, but no detection's mask touched a goal instance (for image and
  description goals this includes the matcher dropping it: those never reach the runtime);
- ``detected_not_accepted``: detected, but the projector refused every such detection;
- ``accepted_not_proposed``: accepted, but no STOP was proposed at the goal;
- ``proposed_refused``: proposed at the goal, refused (DistGate or the judge), and not stopped;
- ``false_stop``: the subtask ended with a STOP away from the goal (whatever the goal's stage);
- ``error``: the episode failed with an exception.

A detection is *of the goal* when its mask has a pixel on a goal instance (``goal_px``), or, in logs
without that field, when its projection landed within ``calibration.labels.ON_GOAL_M`` of it. A
STOP is proposed *at the goal* when its candidate lies within that distance of it or the robot
within the success distance.
"""

from __future__ import annotations

import csv
import json
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from calibration.labels import ON_GOAL_M, landed_on_goal
from sim_harness.metrics import SubtaskOutcome, outcome_from_row

STAGES = (
    "never_in_view",
    "in_view_not_detected",
    "detected_not_accepted",
    "accepted_not_proposed",
    "proposed_refused",
    "false_stop",
    "error",
)
MODALITIES = ("object", "image", "description")


class ExplainError(ValueError):
    """A run directory explain cannot read (one line)."""


@dataclass
class Failure:
    """One failed subtask and the records of it in the logs."""

    outcome: SubtaskOutcome
    position: int  # the subtask's position in its episode (the logs' ``subtask``)
    funnel: dict | None  # its funnel.jsonl line (None: the run predates it, or the episode errored)
    detections: list[dict] = field(default_factory=list)
    confirms: list[dict] = field(default_factory=list)

    @property
    def agents(self) -> list[dict]:
        return [] if self.funnel is None else self.funnel.get("agents", [])

    def in_view(self) -> list[tuple[int, list]]:
        """(agent, range) for every in-view range, by first step."""
        out = [(i, r) for i, a in enumerate(self.agents) for r in a.get("in_view", [])]
        return sorted(out, key=lambda t: (t[1][0], t[0]))

    def goal_detections(self) -> list[dict]:
        return [d for d in self.detections if of_goal(d)]

    def accepted(self) -> list[dict]:
        return [d for d in self.goal_detections() if d.get("reason") == "accepted"]

    def stops(self) -> list[tuple[int, dict]]:
        out = [(i, s) for i, a in enumerate(self.agents) for s in a.get("stops", [])]
        return sorted(out, key=lambda t: (t[1]["step"], t[0]))

    def goal_stops(self) -> list[tuple[int, dict]]:
        success_m = ((self.funnel or {}).get("thresholds") or {}).get("success_m", 1.0)
        return [(i, s) for i, s in self.stops() if at_goal(s, success_m)]

    def confirm_of(self, agent: int, step: int) -> dict | None:
        return next((c for c in self.confirms if c.get("agent") == agent and c.get("step") == step), None)

    @property
    def stage(self) -> str:
        """Where the failure is counted: error, false stop, else the goal's last stage."""
        o = self.outcome
        if o.error:
            return "error"
        return "false_stop" if o.stopped else self.goal_stage

    @property
    def goal_stage(self) -> str:
        """The furthest the goal itself got (``proposed_refused`` once proposed at, however it ended)."""
        if not self.in_view():
            return "never_in_view"
        if not self.goal_detections():
            return "in_view_not_detected"
        if not self.accepted():
            return "detected_not_accepted"
        if not self.goal_stops():
            return "accepted_not_proposed"
        return "proposed_refused"

    @property
    def ending(self) -> str:
        """How it ended: false stop (at what), budget exhausted, unreachable, error."""
        o = self.outcome
        if o.error:
            return f"error: {o.error}"
        if o.stopped:
            return f"false stop ({o.false_stop_kind or 'unknown'})"
        if not o.measured:
            return "unreachable (no finite geodesic to the goal)"
        return "budget exhausted"


def of_goal(det: dict) -> bool:
    truth = det.get("truth") or {}
    px = truth.get("goal_px")
    if px is not None:
        return px > 0
    return landed_on_goal(truth.get("d_goal_m"), ON_GOAL_M)


def at_goal(stop: dict, success_m: float) -> bool:
    t = stop.get("truth") or {}
    d_robot = t.get("d_goal_robot")
    return landed_on_goal(t.get("d_goal_xy"), ON_GOAL_M) or (d_robot is not None and d_robot <= success_m)


def read_jsonl(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    out = []
    lines = path.read_text(encoding="utf-8").splitlines()
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError as exc:
            if n == len(lines):
                continue  # a run cut off mid-line leaves a partial last one
            raise ExplainError(f"{path}:{n}: not a JSON line ({exc.msg})") from exc
    return out


@dataclass
class RunExplained:
    run_dir: Path
    run: dict
    outcomes: list[SubtaskOutcome]
    failures: list[Failure]
    has_funnel: bool

    def counts(self) -> dict[str, Counter]:
        """stage -> modality -> failures (and ``all``)."""
        out = {s: Counter() for s in STAGES}
        for f in self.failures:
            out[f.stage][f.outcome.modality] += 1
            out[f.stage]["all"] += 1
        return out

    def totals(self) -> Counter:
        c = Counter()
        for o in self.outcomes:
            c[o.modality] += 1
            c["all"] += 1
        return c


def _key(rec: dict) -> tuple[str, str, int]:
    return str(rec.get("scene")), str(rec.get("episode")), int(rec.get("subtask", -1))


def explain_run(run_dir: Path) -> RunExplained:
    """Every failed subtask of the run in ``run_dir`` with its log records."""
    csv_path = run_dir / "subtasks.csv"
    if not csv_path.is_file():
        raise ExplainError(f"{run_dir}: no subtasks.csv (not a run directory written by 'run --out')")
    with csv_path.open(newline="") as f:
        outcomes = [outcome_from_row(r) for r in csv.DictReader(f)]
    run_json = run_dir / "run.json"
    run = json.loads(run_json.read_text()) if run_json.is_file() else {}
    funnel_path = run_dir / "funnel.jsonl"
    funnels = {_key(r): r for r in read_jsonl(funnel_path)}
    grouped: dict[str, dict[tuple, list]] = {"detections": {}, "confirms": {}}
    for name, by in grouped.items():
        for rec in read_jsonl(run_dir / f"{name}.jsonl"):
            by.setdefault(_key(rec), []).append(rec)
    failures, position = [], Counter()
    for o in outcomes:
        ep = (o.scene_id, o.episode_id)
        key = (*ep, position[ep])
        position[ep] += 1
        if o.success:
            continue
        failures.append(
            Failure(
                o,
                key[2],
                funnels.get(key),
                grouped["detections"].get(key, []),
                grouped["confirms"].get(key, []),
            )
        )
    return RunExplained(run_dir, run, outcomes, failures, funnel_path.is_file())


def pose_at(agent: dict, step: int) -> tuple[float, float] | None:
    """The agent's true position at ``step`` from its logged path (None before its first entry)."""
    where = None
    for s, x, y in agent.get("path", []):
        if s > step:
            break
        where = (x, y)
    return where
