"""GOAT-Bench metrics, one small class per measure, plus the aggregate report.

Per subtask k: Success S_k; SPL_k = S_k d_k / max(d_k, p_k) with d_k the geodesic distance from
where the subtask started to the goal region and p_k the path actually driven (sum of step
lengths); SoftSPL_k = max(0, 1 - dtg_k / d_k) d_k / max(d_k, p_k); DTG_k the geodesic distance to
the goal region when the subtask ended. Episode SR: every subtask succeeded.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import asdict, dataclass

import numpy as np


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
    start_distance_m: float  # d_k
    path_length_m: float  # p_k
    end_distance_m: float  # DTG
    steps: int
    agent: int  # the agent that stopped (or the closest one at budget end)


class Success:
    name = "success"

    @staticmethod
    def value(o: SubtaskOutcome) -> float:
        return 1.0 if o.success else 0.0


class SPL:
    name = "spl"

    @staticmethod
    def value(o: SubtaskOutcome) -> float:
        if not o.success:
            return 0.0
        d = o.start_distance_m
        if d <= 0:
            return 1.0
        return d / max(d, o.path_length_m)


class SoftSPL:
    name = "soft_spl"

    @staticmethod
    def value(o: SubtaskOutcome) -> float:
        d = o.start_distance_m
        if d <= 0:
            return 1.0
        progress = max(0.0, 1.0 - o.end_distance_m / d)
        return progress * d / max(d, o.path_length_m)


class DistanceToGoal:
    name = "dtg"

    @staticmethod
    def value(o: SubtaskOutcome) -> float:
        return o.end_distance_m


MEASURES = (Success, SPL, SoftSPL, DistanceToGoal)


def outcome_kind(o: SubtaskOutcome) -> str:
    if o.success:
        return "success"
    return "false_stop" if o.stopped else "budget_exhausted"


def subtask_row(o: SubtaskOutcome) -> dict:
    row = asdict(o)
    row.update({m.name: m.value(o) for m in MEASURES})
    row["outcome"] = outcome_kind(o)
    return row


def _mean(xs) -> float:
    xs = [x for x in xs if np.isfinite(x)]
    return float(np.mean(xs)) if xs else float("nan")


def aggregate(outcomes: list[SubtaskOutcome]) -> dict:
    n = len(outcomes)
    if n == 0:
        return {"n_subtasks": 0, "n_episodes": 0}
    episodes: dict[tuple[str, str], list[SubtaskOutcome]] = {}
    for o in outcomes:
        episodes.setdefault((o.scene_id, o.episode_id), []).append(o)
    kinds = Counter(outcome_kind(o) for o in outcomes)
    failures = n - kinds["success"]
    steps = np.array([o.steps for o in outcomes])
    per_modality = {}
    for m in ("object", "image", "description"):
        sub = [o for o in outcomes if o.modality == m]
        per_modality[m] = None if not sub else _mean([Success.value(o) for o in sub])
    return {
        "subtask_sr": _mean([Success.value(o) for o in outcomes]),
        "spl": _mean([SPL.value(o) for o in outcomes]),
        "soft_spl": _mean([SoftSPL.value(o) for o in outcomes]),
        "dtg": _mean([DistanceToGoal.value(o) for o in outcomes]),
        "episode_sr": _mean([1.0 if all(o.success for o in eps) else 0.0 for eps in episodes.values()]),
        "per_modality": per_modality,
        "false_stop_share": kinds["false_stop"] / failures if failures else 0.0,
        "budget_exhausted_share": kinds["budget_exhausted"] / failures if failures else 0.0,
        "n_subtasks": n,
        "n_episodes": len(episodes),
        "steps": {
            "mean": float(steps.mean()),
            "p10": float(np.percentile(steps, 10)),
            "p50": float(np.percentile(steps, 50)),
            "p90": float(np.percentile(steps, 90)),
            "histogram_100": np.histogram(steps, bins=[0, 100, 200, 300, 400, 500, 10**9])[0].tolist(),
        },
    }
