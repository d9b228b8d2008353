"""Label logged decisions and detections, sweep thresholds, and pick one by a stated criterion."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from calibration.labels import ON_GOAL_M, ON_GOAL_POINT_M, asked_on_goal, landed_on_goal, leads_towards
from calibration.readers import CalibrationError
from edge.decision.stop_evidence import FEATURES, logit, posterior

MARKED_TAUS = (0.50, 0.60)  # the paper's simulation and robot operating points
GRID = np.round(np.linspace(0.0, 1.0, 101), 2)


@dataclass(frozen=True)
class Labelled:
    score: float  # gate Perception_PR, detection confidence, or a confirmation's P(Yes)
    positive: bool  # the judged frontier led towards the goal / the detection landed on the goal
    where: str
    evidence: tuple[float, ...] | None = None  # a confirmation: the detector's features (stop_evidence)


# --- labels ------------------------------------------------------------------------------------


def goal_position(rec: dict, confirmed: Mapping[str, tuple[float, float]], operator: Mapping[str, Any]):
    """Where the goal of this record's pursuit is, when the log has no simulator truth: the
    operator's YAML first (by the goal text, or by its category), else what the run confirmed."""
    goal = rec.get("goal") or ""
    for key in (goal, rec.get("category"), goal.split(": ", 1)[-1]):
        if key in operator:
            return operator[key]
    return confirmed.get(rec["goal_key"])


def label_gate(records: Iterable[dict], confirmed, operator, source: str) -> tuple[list[Labelled], dict]:
    """Every decision with a gate answer and a judged frontier, labelled; counts of what was skipped."""
    out: list[Labelled] = []
    counts = {"decisions": 0, "no_gate": 0, "no_judged": 0}
    for rec in records:
        counts["decisions"] += 1
        if rec.get("gate") is None:
            counts["no_gate"] += 1
            continue
        j = rec.get("judged")
        if j is None:
            counts["no_judged"] += 1
            continue
        truth = rec.get("truth")
        if truth is not None:
            d_f = truth["d_goal"][j]
            d_r = truth["d_goal_robot"]
            positive = leads_towards(math.inf if d_f is None else d_f, math.inf if d_r is None else d_r)
        else:
            g = goal_position(rec, confirmed, operator)
            if g is None:
                raise CalibrationError(
                    f"{rec['where']}: missing ground truth for goal {rec.get('goal')!r}: the log has no "
                    "simulator truth, the run never confirmed this goal (no accepted STOP), and --goals "
                    "gives no position for it"
                )
            fx, fy = rec["frontiers"][j]["xy"]
            rx, ry = rec["pose"][:2]
            positive = leads_towards(math.hypot(fx - g[0], fy - g[1]), math.hypot(rx - g[0], ry - g[1]))
        out.append(Labelled(float(rec["gate"]), positive, rec["where"]))
    if counts["decisions"] and not out:
        why = (
            "the run had no VLM judge, or its gate never answered in time: run with --vlm"
            if counts["no_gate"] == counts["decisions"]
            else "no decision had a marked frontier for the gate to judge"
        )
        raise CalibrationError(
            f"{source}: none of its {counts['decisions']} decisions carries a gate answer ({why})"
        )
    return out, counts


def label_detections(
    records: Iterable[dict], confirmed, operator, on_goal_m: float | None
) -> tuple[list[Labelled], dict]:
    """Detections that projected onto the map, labelled by whether they landed on the goal."""
    out: list[Labelled] = []
    counts = {"detections": 0, "not_projected": 0, "no_truth": 0}
    for rec in records:
        counts["detections"] += 1
        if rec.get("xy") is None:
            counts["not_projected"] += 1
            continue
        truth = rec.get("truth")
        if truth is not None:
            positive = landed_on_goal(truth["d_goal_m"], ON_GOAL_M if on_goal_m is None else on_goal_m)
        else:
            g = goal_position(rec, confirmed, operator)
            if g is None:
                counts["no_truth"] += 1
                continue
            d = math.hypot(rec["xy"][0] - g[0], rec["xy"][1] - g[1])
            positive = landed_on_goal(d, ON_GOAL_POINT_M if on_goal_m is None else on_goal_m)
        # the projector's threshold is on the evidence (older logs: the confidence, the same for objects)
        out.append(Labelled(float(rec.get("evidence", rec["confidence"])), positive, rec["where"]))
    return out, counts


