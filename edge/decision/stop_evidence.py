"""What the detector saw of a stop candidate, as a prior for the judge's Yes (``vlm.confirm_prior``).

The confirmation's P(Yes) is the judge's view alone, but the detector has seen the candidate too: how
often, how confidently and, for image and description goals, how well it matched. A look-alike is
seen less often and matches worse than the goal, so the same Yes is worth less there. The stop is
confirmed when

    logit P(Yes) + w . f  >=  logit(vlm.confirm_threshold)

with f = ``FEATURES`` over this goal's accepted detections within ``vlm.confirm_radius_m`` of the
candidate, and w fitted from logged confirmations by ``python -m calibration.gate`` (a logistic
regression of "the candidate was the goal" with the judge's logit as its offset: the judge is taken
as calibrated, the detector's evidence is what is learned). w = 0 is the plain threshold on P(Yes).

The features are this agent's own sightings, each at the mean of its detection's cells, so a
candidate that a team-mate's evidence put on the shared map, or a point of an object wider than
the radius, has fewer sightings than its object; and they move with ``projector.confidence_threshold``
and ``vlm.confirm_radius_m``: change either and refit w.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

FEATURES = ("bias", "has_match", "match", "log_sightings", "max_confidence")
LOGIT_CLIP = 1e-6  # P(Yes) of exactly 0 or 1 would make the logit infinite


@dataclass(frozen=True)
class Sighting:
    """One accepted goal detection: where it projected (map frame), its confidence, its match score
    (None where the perception has no matcher: object goals)."""

    x: float
    y: float
    confidence: float
    match: float | None = None


def within(sightings: list[Sighting], x: float, y: float, radius_m: float) -> list[Sighting]:
    return [s for s in sightings if math.hypot(s.x - x, s.y - y) <= radius_m]


def features(sightings: list[Sighting], x: float, y: float, radius_m: float) -> tuple[float, ...]:
    """f for the candidate at (x, y); one with no sighting within the radius has only the bias."""
    seen = within(sightings, x, y, radius_m)
    matches = [s.match for s in seen if s.match is not None]
    return (
        1.0,
        1.0 if matches else 0.0,
        max(matches) if matches else 0.0,
        math.log1p(len(seen)),
        max((s.confidence for s in seen), default=0.0),
    )


def logit(p: float) -> float:
    p = min(max(float(p), LOGIT_CLIP), 1.0 - LOGIT_CLIP)
    return math.log(p / (1.0 - p))


def posterior(p_yes: float, f: tuple[float, ...], weights: tuple[float, ...]) -> float:
    """P(the candidate is the goal | the judge's answer, the detector's evidence)."""
    z = logit(p_yes) + sum(w * v for w, v in zip(weights, f, strict=True))
    if not math.isfinite(z):  # min/max would turn NaN into a confident Yes
        raise ValueError(f"stop evidence: non-finite logit from P(Yes) {p_yes!r}, f {f!r}, w {weights!r}")
    return 1.0 / (1.0 + math.exp(-max(-50.0, min(50.0, z))))
