"""Tune the is-worth gate threshold (and the detector and stop-confirmation thresholds) from logged runs.

    python -m calibration.gate --runs DIR [DIR ...] --out DIR [--goals goals.yaml] [--criterion youden]
    python -m calibration.gate sweep --thresholds 0.4,0.5,0.6,0.7 [--param gate|confirm] [--out DIR] \
        -- <sim_harness run args>

The first form labels every gate decision by whether the frontier it judged led towards the goal
(simulator truth; on the robot, the goal position the run confirmed or the operator's YAML), sweeps
the threshold over [0, 1], marks 0.50 and 0.60, recommends one by the stated criterion and writes
``OUT/gate.yaml`` (a config overlay ``edge config check`` accepts), ``OUT/pr_curve.png``,
``OUT/gate_report.json``; with logged detections also the detector confidence threshold
(``OUT/detector_curve.png``), with logged stop confirmations (``vlm.confirm_stops``) also
``vlm.confirm_threshold`` (``OUT/confirm_curve.png``), and with runs at several thresholds
``OUT/tradeoff.png``. The second form runs the harness once per threshold (the gate's, or with
``--param confirm`` the confirmation's) and tabulates SR, SPL and the failure split, then analyses
the runs it made. Robot logs are ``edge run --record`` MCAP recordings (``mcap_run.py``).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import yaml

from calibration import analysis, plots
from calibration.readers import CalibrationError
from calibration.runs import open_run
from edge.config.loader import ConfigError, load, load_file, profile_names, to_yaml
from edge.decision.stop_evidence import FEATURES

DETECTOR_CRITERION = "f05"
# A Yes at a look-alike ends the subtask; a No at the goal costs a detour, and the subtask only when
# the detour runs out of steps: of the subtasks refused at the goal at least once, 1 in 8 failed on
# bundled seed 0 (stop 19's logs; the bundled set is the tuning set) and 1 in 25 on the calibration
# split. The larger, so that the threshold errs towards stopping.
CONFIRM_CRITERION = "cost:0.125"


# --- analyse -----------------------------------------------------------------------------------


def load_goals(path: str | None) -> dict[str, tuple[float, float]]:
    """Operator goal positions: ``goal_xy: [x, y]`` for a run with one goal, or ``goals:`` mapping a
    goal text (``object: stove``) or a category (``stove``) to ``[x, y]`` in the map frame."""
    if path is None:
        return {}
    p = Path(path)
    if not p.is_file():
        raise CalibrationError(f"{p}: no such goals file")
    try:
        data = yaml.safe_load(p.read_text()) or {}
    except yaml.YAMLError as exc:
        raise CalibrationError(f"{p}: not YAML ({getattr(exc, 'problem', exc)})") from None
    shape = "expected 'goal_xy: [x, y]' or 'goals: {GOAL: [x, y], ...}'"
    if not isinstance(data, dict):
        raise CalibrationError(f"{p}: {shape}")
    items = {"*": data["goal_xy"]} if "goal_xy" in data else data.get("goals")
    if not isinstance(items, dict) or not items:
        raise CalibrationError(f"{p}: {shape}")
    out = {}
    for k, v in items.items():
        if not (isinstance(v, list) and len(v) == 2 and all(isinstance(c, (int, float)) for c in v)):
            raise CalibrationError(f"{p}: goal {k!r}: expected [x, y] in metres, got {v!r}")
        out[str(k)] = (float(v[0]), float(v[1]))
    return out


def _operator_for(run, decisions: list[dict], goals: dict, goals_file: str | None) -> dict:
    if "*" not in goals:
        return goals
    names = sorted({d.get("goal") or "?" for d in decisions if d.get("truth") is None})
    if len(names) > 1:
        raise CalibrationError(
            f"mixed goals: {run.path}: decisions for {len(names)} goals ({', '.join(names[:3])}"
            f"{', ...' if len(names) > 3 else ''}) but {goals_file} gives one goal_xy; "
            "give a position per goal under 'goals:'"
        )
    return {n: goals["*"] for n in names}


def analyse(
    runs: list[str],
    out: Path,
    goals_file: str | None = None,
    criterion: str = "youden",
    extends: str = "go1",
    on_goal_m: float | None = None,
    confirm_criterion: str = CONFIRM_CRITERION,
) -> dict[str, Any]:
    if extends not in profile_names():
        raise CalibrationError(f"--extends must be one of {', '.join(profile_names())}, got {extends!r}")
    _criterion_text(criterion, "--criterion")  # both checked before any log is read
    _criterion_text(confirm_criterion)
    goals = load_goals(goals_file)
    gate_items, det_items, confirm_items, outcomes, per_run = [], [], [], [], []
    for path in runs:
        run = open_run(path)
        decisions = list(run.decisions())
        source = str(run.log_file)
        if not decisions:
            raise CalibrationError(f"{source}: no frontier decisions logged")
        confirmed = run.confirmed_goals()
        operator = _operator_for(run, decisions, goals, goals_file)
        items, counts = analysis.label_gate(decisions, confirmed, operator, source)
        dets, dcounts = analysis.label_detections(run.detections(), confirmed, operator, on_goal_m)
        asks, ccounts = analysis.label_confirms(run.confirmations(), operator, on_goal_m)
        gate_items += items
        det_items += dets
        confirm_items += asks
        o = run.outcome()
        if o is not None:
            outcomes.append(o)
        per_run.append({"run": str(run.path), "reader": type(run).__name__, **counts, **dcounts, **ccounts})
    out.mkdir(parents=True, exist_ok=True)
    rows = analysis.sweep(gate_items)
    tau, why = analysis.recommend(rows, criterion)
    marks = {f"{t:.2f}": t for t in analysis.MARKED_TAUS}
    marks[f"rec {tau:.2f}"] = tau
    plots.pr_figure(out / "pr_curve.png", rows, marks, "is-worth gate")
    report: dict[str, Any] = {
        "runs": per_run,
        "gate": {
            "n": len(gate_items),
            "positives": sum(i.positive for i in gate_items),
            "label": "the frontier the gate judged (marked, nearest the heading) led towards the goal",
            "criterion": why,
            "recommended": tau,
            "at": {k: analysis.at(rows, t) for k, t in marks.items()},
            "curve": rows,
        },
    }
    overlay: dict[str, Any] = {"scoring": {"gate_threshold": tau}}
    report["detector"] = _detector(det_items, out, overlay)
    report["confirm"] = _confirm(confirm_items, out, overlay, confirm_criterion)
    key = _varied(outcomes)
    if key is not None:
        table = analysis.tradeoff(outcomes, key)
        plots.tradeoff_figure(out / "tradeoff.png", table, key)
        report["tradeoff"] = table
    _write_overlay(out / "gate.yaml", extends, overlay, report, runs)
    (out / "gate_report.json").write_text(json.dumps(report, indent=1) + "\n")
    return report


def _detector(items: list, out: Path, overlay: dict) -> dict[str, Any]:
    if not items:
        return {"n": 0, "note": "no projected detections logged: the detector threshold was not tuned"}
    conf = {round(i.score, 6) for i in items}
    pos = sum(i.positive for i in items)
    if len(conf) == 1:
        return {
            "n": len(items),
            "note": f"every detection has confidence {next(iter(conf)):.2f}: nothing to tune "
            "(this perception reports one confidence)",
        }
    if pos in (0, len(items)):
        return {"n": len(items), "note": "detections need both labels (on the goal and not) to tune"}
    rows = analysis.sweep(items)
    t, why = analysis.recommend(rows, DETECTOR_CRITERION)
    plots.pr_figure(out / "detector_curve.png", rows, {f"rec {t:.2f}": t}, "detector confidence")
    overlay["projector"] = {"confidence_threshold": t}
    return {"n": len(items), "positives": pos, "criterion": why, "recommended": t, "at": analysis.at(rows, t)}


def _confirm(items: list, out: Path, overlay: dict, criterion: str) -> dict[str, Any]:
    """The stop confirmation's threshold (``vlm.confirm_threshold``), from the answered questions."""
    if not items:
        return {
            "n": 0,
            "note": "no answered stop confirmations (vlm.confirm_stops off, or a robot log without --goals)",
        }
    pos = sum(i.positive for i in items)
    if pos in (0, len(items)):
        return {"n": len(items), "note": "confirmations need both labels (on the goal and off it) to tune"}
    plain_rows = analysis.sweep(items)
    plain = _recommend_or_none(plain_rows, criterion)
    report: dict[str, Any] = {
        "n": len(items),
        "positives": pos,
        "label": "the candidate asked about was on the goal",
        "criterion": _criterion_text(criterion),
        "plain": None if plain is None else {"recommended": plain, "at": analysis.at(plain_rows, plain)},
    }
    rows, t, weights = plain_rows, plain, None
    lacking = sum(i.evidence is None for i in items)
    fit = None if lacking else analysis.fit_prior(items)
    if lacking:
        report["prior_note"] = (
            f"{lacking} of {len(items)} confirmations carry no detector evidence (logged before it was): "
            "P(Yes) alone, and the overlay sets vlm.confirm_prior to zeros"
        )
    elif fit.problem:
        report["prior_note"] = f"the detector's prior was not fitted: {fit.problem}; P(Yes) alone"
    else:
        weights = fit.weights
        rows = analysis.sweep(analysis.with_prior(items, weights))
        if criterion.startswith("cost:"):
            # The fitted posterior is calibrated, so the Bayes decision needs no search: stop when
            # P(goal) (cost of a wrong No, R) outweighs P(not) (cost of a wrong Yes, 1).
            t = round(1.0 / (1.0 + analysis.cost_ratio(criterion)), 2)
            report["criterion"] += "; on the fitted posterior (calibrated) that is 1 / (1 + R)"
        else:
            t = _recommend_or_none(rows, criterion)
        report["prior"] = {"features": list(FEATURES), "weights": list(weights)}
    if t is None:
        report["note"] = f"no threshold meets the criterion ({report['criterion']}): not tuned"
        return report
    marks = {"0.50": 0.5, f"rec {t:.2f}": t}
    title = "stop confirmation (P(Yes) with the detector's prior)" if weights else "stop confirmation"
    plots.pr_figure(out / "confirm_curve.png", rows, marks, title)
    # Always both: a threshold for P(Yes) alone must not meet a prior inherited from --extends.
    prior = [0.0] * len(FEATURES) if weights is None else [round(w, 4) for w in weights]
    overlay["vlm"] = {"confirm_threshold": t, "confirm_prior": prior}
    report.update(recommended=t, at={k: analysis.at(rows, v) for k, v in marks.items()}, curve=rows)
    return report


