"""GOAT-Bench metrics, one small class per measure, plus the aggregate report.

Definitions (GOAT-Bench ``goat_bench/measurements/nav.py`` at 74c41d1, habitat-lab ``nav.py``):

- d_k: geodesic distance to the goal's view points (``distance_to: VIEW_POINTS``; for object
  goals the view points of every valid instance) from where subtask k started, i.e. where
  the previous one ended. DTG_k: the same distance where subtask k ended. Both rules measure
  distance this way; they differ only in success.
- Success S_k: a STOP was called and (``paper``) the stopping agent is within 1 m (Euclidean)
  of a valid instance's footprint with that instance in plain sight from its camera (an
  unoccluded segment to a point of its box: no success through a wall), or (``goat_code``)
  DTG_k < 0.25 m. Both are recorded for every subtask; the run's ``--rule`` picks the headline.
- SPL_k = S_k d_k / max(d_k, p_k), p_k the Euclidean length of the steps driven in subtask k.
- SoftSPL_k = max(0, 1 - DTG_k / d_k) d_k / max(d_k, p_k) for a subtask that ended with a STOP,
  0 otherwise (GOAT-Bench adds SoftSPL only when ``subtask_stop`` is called).
- d_k = 0 (started on a view point): the formulas divide by zero; SPL_k = SoftSPL_k = S_k when
  p_k = 0 and 0 when the agent drove (d / max(d, p) = 0 / p), so a failure scores 0.
- Teams: the measured agent is the one the rule designates: the agent that called STOP, or agent
  0 when the budget ran out (habitat measures ``get_agent_state()``, agent 0). d_k, p_k and DTG_k
  are that agent's own; ``team_path_m`` (every agent's path summed) is reported beside them.

One denominator, as GOAT-Bench's: every rate divides by all subtasks. A subtask whose start or
goal is unreachable (an infinite geodesic) is a failure with outcome ``unreachable`` (counted
again in ``n_unreachable``), one that could not be measured at all (an error before the world
loaded) a failure with outcome ``error`` (and in ``n_unmeasured``); SPL and SoftSPL count 0 for
both. Distances (DTG) are averaged over the subtasks where they are finite.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import asdict, dataclass, fields

import numpy as np

OUTCOMES = ("success", "false_stop", "budget_exhausted", "unreachable", "error")
FALSE_STOP_KINDS = ("wrong_instance", "through_wall", "near_miss", "other_object", "no_object")


@dataclass(frozen=True)
class SubtaskOutcome:
    """What the runner observed for one subtask; the measures are computed from this alone."""

    episode_id: str
    scene_id: str
    index: int
    modality: str
    category: str
    stopped: bool  # a STOP was accepted
    success: bool  # by the selected success rule
    start_distance_m: float  # d_k, geodesic to the view points (designated agent)
    path_length_m: float  # p_k (designated agent)
    end_distance_m: float  # DTG_k (designated agent)
    steps: int
    agent: int  # the designated agent: the one that stopped, else agent 0
    team_path_m: float = 0.0  # every agent's path in this subtask, summed
    peer_at_goal: bool = False  # a failed STOP while another agent met the success rule
    false_stop_kind: str = ""  # one of FALSE_STOP_KINDS (false stops only)
    error: str = ""  # one line: the exception that ended the episode
    success_paper: bool = False  # the paper rule with line of sight, whichever rule the run uses
    success_goat_code: bool = False  # GOAT-Bench's code: DTG < 0.25 m

    @property
    def measured(self) -> bool:
        return math.isfinite(self.start_distance_m) and math.isfinite(self.end_distance_m)

    @property
    def unreachable(self) -> bool:
        return math.isinf(self.start_distance_m) or math.isinf(self.end_distance_m)


class Success:
    name = "success"

    @staticmethod
    def value(o: SubtaskOutcome) -> float:
        return 1.0 if o.success and not o.unreachable else 0.0


class RuleSuccess:
    """Success by a named rule (``paper`` or ``goat_code``), whichever the run's headline is."""

    def __init__(self, rule: str):
        self.rule, self.name = rule, f"success_{rule}"

    def value(self, o: SubtaskOutcome) -> float:
        return 1.0 if getattr(o, self.name) and not o.unreachable else 0.0


def _efficiency(d: float, p: float) -> float:
    """d / max(d, p), with 0 / 0 (no distance, no path) read as 1."""
    if d <= 0:
        return 1.0 if p <= 0 else 0.0
    return d / max(d, p)


class SPL:
    name = "spl"

    @staticmethod
    def value(o: SubtaskOutcome, success=Success) -> float:
        if not o.measured:
            return math.nan
        return success.value(o) * _efficiency(o.start_distance_m, o.path_length_m)


class SoftSPL:
    name = "soft_spl"

    @staticmethod
    def value(o: SubtaskOutcome) -> float:
        if not o.measured:
            return math.nan
        if not o.stopped or o.error:
            return 0.0
        d = o.start_distance_m
        if d <= 0:
            return SPL.value(o)
        return max(0.0, 1.0 - o.end_distance_m / d) * _efficiency(d, o.path_length_m)


class DistanceToGoal:
    name = "dtg"

    @staticmethod
    def value(o: SubtaskOutcome) -> float:
        return o.end_distance_m


