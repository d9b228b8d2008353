"""Stop verification across views (``verify``): evidence per candidate place, from more than one pose.

One accepted detection is a weak reason to stop: a spurious box, a look-alike seen once at an odd
angle. The systems that cut false stops most keep evidence per target across views (ApexNav's
target-centric fusion) and count "in view but not detected" against it. So every accepted goal
detection is filed under a *place* (its sightings within ``verify.place_radius_m``), with the pose it
was seen from; on every detector step a place within ``verify.range_m`` whose cell is in view and
that got no detection gets a *miss*. A STOP at a place needs

- at least ``verify.min_views`` distinct views: robot positions ``verify.view_baseline_m`` apart or
  headings ``verify.view_yaw_deg`` apart (a second, closer look counts), and
- a hit share hits / (hits + misses) of at least ``verify.min_hit_share``, judged once it has been
  looked at ``verify.min_looks`` times (hits and misses).

A place short of views is approached for another look (at most ``verify.max_tries`` steps, then it
is judged on its share alone). A place whose share falls short is *refuted*: held off, and not
proposed again until it has been detected ``verify.new_hits`` more times (new evidence).

A place is also refuted as a *look-alike* when the detector more often calls it something else
(``verify.rival_ratio``, ApexNav's similar-object fusion): a detection under another label whose
cells are mostly the place's, and about as many as one of its goal detections, is a *rival* of it
(at most one per frame, counted over the goal's last ``verify.rival_frames`` frames with any, so
also before the place's first goal detection: on the way to it); with rivals > ``rival_ratio`` x
hits the place is the other thing, seen now and then under the goal's name (a persistent
confusion, which more views of it cannot cure, since each view confuses it again).

A candidate with no place near it is stopped at unverified: on the agent's own evidence that is a
large object whose nearest candidate cell lies beyond ``verify.place_radius_m`` of its sightings'
mean, or a mask that took in what lies behind the object. With ``verify.by_cells`` such a cell is
its place's when that place's detections covered it (their coarse cells), and is verified like any.
A candidate only a peer's evidence backs (the shared map's) is stopped at unverified too,
unless ``verify.peer_views``: then it becomes a place with no hits when first judged, and needs the
same own views and hit share as any other. Without it a team's second robot stops on its peer's
single sighting (measured in bench/RESULTS.md, issue 27).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from edge.decision.confirm import Refusal
from edge.decision.places import Place, coarse_cells, distinct_views
from edge.geometry.transforms import Pose2D

if TYPE_CHECKING:  # the config only as a type: at run time, geometry, mapping and decision alone
    from edge.config.schema import VerifyConfig
    from edge.decision.state import GoalState

NEVER = 2**62  # a refusal's expiry step that no budget reaches: lifted by new evidence only


@dataclass(frozen=True)
class Verdict:
    ok: bool
    reason: str  # "verified", "no_own_sighting", "tries_spent", "more_views", "refuted", "look_alike"
    place: Place | None
    new_hold: bool = False  # this verdict put a new spot on hold (a refutation, or a far cell of one)

    def record(self, cfg: VerifyConfig) -> dict:
        p = self.place
        if p is None:
            return {"ok": self.ok, "reason": self.reason}
        out = {
            "ok": self.ok,
            "reason": self.reason,
            "xy": [round(p.x, 3), round(p.y, 3)],
            "hits": p.hits,
            "misses": p.misses,
            "rivals": p.rivals,
            "views": distinct_views(p.views, cfg.view_baseline_m, cfg.view_yaw_deg),
            "tries": p.tries,
        }
        if self.new_hold:
            out["new_hold"] = True
        return out


class Verification:
    def __init__(self, cfg: VerifyConfig, grid, hold_radius_m: float = 0.0):
        """``hold_radius_m``: how far from a held spot candidates are held off (the pursuit's
        ``vlm.confirm_radius_m``), so that a refuted place's far cell gets a spot of its own."""
        self.cfg = cfg
        self.hold_radius_m = hold_radius_m
        self.grid = grid
        self.block = max(1, round(cfg.rival_cell_m / grid.resolution))  # lattice cells per coarse block

    def observe(
        self,
        st: GoalState,
        pose: Pose2D,
        hits: list[tuple[float, float]],
        detector_ran: bool,
        frame=None,
        cells: list[tuple[np.ndarray, np.ndarray]] | None = None,
        rivals: list[tuple[np.ndarray, np.ndarray]] = (),
    ) -> None:
        """File this frame's accepted goal detections (map (x, y) each) under their places, and
        count a miss for each place in view within range that none of them landed on. ``frame``:
        the projected frame (its visibility), None when the detections were computed on another.
        ``cells``: each hit's lattice (rows, cols), beside ``hits`` (for ``by_cells`` and
        ``rival_ratio``; None: no coverage kept); ``rivals``: the same for this frame's accepted
        detections under other labels (for ``rival_ratio``)."""
        cfg, step = self.cfg, self.block
        touched: set[int] = set()
        for i, (x, y) in enumerate(hits):
            k = self._nearest(st.places, x, y)
            if k is None:
                st.places.append(Place(x, y))
                k = len(st.places) - 1
            p = st.places[k]
            n = p.hits
            p.x, p.y = (p.x * n + x) / (n + 1), (p.y * n + y) / (n + 1)
            p.views.append((pose.x, pose.y, pose.yaw))
            if cells is not None:
                own = coarse_cells(*cells[i], step)
                p.cells |= own
                p.cell_total += len(own)
            touched.add(k)
            if p.refusals and p.hits - p.hits_at_refusal >= cfg.new_hits:
                held = {id(r) for r in p.refusals}
                st.refused = [r for r in st.refused if id(r) not in held]  # new evidence: look again
                p.refusals = []
        if rivals and cfg.rival_ratio > 0:
            st.rival_frames.append(tuple(frozenset(coarse_cells(r, c, step)) for r, c in rivals))
            del st.rival_frames[: -cfg.rival_frames]
        if not detector_ran or frame is None or not frame.visible.size:
            return
        for k, p in enumerate(st.places):
            if k in touched or math.hypot(p.x - pose.x, p.y - pose.y) > cfg.range_m:
                continue
            if self._in_view(frame, p.x, p.y):
                p.misses += 1

    def verdict(self, st: GoalState, x: float, y: float, own: bool = True) -> Verdict:
        """Whether a STOP at the candidate (x, y) is backed enough; changes the place's state.
        ``own``: the candidate is on the agent's own goal evidence (not only on a peer's)."""
        cfg = self.cfg
        k = self._nearest(st.places, x, y)
        if k is None and cfg.by_cells:
            k = self._covering(st.places, x, y)
        if k is None:
            if own or not cfg.peer_views:
                return Verdict(True, "no_own_sighting", None)
            st.places.append(Place(x, y))
            k = len(st.places) - 1
        p = st.places[k]
        if cfg.rival_ratio > 0:
            p.rivals = self._rivals_of(p, st.rival_frames)
        if cfg.rival_ratio > 0 and p.hits + p.rivals >= cfg.min_looks and p.rivals > cfg.rival_ratio * p.hits:
            return Verdict(False, "look_alike", p, self.refute(st, p, x, y))
        if p.hits + p.misses >= cfg.min_looks and p.share < cfg.min_hit_share:
            return Verdict(False, "refuted", p, self.refute(st, p, x, y))
        if distinct_views(p.views, cfg.view_baseline_m, cfg.view_yaw_deg) >= cfg.min_views:
            return Verdict(True, "verified", p)
        if p.tries >= cfg.max_tries:
            return Verdict(True, "tries_spent", p)
        p.tries += 1
        return Verdict(False, "more_views", p)

    def refute(self, st: GoalState, p: Place, x: float, y: float) -> bool:
        """Hold the place off (at its mean) and the candidate (x, y) where no hold of the place
        covers it: with ``by_cells`` a candidate can be a large object's cell far from the mean,
        which the mean's hold would leave to be driven to and refuted again, step after step.
        Whether a new spot went on hold."""
        new = []
        if not p.refusals:
            p.hits_at_refusal = p.hits
            new.append((p.x, p.y))
        held = [(r.x, r.y) for r in p.refusals] + new
        if all(math.hypot(hx - x, hy - y) > self.hold_radius_m for hx, hy in held):
            new.append((x, y))
        for sx, sy in new:
            r = Refusal(sx, sy, NEVER)
            p.refusals.append(r)
            st.refused.append(r)
        return bool(new)

    def _rivals_of(self, p: Place, frames) -> int:
        """Frames with a detection under another label mostly on the place's cells, and covering
        about as much of them as one of its goal detections does (not a small object beside or on
        it, nor a large one that merely touches it); at most one per frame."""
        if not p.cells or not p.hits:
            return 0
        share, typical = self.cfg.rival_overlap, p.cell_total / p.hits
        n = 0
        for frame in frames:
            for r in frame:
                common = len(r & p.cells)
                if r and common >= share * len(r) and common >= share * typical:
                    n += 1
                    break
        return n

    def _covering(self, places: list[Place], x: float, y: float) -> int | None:
        """The place whose detections covered (x, y)'s block or one beside it, the nearest by its
        mean where several did: a large object's far cell is still its place's."""
        r, c = (int(v) // self.block for v in self.grid.world_to_lattice(x, y))
        near = {(r + dr, c + dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1)}
        best, k = math.inf, None
        for i, p in enumerate(places):
            d = math.hypot(p.x - x, p.y - y)
            if d < best and not near.isdisjoint(p.cells):
                best, k = d, i
        return k

    def _nearest(self, places: list[Place], x: float, y: float) -> int | None:
        best, k = self.cfg.place_radius_m, None
        for i, p in enumerate(places):
            d = math.hypot(p.x - x, p.y - y)
            if d <= best:
                best, k = d, i
        return k

    def _in_view(self, frame, x: float, y: float) -> bool:
        r, c = (int(v) for v in self.grid.world_to_lattice(x, y))
        r0, r1, c0, c1 = frame.window
        rr, cc = np.arange(r - 1, r + 2), np.arange(c - 1, c + 2)
        rr, cc = rr[(rr >= r0) & (rr < r1)] - r0, cc[(cc >= c0) & (cc < c1)] - c0
        return bool(rr.size and cc.size and frame.visible[np.ix_(rr, cc)].any())