def _recommend_or_none(rows: list[dict], criterion: str) -> float | None:
    try:
        return analysis.recommend(rows, criterion)[0]
    except CalibrationError as exc:
        if str(exc).startswith("--criterion"):
            raise  # a bad criterion is the user's to fix
        return None


def _criterion_text(criterion: str, flag: str = "--confirm-criterion") -> str:
    """The criterion in words; a CalibrationError naming ``flag`` when it is not one."""
    name, _, arg = criterion.partition(":")
    try:
        if name == "precision":
            return analysis.CRITERIA["precision"].format(target=float(arg))
        if name == "cost":
            return analysis.CRITERIA["cost"].format(r=analysis.cost_ratio(criterion))
    except (ValueError, CalibrationError):
        what = "a number X" if name == "precision" else "a positive number R"
        raise CalibrationError(f"{flag} {name}:{arg or '?'} needs {what}, got {criterion!r}") from None
    if name not in analysis.CRITERIA:
        raise CalibrationError(f"{flag} must be youden, f1, f05, precision:X or cost:R, got {criterion!r}")
    return analysis.CRITERIA[name]


def _varied(outcomes: list[dict]) -> str | None:
    """The threshold the runs differ in (the gate's first), if they differ in one. A run without a
    confirmation threshold (vlm.confirm_stops off, or logged before it was recorded) takes no part
    in a confirmation trade-off."""
    if len({o.get("gate_threshold") for o in outcomes}) >= 2:
        return "gate_threshold"
    confirm = [o.get("confirm_threshold") for o in outcomes]
    if None not in confirm and len(set(confirm)) >= 2:
        return "confirm_threshold"
    return None