MEASURES = (Success, SPL, SoftSPL, DistanceToGoal)


def outcome_kind(o: SubtaskOutcome) -> str:
    if o.error:
        return "error"
    if o.unreachable:
        return "unreachable"
    if o.success:
        return "success"
    return "false_stop" if o.stopped else "budget_exhausted"


def subtask_row(o: SubtaskOutcome) -> dict:
    row = asdict(o)
    row.update({m.name: m.value(o) for m in MEASURES if m.name not in row})
    row["outcome"] = outcome_kind(o)
    return row


def json_safe(obj):
    """NaN and infinities as null: metrics.json stays strict JSON."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj


CSV_FIELDS = list(
    dict.fromkeys([f.name for f in fields(SubtaskOutcome)] + [m.name for m in MEASURES] + ["outcome"])
)


def outcome_from_row(row: dict) -> SubtaskOutcome:
    """Read back a ``subtasks.csv`` row (``--resume``); floats round-trip exactly through repr."""
    kw = {}
    for f in fields(SubtaskOutcome):
        raw = row.get(f.name, "")
        if f.type == "bool":
            kw[f.name] = raw == "True"
        elif f.type == "int":
            kw[f.name] = int(raw)
        elif f.type == "float":
            kw[f.name] = float(raw) if raw != "" else math.nan
        else:
            kw[f.name] = raw
    return SubtaskOutcome(**kw)


def _mean(xs) -> float:
    xs = list(xs)
    return float(np.mean(xs)) if xs else math.nan


def _zero_nan(v: float) -> float:
    return 0.0 if math.isnan(v) else v


def aggregate(outcomes: list[SubtaskOutcome]) -> dict:
    n = len(outcomes)
    if n == 0:
        return {"n_subtasks": 0, "n_episodes": 0, "n_measured": 0}
    episodes: dict[tuple[str, str], list[SubtaskOutcome]] = {}
    for o in outcomes:
        episodes.setdefault((o.scene_id, o.episode_id), []).append(o)
    measured = [o for o in outcomes if o.measured]
    kinds = Counter(outcome_kind(o) for o in outcomes)
    failures = n - kinds["success"]
    false_stops = [o for o in outcomes if outcome_kind(o) == "false_stop"]
    stopped = [o for o in measured if o.stopped and not o.error]
    exhausted = [o for o in measured if outcome_kind(o) == "budget_exhausted"]
    steps = np.array([o.steps for o in outcomes])
    per_modality = {}
    for m in ("object", "image", "description"):
        sub = [o for o in outcomes if o.modality == m]
        per_modality[m] = None if not sub else _mean(Success.value(o) for o in sub)
    finite = [o.end_distance_m for o in outcomes if math.isfinite(o.end_distance_m)]

    def share(k: int) -> float:
        return k / failures if failures else 0.0

    by_rule = {}
    for rule in ("paper", "goat_code"):
        ok = RuleSuccess(rule)
        by_rule[f"subtask_sr_{rule}"] = _mean(ok.value(o) for o in outcomes)
        by_rule[f"spl_{rule}"] = _mean(_zero_nan(SPL.value(o, ok)) for o in outcomes)
    return {
        "subtask_sr": _mean(Success.value(o) for o in outcomes),
        "spl": _mean(_zero_nan(SPL.value(o)) for o in outcomes),
        "soft_spl": _mean(_zero_nan(SoftSPL.value(o)) for o in outcomes),
        **by_rule,
        "dtg": _mean(finite),
        "dtg_at_stop": _mean(o.end_distance_m for o in stopped),
        "dtg_at_end": _mean(o.end_distance_m for o in exhausted),
        "episode_sr": _mean(float(all(Success.value(o) for o in eps)) for eps in episodes.values()),
        "per_modality": per_modality,
        "false_stop_share": share(kinds["false_stop"]),
        "budget_exhausted_share": share(kinds["budget_exhausted"]),
        "unreachable_share": share(kinds["unreachable"]),
        "error_share": share(kinds["error"]),
        "false_stops": {
            **{k: sum(o.false_stop_kind == k for o in false_stops) for k in FALSE_STOP_KINDS},
            "with_peer_at_goal": sum(o.peer_at_goal for o in false_stops),
        },
        "n_subtasks": n,
        "n_measured": len(measured),
        "n_unreachable": sum(
            1 for o in outcomes if math.isinf(o.start_distance_m) or math.isinf(o.end_distance_m)
        ),
        "n_unmeasured": sum(
            1 for o in outcomes if math.isnan(o.start_distance_m) or math.isnan(o.end_distance_m)
        ),
        "n_stopped": len(stopped),
        "n_budget_exhausted": len(exhausted),
        "n_episodes": len(episodes),
        "n_errored_episodes": sum(1 for eps in episodes.values() if any(o.error for o in eps)),
        "steps": {
            "mean": float(steps.mean()),
            "p10": float(np.percentile(steps, 10)),
            "p50": float(np.percentile(steps, 50)),
            "p90": float(np.percentile(steps, 90)),
            "histogram_100": np.histogram(steps, bins=[0, 100, 200, 300, 400, 500, 10**9])[0].tolist(),
        },
    }
