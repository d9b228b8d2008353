"""The words of ``explain``: one funnel per failed subtask, and the stages counted per modality."""

from __future__ import annotations

from collections import Counter

from sim_harness.explain import MODALITIES, STAGES, Failure, RunExplained, pose_at

STAGE_TEXT = {
    "never_in_view": "goal never in view",
    "in_view_not_detected": "in view, never detected",
    "detected_not_accepted": "detected, never accepted",
    "accepted_not_proposed": "accepted, no STOP proposed at it",
    "proposed_refused": "STOP proposed at it, refused",
    "false_stop": "false stop",
    "error": "episode error",
}


def _m(x: float | None) -> str:
    return "?" if x is None else f"{x:.2f} m"


def _num(x: float | None) -> str:
    return "-" if x is None else f"{x:.3f}"


def title(f: Failure) -> str:
    o = f.outcome
    scene = o.scene_id.split("/")[-1].split(".")[0]
    return f"{scene} episode {o.episode_id} subtask {f.position} ({o.modality}: {o.category})"


def _detection(d: dict) -> str:
    t = d.get("truth") or {}
    match = "" if d.get("match_score") is None else f", match {d['match_score']:.3f}"
    landed = "" if d.get("xy") is None else f", landed {_m(t.get('d_goal_m'))} from it"
    return (
        f"step {d.get('step')} (agent {d.get('agent')}) at {_m(t.get('d_goal_robot'))}: confidence "
        f"{d.get('confidence', 0):.3f}{match}, projector {d.get('reason')}{landed}"
    )


def _in_view(f: Failure) -> str:
    seen = f.in_view()
    if not seen:
        return "never (no goal pixel with valid depth in any frame)"
    agent, first = seen[0]
    steps = sum(r[1] - r[0] + 1 for _, r in seen)
    closest = min((r[3] for _, r in seen if r[3] is not None), default=None)
    which = f" ({f.outcome.category}#{first[5]})" if len(first) > 5 and first[5] is not None else ""
    ranges = f"{len(seen)} range{'s' * (len(seen) != 1)}"
    return (
        f"step {first[0]} (agent {agent}) at {_m(first[2])}{which}; {steps} steps in {ranges}, "
        f"closest {_m(closest)}, up to {max(r[4] for _, r in seen)} goal px"
    )


def _stop(f: Failure, agent: int, s: dict) -> str:
    t = s.get("truth") or {}
    gate = "DistGate allowed" if s.get("allowed") else f"DistGate refused ({s.get('reason')})"
    near = ", ".join(f"{cat}#{oid}" for oid, cat in t.get("near", [])) or "nothing"
    text = (
        f"step {s['step']} (agent {agent}): {gate}, candidate {_m(s.get('proj_dist'))} away, "
        f"{_m(t.get('d_goal_xy'))} from the goal (robot {_m(t.get('d_goal_robot'))}); by it: {near}"
    )
    if s.get("verify"):
        text += f"; verify: {s['verify']}"
    c = f.confirm_of(agent, s["step"])
    return text if c is None else f"{text}; judge: {c.get('outcome')}"


def _confirm(c: dict) -> str:
    t = c.get("truth") or {}
    post = "" if c.get("posterior") is None else f", posterior {_num(c['posterior'])}"
    return (
        f"step {c.get('step')} (agent {c.get('agent')}): P(Yes) {_num(c.get('p_yes'))}{post}, "
        f"threshold {_num(c.get('threshold'))} -> {c.get('outcome')}; candidate {_m(t.get('d_goal_m'))} "
        "from the goal"
    )


def _holds(f: Failure) -> list[str]:
    hold = ((f.funnel or {}).get("thresholds") or {}).get("confirm_hold_steps")
    out = []
    for c in f.confirms:
        if c.get("outcome") == "refused" and hold is not None:
            out.append(f"refused spot held off from step {c['step']} until step {c['step'] + 1 + hold}")
    for i, a in enumerate(f.agents):
        for a0, a1, *_ in a.get("goal_held", []):
            out.append(f"agent {i} held off its goal (stuck or shuttling) at steps {a0}-{a1}")
        for a0, a1, *_ in a.get("unreachable", []):
            out.append(f"agent {i} found its goal candidates unreachable at steps {a0}-{a1}")
        for r in a.get("refuted", []):
            why = "a look-alike" if r.get("reason") == "look_alike" else "its hit share"
            out.append(
                f"agent {i} refuted the candidate at {r.get('xy')} at step {r.get('step')} by {why} "
                f"({r.get('hits')} hits, {r.get('misses')} misses, {r.get('rivals', 0)} rivals)"
            )
    return out