def label_confirms(records: Iterable[dict], operator, on_goal_m: float | None) -> tuple[list[Labelled], dict]:
    """Answered stop confirmations, labelled by whether the candidate asked about was on the goal.
    A robot log is labelled from the operator's positions only: its own accepted STOPs were decided
    by these very answers, so labelling by them would call every Yes right."""
    out: list[Labelled] = []
    counts = {"confirmations": 0, "unanswered": 0, "no_truth": 0}
    for rec in records:
        counts["confirmations"] += 1
        p = rec.get("p_yes")
        if p is None:  # skipped with few steps left, or no answer in time
            counts["unanswered"] += 1
            continue
        truth = rec.get("truth")
        if truth is not None:
            positive = asked_on_goal(truth, ON_GOAL_M if on_goal_m is None else on_goal_m)
        else:
            g = goal_position(rec, {}, operator)
            if g is None:
                counts["no_truth"] += 1
                continue
            d = math.hypot(rec["xy"][0] - g[0], rec["xy"][1] - g[1])
            positive = landed_on_goal(d, ON_GOAL_POINT_M if on_goal_m is None else on_goal_m)
        ev = rec.get("evidence")
        out.append(Labelled(float(p), positive, rec["where"], None if ev is None else tuple(map(float, ev))))
    return out, counts


@dataclass(frozen=True)
class PriorFit:
    weights: tuple[float, ...]
    problem: str | None = None  # why the weights are not to be used (None: converged, bounded)


MAX_WEIGHT = 100.0  # the schema's bound on vlm.confirm_prior
SEPARATED_Z = 9.0  # |logit| beyond this is P < 1e-4 or > 1 - 1e-4: a label the features decide alone


def fit_prior(items: list[Labelled], ridge: float = 1e-3) -> PriorFit:
    """The weights w of ``edge.decision.stop_evidence``: a logistic regression of "on the goal" on
    the detector's features with the judge's logit as a fixed offset (Newton's method). The L2
    penalty is tiny on purpose: it only pins a feature that never varies (the match of object-only
    logs) at 0; a larger one would shrink the match weight most, whose feature spans a tenth of the
    others' range and so needs the largest weight."""
    X = np.array([i.evidence for i in items], dtype=np.float64)
    y = np.array([i.positive for i in items], dtype=np.float64)
    offset = np.array([logit(i.score) for i in items])
    w = np.zeros(X.shape[1])
    converged = False
    for _ in range(100):
        p = 1.0 / (1.0 + np.exp(-np.clip(offset + X @ w, -50, 50)))
        grad = X.T @ (p - y) + ridge * w
        hess = (X * (p * (1 - p))[:, None]).T @ X + ridge * np.eye(X.shape[1])
        step = np.linalg.solve(hess, grad)
        w -= step
        if not np.all(np.isfinite(w)):
            break
        if np.abs(step).max() < 1e-10:
            converged = True
            break
    weights = tuple(float(v) for v in w)
    big = [f"{name} {v:+.1f}" for name, v in zip(FEATURES, weights, strict=True) if not abs(v) <= MAX_WEIGHT]
    if np.all(np.isfinite(w)) and np.mean(np.abs(X @ w) > SEPARATED_Z) > 0.5:
        named = [f"{name} {v:+.1f}" for name, v in zip(FEATURES, weights, strict=True) if abs(v) > 1e-6]
        return PriorFit(
            weights,
            f"the features ({', '.join(named)}) all but separate the labels in these "
            "logs, so the weights have no finite estimate; log more confirmations",
        )
    if big:
        return PriorFit(
            weights,
            f"weights beyond +-{MAX_WEIGHT:g} ({', '.join(big)}): that feature all "
            "but separates the labels in these logs; log more confirmations",
        )
    if not converged:
        return PriorFit(weights, "the fit did not converge in 100 Newton steps")
    return PriorFit(weights)


def with_prior(items: list[Labelled], weights: tuple[float, ...]) -> list[Labelled]:
    """The same confirmations scored by the posterior the agent would compare with the threshold."""
    return [Labelled(posterior(i.score, i.evidence, weights), i.positive, i.where, i.evidence) for i in items]


# --- sweeps ------------------------------------------------------------------------------------


def sweep(items: list[Labelled], grid: np.ndarray = GRID) -> list[dict[str, Any]]:
    """Precision, recall, false-positive rate, F1, F0.5 and Youden's J of "score >= t" per t."""
    s = np.array([i.score for i in items])
    y = np.array([i.positive for i in items], dtype=bool)
    pos, neg = int(y.sum()), int((~y).sum())
    rows = []
    for t in grid:
        on = s >= t - 1e-12
        tp, fp = int((on & y).sum()), int((on & ~y).sum())
        precision = tp / (tp + fp) if tp + fp else None
        recall = tp / pos if pos else None
        fpr = fp / neg if neg else None
        rows.append(
            {
                "threshold": float(t),
                "open": int(on.sum()),
                "tp": tp,
                "fp": fp,
                "fn": pos - tp,
                "precision": precision,
                "recall": recall,
                "fpr": fpr,
                "f1": _f(precision, recall, 1.0),
                "f05": _f(precision, recall, 0.5),
                "youden": None if recall is None or fpr is None else recall - fpr,
            }
        )
    return rows