def _write_overlay(path: Path, extends: str, overlay: dict, report: dict, runs: list[str]) -> None:
    g = report["gate"]
    rec = g["at"][f"rec {g['recommended']:.2f}"]
    lines = [
        f"# Written by python -m calibration.gate from {g['n']} gate decisions in {len(runs)} run(s).",
        f"# Gate: {g['criterion']}.",
        f"# At {g['recommended']:.2f}: precision {_p(rec['precision'])}, recall {_p(rec['recall'])}.",
    ]
    if "recommended" in report["detector"]:
        d = report["detector"]
        lines.append(f"# Detector ({d['n']} projected detections): {d['criterion']}.")
    if "recommended" in report["confirm"]:
        c = report["confirm"]
        lines.append(f"# Stop confirmation ({c['n']} answered questions): {c['criterion']}.")
    body = yaml.safe_dump({"extends": extends, **overlay}, sort_keys=False)
    path.write_text("\n".join(lines) + "\n" + body)
    try:
        load_file(path)  # what `edge config check` runs
    except ConfigError as exc:  # pragma: no cover - the values come from [0, 1] sweeps
        raise CalibrationError(f"{path}: the overlay does not validate: {exc}") from None


def _p(v) -> str:
    return "n/a" if v is None else f"{v:.2f}"


