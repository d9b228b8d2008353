"""How the robot process reports on itself: the systemd status line, the team part of the status,
and whether the pipeline is making progress (what feeds the watchdog)."""

from __future__ import annotations

from collections.abc import Iterable

from edge.runtime.stats import StageStats


def unhealthy(stages: Iterable[StageStats], now: float, limit_s: float, last_progress: float) -> str:
    """'' while every stage moves and a mapping step completed within ``limit_s``; else why not."""
    for s in stages:
        if s.busy_since is not None and now - s.busy_since > limit_s:
            return f"stage {s.name} busy on one item for {now - s.busy_since:.1f} s"
    if now - last_progress > limit_s:
        return f"no mapping step completed for {now - last_progress:.1f} s"
    return ""


def team_status(st: dict) -> dict:
    return {**st, "peer_events": st["peer_events"][-20:]}


def status_line(s: dict) -> str:
    goal = s["goal"]["describe"] if s["goal"] else "no goal"
    m = s["stages"]["mapping"]
    parts = [s["state"], goal, f"decisions {s['decisions']}", f"frames {s['frames']}"]
    if "ms_p50" in m:
        parts.append(f"step {m['ms_p50']:.0f} ms")
    if s["hold_reason"]:
        parts.append(f"hold: {s['hold_reason']}")
    return "; ".join(parts)