def _f(p, r, beta: float):
    if p is None or r is None or p + r == 0:
        return None
    b2 = beta * beta
    return (1 + b2) * p * r / (b2 * p + r)


CRITERIA = {
    "youden": "the threshold maximising Youden's J = recall - false-positive rate (balanced accuracy; "
    "independent of how often the judged frontier was good)",
    "f1": "the threshold maximising F1 of the open gate",
    "f05": "the threshold maximising F0.5 (precision weighted twice as much as recall)",
    "precision": "the lowest threshold whose precision reaches {target:.2f} "
    "(the most recall at that precision)",
    "cost": "the threshold minimising false Yes + {r:g} x false No (a Yes off the goal costs the subtask, "
    "a No at the goal {r:g} of one)",
}


def cost_ratio(criterion: str) -> float:
    try:
        r = float(criterion.partition(":")[2])
    except ValueError:
        r = math.nan
    if not (math.isfinite(r) and r > 0):
        raise CalibrationError(f"--criterion cost:R needs a positive number R, got {criterion!r}")
    return r


def recommend(rows: list[dict], criterion: str) -> tuple[float, str]:
    """(threshold, the criterion in words). Ties over a plateau: its middle threshold."""
    name, _, arg = criterion.partition(":")
    if name == "precision":
        try:
            target = float(arg)
        except ValueError:
            raise CalibrationError(f"--criterion precision:X needs a number X, got {criterion!r}") from None
        ok = [r for r in rows if r["precision"] is not None and r["precision"] >= target and r["open"]]
        if not ok:
            raise CalibrationError(f"no threshold reaches precision {target:.2f} on these decisions")
        return ok[0]["threshold"], CRITERIA["precision"].format(target=target)
    if name == "cost":
        ratio = cost_ratio(criterion)
        vals = [-(r["fp"] + ratio * r["fn"]) for r in rows]
        why = CRITERIA["cost"].format(r=ratio)
    elif name in ("youden", "f1", "f05"):
        vals = [r[name] for r in rows]
        why = CRITERIA[name]
    else:
        raise CalibrationError(
            f"--criterion must be youden, f1, f05, precision:X or cost:R, got {criterion!r}"
        )
    finite = [v for v in vals if v is not None]
    if not finite:
        raise CalibrationError(f"cannot compute {name}: the decisions need both labels (towards and not)")
    best = max(finite)
    plateau = [r["threshold"] for r, v in zip(rows, vals, strict=True) if v is not None and v >= best - 1e-9]
    # The plateau may be split by an inner point; take the longest run of adjacent thresholds.
    runs, cur = [], [plateau[0]]
    for t in plateau[1:]:
        if t - cur[-1] <= 0.0100001:
            cur.append(t)
        else:
            runs.append(cur)
            cur = [t]
    runs.append(cur)
    longest = max(runs, key=len)
    return float(longest[len(longest) // 2]), why


def at(rows: list[dict], t: float) -> dict:
    return min(rows, key=lambda r: abs(r["threshold"] - t))


def tradeoff(outcomes: list[dict], key: str = "gate_threshold") -> list[dict]:
    """Runs grouped by the threshold ``key`` they ran at (``gate_threshold`` or
    ``confirm_threshold``; runs at one threshold are pooled by subtask count). Raises when the
    groups did not run the same subtasks: a trade-off compares like with like."""
    what = key.split("_")[0]
    groups: dict[float, list[dict]] = {}
    for o in outcomes:
        if o.get(key) is None:
            raise CalibrationError(f"{o['where']}: run.{key} missing (rerun with this sim_harness)")
        groups.setdefault(round(float(o[key]), 4), []).append(o)
    sets = {t: sorted(k for o in g for k in o["subtasks"]) for t, g in groups.items()}
    ref_t = min(sets)
    for t, keys in sets.items():
        if keys != sets[ref_t]:
            a = groups[ref_t][0]["where"]
            b = groups[t][0]["where"]
            raise CalibrationError(
                f"mixed goals: {b} ({what} {t:.2f}) and {a} ({what} {ref_t:.2f}) ran different subtasks; "
                "compare runs of the same episodes"
            )
    table = []
    for t in sorted(groups):
        g = groups[t]
        n = sum(o["n_subtasks"] or 0 for o in g)

        def pooled(name, g=g, n=n):
            return sum((o[name] or 0.0) * (o["n_subtasks"] or 0) for o in g) / n if n else math.nan

        table.append(
            {
                key: t,
                "runs": len(g),
                "n_subtasks": n,
                "subtask_sr": pooled("subtask_sr"),
                "spl": pooled("spl"),
                "false_stop_rate": pooled("false_stop_rate"),
                "budget_exhausted_rate": pooled("budget_exhausted_rate"),
            }
        )
    return table