def funnel_lines(f: Failure) -> list[str]:
    """The funnel of one failure, as lines of text (the first is its title)."""
    o = f.outcome
    stage = STAGE_TEXT[f.stage]
    if f.stage in ("false_stop", "error"):
        stage += f" (the goal: {STAGE_TEXT[f.goal_stage]})"
    lines = [f"{title(f)}: {stage}; {f.ending} after {o.steps} steps"]
    if f.funnel is None:
        lines.append("  (no funnel.jsonl record: a run older than the log, or the episode errored)")
    lines.append(f"  in view:   {_in_view(f)}")
    goal = f.goal_detections()
    others = len(f.detections) - len(goal)
    if goal:
        verdicts = Counter(d.get("reason") for d in goal)
        summary = ", ".join(f"{k} {v}" for k, v in verdicts.most_common())
        lines.append(f"  detected:  {_detection(goal[0])}  [{len(goal)} of the goal: {summary}]")
    else:
        lines.append(f"  detected:  never ({others} detections of other things)")
    acc = f.accepted()
    lines.append(f"  accepted:  {_detection(acc[0]) if acc else 'never'}")
    if others and goal:
        lines.append(f"  also:      {others} detections of other things")
    stops = f.stops()
    goal_stops = f.goal_stops()
    if goal_stops:
        lines.append(f"  proposed:  {_stop(f, *goal_stops[0])}")
    else:
        lines.append(f"  proposed:  never at the goal ({len(stops)} STOP proposals elsewhere)")
    for i, s in stops:
        if (i, s) not in goal_stops[:1]:
            lines.append(f"  stop:      {_stop(f, i, s)}")
    for c in f.confirms:
        lines.append(f"  confirm:   {_confirm(c)}")
    for h in _holds(f):
        lines.append(f"  hold:      {h}")
    lines.append(f"  ended:     {_ending(f)}")
    return lines


def _ending(f: Failure) -> str:
    o = f.outcome
    text = f"{f.ending}, {_m(o.end_distance_m)} (geodesic) from the goal"
    end = (f.funnel or {}).get("end") or {}
    if o.stopped and end.get("near"):
        text += "; stopped by " + ", ".join(f"{cat}#{oid}" for oid, cat in end["near"])
    statuses = sorted({a.get("last_status") for a in f.agents if a.get("last_status")})
    if statuses:
        text += f" [{', '.join(statuses)}]"
    return text


def counts_table(rx: RunExplained) -> list[str]:
    """Failures per stage and modality, as a markdown table."""
    counts, totals = rx.counts(), rx.totals()
    cols = [m for m in MODALITIES if totals[m]] + ["all"]
    lines = [
        "| stage | " + " | ".join(cols) + " |",
        "|---|" + "---:|" * len(cols),
    ]
    for s in STAGES:
        if s == "error" and not counts[s]["all"]:
            continue
        lines.append(f"| {STAGE_TEXT[s]} | " + " | ".join(str(counts[s][c]) for c in cols) + " |")
    failed = Counter()
    for f in rx.failures:
        failed[f.outcome.modality] += 1
        failed["all"] += 1
    lines.append("| **failed / subtasks** | " + " | ".join(f"{failed[c]}/{totals[c]}" for c in cols) + " |")
    return lines


def text_report(rx: RunExplained) -> str:
    out = [f"explain {rx.run_dir}: {len(rx.failures)} of {len(rx.outcomes)} subtasks failed"]
    if not rx.has_funnel:
        out.append("note: no funnel.jsonl (the run predates it): in-view stages cannot be told apart")
    for f in rx.failures:
        out += ["", *funnel_lines(f)]
    out += ["", "failures by stage:", *counts_table(rx)]
    return "\n".join(out) + "\n"


def markdown(rx: RunExplained, pictures: dict[int, str]) -> str:
    """``explain.md``: the table, then each failure's funnel and picture (``pictures``: index -> path)."""
    perception = (rx.run.get("perception") or {}).get("short", "?")
    out = [
        f"# Why subtasks failed: {rx.run_dir.name}",
        "",
        f"{len(rx.failures)} of {len(rx.outcomes)} subtasks failed; perception {perception}, "
        f"VLM {rx.run.get('vlm', '?')}, budget {rx.run.get('max_steps', '?')} steps.",
        "",
        *counts_table(rx),
    ]
    for k, f in enumerate(rx.failures):
        lines = funnel_lines(f)
        out += ["", f"## {lines[0]}", "", "```", *(line[2:] for line in lines[1:]), "```"]
        if k in pictures:
            out += ["", f"![{title(f)}]({pictures[k]})"]
    return "\n".join(out) + "\n"


def first_seen_xy(f: Failure) -> tuple[float, float] | None:
    """Where the robot stood when the goal first came into view."""
    seen = f.in_view()
    if not seen:
        return None
    agent, r = seen[0]
    return pose_at(f.agents[agent], r[0])