def print_report(report: dict, out: Path) -> None:
    g = report["gate"]
    print(f"gate: {g['n']} labelled decisions ({g['positives']} judged a frontier that led towards the goal)")
    print("  tau      precision  recall  false-pos  F1     J")
    for label, r in g["at"].items():
        print(
            f"  {label:<8} {_p(r['precision']):>9}  {_p(r['recall']):>6}  {_p(r['fpr']):>9}  "
            f"{_p(r['f1']):>5}  {_p(r['youden']):>5}"
        )
    print(f"recommended gate threshold {g['recommended']:.2f}: {g['criterion']}")
    d = report["detector"]
    if "recommended" in d:
        r = d["at"]
        print(
            f"detector: {d['n']} projected detections; recommended confidence threshold "
            f"{d['recommended']:.2f} (precision {_p(r['precision'])}, recall {_p(r['recall'])}): "
            f"{d['criterion']}"
        )
    else:
        print(f"detector: {d['note']}")
    c = report["confirm"]
    if "recommended" in c:
        r, pl = c["at"][f"rec {c['recommended']:.2f}"], c["plain"]
        print(
            f"stop confirmation: {c['n']} answered questions ({c['positives']} on the goal); {c['criterion']}"
        )
        if pl is None:
            print("  P(Yes) alone: no threshold meets the criterion")
        else:
            print(
                f"  P(Yes) alone: threshold {pl['recommended']:.2f}, precision {_p(pl['at']['precision'])}, "
                f"recall {_p(pl['at']['recall'])}"
            )
        if "prior" in c:
            w = ", ".join(
                f"{n} {v:+.2f}" for n, v in zip(c["prior"]["features"], c["prior"]["weights"], strict=True)
            )
            print(
                f"  with the detector's prior ({w}): threshold {c['recommended']:.2f}, precision "
                f"{_p(r['precision'])}, recall {_p(r['recall'])}"
            )
    else:
        print(f"stop confirmation: {c['note']}")
    for row in report.get("tradeoff", []):
        key = next(k for k in row if k.endswith("_threshold"))
        print(
            f"  {key.split('_')[0]} {row[key]:.2f}: SR {row['subtask_sr']:.3f}, false stops "
            f"{row['false_stop_rate']:.3f}, budget exhausted {row['budget_exhausted_rate']:.3f} of subtasks"
        )
    extra = ", confirm_curve.png" if "recommended" in c else ""
    extra += ", tradeoff.png" if "tradeoff" in report else ""
    print(f"wrote {out / 'gate.yaml'}, {out / 'pr_curve.png'}, {out / 'gate_report.json'}{extra}")


# --- sweep -------------------------------------------------------------------------------------


def _option(args: list[str], name: str) -> str | None:
    for k, a in enumerate(args):
        if a == name and k + 1 < len(args):
            return args[k + 1]
        if a.startswith(name + "="):
            return a.split("=", 1)[1]
    return None


def _without(args: list[str], name: str) -> list[str]:
    out, skip = [], False
    for a in args:
        if skip:
            skip = False
            continue
        if a == name:
            skip = True
            continue
        if not a.startswith(name + "="):
            out.append(a)
    return out


SWEPT = {  # --param NAME: (config section, key, run directory prefix)
    "gate": ("scoring", "gate_threshold", "tau"),
    "confirm": ("vlm", "confirm_threshold", "confirm"),
}


def sweep(thresholds: list[float], out: Path, harness_args: list[str], param: str = "gate") -> list[dict]:
    section, key, prefix = SWEPT[param]
    if _option(harness_args, "--vlm") is None:
        raise CalibrationError(
            f"sweep: the harness arguments have no --vlm, so the {param} threshold has nothing to act on "
            "(add e.g. -- --vlm sim --limit 5)"
        )
    profile = _option(harness_args, "--profile") or "sim_goat"
    base = _without(_without(harness_args, "--profile"), "--out")
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for t in thresholds:
        run_dir = out / f"{prefix}_{t:.2f}"
        run_dir.mkdir(parents=True, exist_ok=True)
        overlay = run_dir / "profile.yaml"
        if profile in profile_names():
            doc: dict[str, Any] = {"extends": profile, section: {key: t}}
        else:
            doc = yaml.safe_load(to_yaml(load(profile)))
            doc[section][key] = t
        if param == "confirm":
            doc.setdefault("vlm", {})["confirm_stops"] = True  # the threshold acts only when asked
        overlay.write_text(yaml.safe_dump(doc, sort_keys=False))
        cmd = [
            sys.executable,
            "-m",
            "sim_harness",
            "run",
            *base,
            "--profile",
            str(overlay),
            "--out",
            str(run_dir),
        ]
        print(f"sweep: {param} {t:.2f}: {' '.join(cmd[1:])}", file=sys.stderr, flush=True)
        done = subprocess.run(cmd, check=False)
        if done.returncode != 0:
            why = f"exit {done.returncode}"
            raise CalibrationError(f"sweep: the harness run at {param} {t:.2f} failed ({why})")
        m = json.loads((run_dir / "metrics.json").read_text())
        rows.append(
            {
                key: t,
                "subtask_sr": m["subtask_sr"],
                "spl": m["spl"],
                "false_stop_share": m["false_stop_share"],
                "budget_exhausted_share": m["budget_exhausted_share"],
                "n_subtasks": m["n_subtasks"],
                "vlm": m["run"]["vlm"],
                "answered_share": (m.get("vlm_decisions") or {}).get("answered_share"),
                "run": str(run_dir),
            }
        )
    with (out / "sweep.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    (out / "sweep.json").write_text(json.dumps(rows, indent=1) + "\n")
    return rows


def print_sweep(rows: list[dict], out: Path) -> None:
    key = next(k for k in rows[0] if k.endswith("_threshold"))
    name = key.split("_")[0]
    print(f"sweep of the {name} threshold: {rows[0]['vlm']}")
    print(f"  {name:<7} subtask SR  SPL    false-stop share  budget-exhausted share  subtasks")
    for r in rows:
        print(
            f"  {r[key]:<7.2f} {r['subtask_sr']:>10.3f}  {r['spl']:.3f}  "
            f"{r['false_stop_share']:>16.2f}  {r['budget_exhausted_share']:>22.2f}  {r['n_subtasks']:>8}"
        )
    print("  (shares are of the failed subtasks)")
    print(f"wrote {out / 'sweep.csv'}, {out / 'sweep.json'}")


# --- command line ------------------------------------------------------------------------------


def _thresholds(text: str) -> list[float]:
    try:
        ts = [float(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not ts or any(not (0.0 <= t <= 1.0 and math.isfinite(t)) for t in ts):
        raise argparse.ArgumentTypeError(f"thresholds must lie in [0, 1], got {text!r}")
    return sorted(set(ts))


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if argv[:1] == ["sweep"]:
            rest = argv[1:]
            harness = rest[rest.index("--") + 1 :] if "--" in rest else []
            own = rest[: rest.index("--")] if "--" in rest else rest
            p = argparse.ArgumentParser(prog="python -m calibration.gate sweep", description=__doc__)
            p.add_argument("--thresholds", type=_thresholds, required=True)
            p.add_argument(
                "--param",
                choices=sorted(SWEPT),
                default="gate",
                help="gate: scoring.gate_threshold (default); confirm: vlm.confirm_threshold",
            )
            p.add_argument("--out", default="out/gate_sweep")
            a = p.parse_args(own)
            out = Path(a.out)
            rows = sweep(a.thresholds, out, harness, a.param)
            print_sweep(rows, out)
            report = analyse([r["run"] for r in rows], out / "analysis")
            print_report(report, out / "analysis")
            return 0
        p = argparse.ArgumentParser(prog="python -m calibration.gate", description=__doc__)
        p.add_argument("--runs", nargs="+", required=True, help="harness output directories or recordings")
        p.add_argument("--out", required=True)
        p.add_argument("--goals", default=None, help="operator goal positions (YAML) for robot logs")
        p.add_argument(
            "--criterion", default="youden", help="youden (default), f1, f05, precision:X or cost:R"
        )
        p.add_argument("--extends", default="go1", help="the profile the overlay extends")
        p.add_argument(
            "--on-goal-m", type=float, default=None, help="a detection within this lands on the goal"
        )
        p.add_argument(
            "--confirm-criterion",
            default=CONFIRM_CRITERION,
            help=f"for vlm.confirm_threshold: {CONFIRM_CRITERION} (default: a wrong No costs R = 0.125 of a"
            " wrong Yes), precision:X, youden, f1, f05",
        )
        a = p.parse_args(argv)
        out = Path(a.out)
        report = analyse(a.runs, out, a.goals, a.criterion, a.extends, a.on_goal_m, a.confirm_criterion)
        print_report(report, out)
        return 0
    except CalibrationError as exc:
        print(f"calibration.gate: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
