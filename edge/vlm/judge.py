"""VLMJudge: the remote VLM as the decision layer's frontier judge, with hard deadlines.

A decision runs the chain's stages concurrently in worker threads and waits at most
``vlm.decision_budget_s``; whatever has not answered by then is abandoned (its result, when it
comes, belongs to a finished decision and is dropped). Failed calls are retried with jitter only
while the budget lasts; K consecutive transport failures open a circuit breaker that skips the
VLM for a back-off period, then lets one probe through. A call cut by the decision deadline
(rather than by the HTTP timeout) is late, not a failure: a budget shorter than the model's
latency says nothing about the server's health. The caller never sees an exception: no
answer means the decision is scored on UCB alone, and ``last_status`` says why.

Late answers (``vlm.late_answers: apply``): the stages that feed the blend (gate, select) keep
running up to ``vlm.late_max_age_s`` after the decision; ``late_answer(now)`` hands the result of
the last unanswered decision to the agent, once, at the first step after it arrived (the decision
itself never waits past its budget). A newer decision supersedes an older pending one.

Stop confirmation (``vlm.confirm_stops``): a request with ``purpose`` "confirm" is one Yes/No call
(``prompts.CONFIRM_SYSTEM``) within the same budget, never answered late.

Clocks (``vlm.latency_clock``): ``wall`` puts deadlines on the wall clock (the robot).
``simulated`` (lockstep simulation with the SIMULATED VLM, which answers at once and reports the
latency it drew in ``simulated_latency_s``) runs budgets, retries, the breaker and late arrivals on
the observation stamps: a stage is on time when its simulated latency fits the budget, and a late
answer becomes available at the decision's stamp plus its latency, so runs replay exactly.
"""

from __future__ import annotations

import logging
import random
import threading
import time
from collections import Counter
from collections.abc import Callable
from concurrent.futures import FIRST_EXCEPTION, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field

from edge.config.loader import parse_stages
from edge.config.schema import VLM_FEEDING_STAGES, VLM_REQUIRED_STAGES, VLM_STAGES, EdgeConfig
from edge.decision.judge import JudgeAnswer, JudgeRequest, LateAnswer
from edge.vlm import prompts
from edge.vlm.breaker import CircuitBreaker
from edge.vlm.markers import LETTERS, egocentric, judged_frontier, pick_marked, top_down
from edge.vlm.protocol import (
    BadAnswer,
    chat_body,
    image_url,
    letter_probabilities,
    message_text,
    yes_probability,
)
from edge.vlm.telemetry import StageRecord, Telemetry
from edge.vlm.transport import Transport

log = logging.getLogger("edge.vlm")
STAGES = VLM_STAGES
REQUIRED = VLM_REQUIRED_STAGES


@dataclass
class ChainResult:
    """Per-stage answers (or failure kinds) of one decision."""

    answers: dict[str, object] = field(default_factory=dict)
    failures: dict[str, str] = field(default_factory=dict)
    sources: dict[str, str] = field(default_factory=dict)  # "logprobs" or "text"
    latency_s: dict[str, float] = field(default_factory=dict)
    late: list[str] = field(default_factory=list)
    marked: list[int] = field(default_factory=list)
    wait_s: float = 0.0  # how long the decision waited (simulated seconds with latency_clock simulated)
    inflight: dict[str, Future] = field(default_factory=dict)  # wall: feeding stages past the budget
    arriving: dict[str, tuple] = field(default_factory=dict)  # simulated: stage -> its late outcome


@dataclass
class _Pending:
    """An unanswered decision whose feeding stages may still answer."""

    request: JudgeRequest
    result: ChainResult
    due: float  # simulated: the stamp its answer is available at; wall: unused
    expires: float  # simulated: a stamp; wall: the wall clock


@dataclass(frozen=True)
class PreparedDecision:
    bodies: dict[str, dict]
    marked: list[int]
    letters: list[str]


class VLMJudge:
    name = "vlm"

    def __init__(
        self,
        cfg: EdgeConfig,
        transport: Transport | None = None,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        seed: int = 0,
    ):
        self.cfg = cfg
        self.v = cfg.vlm
        self.transport = transport or Transport(cfg.vlm)
        self.simulated = self.v.latency_clock == "simulated"
        self.apply_late = self.v.late_answers == "apply"
        self._now = 0.0  # simulated: the stamp of the decision (or step) in progress
        self.clock, self.sleep = clock, sleep
        self.rng = random.Random(seed)
        breaker_clock = (lambda: self._now) if self.simulated else clock
        self.breaker = CircuitBreaker(self.v.breaker_failures, self.v.breaker_backoff_s, breaker_clock)
        self.telemetry = Telemetry()
        self.stages = parse_stages(self.v.stages)  # the loader checked it; a hand-built config too
        # Twice the chain: feeding stages of a late decision may still hold workers.
        self._pool = ThreadPoolExecutor(max_workers=2 * len(self.stages), thread_name_prefix="vlm")
        self._lock = threading.Lock()
        self._pending: _Pending | None = None
        self.late_counts: Counter[str] = Counter()
        self.last_status = "idle"
        self.last_detail: dict | None = None

    @property
    def horizon_s(self) -> float:
        """How long after a decision a feeding stage may still answer."""
        budget = self.v.decision_budget_s
        return max(budget, self.v.late_max_age_s) if self.apply_late else budget

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)

    # --- the FrontierJudge interface ---------------------------------------------------------

    def judge(self, request: JudgeRequest) -> JudgeAnswer | None:
        self.last_detail = None
        self._now = request.stamp
        if request.purpose == "confirm":
            return self._confirm(request)
        if self._pending is not None:  # a newer decision: the older answer would be stale
            self._pending = None
            self.late_counts["superseded"] += 1
        if self.breaker.state == "open":
            self.last_status = "breaker_open"
            return None
        try:
            deadline = self.clock() + self.v.decision_budget_s
            result = self.run_chain(request, deadline)
        except Exception as exc:  # never let the VLM take the control loop down
            log.exception("vlm judge failed unexpectedly")
            self.last_status = f"error:{type(exc).__name__}"
            return None
        self.last_detail = _detail(result)
        if "select" not in result.answers:
            late = "select" in result.late
            self.last_status = "late" if late else f"failed:{result.failures.get('select', '?')}"
            if late and self.apply_late:
                self._pending = self._pend(request, result)
            return None
        self.last_status = "ok"
        return _answer(request, result)

    def late_answer(self, now: float) -> LateAnswer | None:
        """The outcome of the pending decision once it is known (at most once per decision);
        None while it is still out, or when none is pending. Never blocks."""
        p = self._pending
        if p is None:
            return None
        self._now = now
        r = p.result
        if self.simulated:
            if now < p.due:
                return None
            for st, (kind, value, source, latency) in r.arriving.items():
                _take(r, st, kind, value, source, latency)
        else:
            feeding = r.inflight
            if not all(f.done() for f in feeding.values()):
                if self.clock() <= p.expires:
                    return None
                for st in feeding:
                    r.failures.setdefault(st, "late")
            else:
                for st, fut in feeding.items():
                    _take(r, st, *fut.result())
        self._pending = None
        detail = {**_detail(r), "late_decision": p.request.decision_id}
        if "select" in r.answers:
            status, answer = "arrived", _answer(p.request, r)
        else:
            why = r.failures.get("select", "late")
            status, answer = ("expired" if why == "late" else f"failed:{why}"), None
        self.late_counts[status] += 1
        self.last_status, self.last_detail = f"late_{status}", detail
        return LateAnswer(p.request.decision_id, answer, status, detail)

    def _pend(self, request: JudgeRequest, result: ChainResult) -> _Pending:
        h = self.horizon_s
        if not self.simulated:
            return _Pending(request, result, 0.0, self.clock() + h - self.v.decision_budget_s + 0.05)
        sel = result.arriving.get("select")
        outs = [o[3] for o in result.arriving.values() if o[0] == "ok"]
        due = request.stamp + (max(outs) if sel is not None and sel[0] == "ok" else h)
        return _Pending(request, result, due, request.stamp + h)

    # --- the chain ---------------------------------------------------------------------------

    def prepare(self, request: JudgeRequest) -> PreparedDecision:
        """Client-side work before any call: markers, images, request bodies (benchmarked)."""
        v = self.v
        marked = pick_marked(request, self.cfg.bvm.beta, by=self.cfg.vlm.markers)
        letters = list(LETTERS[: len(marked)])
        ego, _ = egocentric(request, marked)
        topo = top_down(request, marked)
        ego_url = None if ego is None else image_url(ego, v.image_max_side, v.jpeg_quality)
        map_url = image_url(topo, v.image_max_side, v.jpeg_quality)
        hdr = prompts.header(
            request.goal,
            request.goal_index,
            request.steps_left,
            request.pose,
            [(c, request.frontier_xy[i]) for c, i in zip(letters, marked, strict=True)],
        )
        goal_img = self._goal_images(request)
        view = [ego_url] if ego_url else []
        k, gen = v.max_tokens_classify, v.max_tokens_generate
        bodies = {
            "caption": chat_body(
                v.model,
                prompts.CAPTION_SYSTEM,
                hdr + prompts.caption_user(request.goal),
                view + goal_img,
                gen,
                0,
            ),
            "gate": chat_body(
                v.model,
                prompts.GATE_SYSTEM,
                hdr + prompts.gate_user(request.goal, request.detections),
                view + goal_img,
                k,
                v.top_logprobs,
            ),
            "frontier": chat_body(
                v.model,
                prompts.FRONTIER_SYSTEM,
                hdr + prompts.frontier_user(request.goal, letters),
                [map_url],
                k,
                v.top_logprobs,
            ),
            "select": chat_body(
                v.model,
                prompts.SELECT_SYSTEM,
                hdr + prompts.select_user(request.goal, letters),
                [*view, map_url, *goal_img],
                k,
                v.top_logprobs,
            ),
        }
        return PreparedDecision({s: bodies[s] for s in self.stages}, marked, letters)

    def _goal_images(self, request: JudgeRequest) -> list[str]:
        """The goal photo as a data URL for an image goal, else nothing."""
        if request.goal.image is None:
            return []
        return [image_url(request.goal.image, self.v.image_max_side, self.v.jpeg_quality)]

    def prepare_confirm(self, request: JudgeRequest) -> dict:
        """The confirmation call: the view with the candidate lettered A, the goal photo if any."""
        v = self.v
        ego, _ = egocentric(request, [0])
        view = [] if ego is None else [image_url(ego, v.image_max_side, v.jpeg_quality)]
        goal_img = self._goal_images(request)
        hdr = prompts.header(
            request.goal,
            request.goal_index,
            request.steps_left,
            request.pose,
            [("A", request.frontier_xy[0])],
        )
        return chat_body(
            v.model,
            prompts.CONFIRM_SYSTEM,
            hdr + prompts.confirm_user(request.goal),
            view + goal_img,
            v.max_tokens_classify,
            v.top_logprobs,
        )

    def _confirm(self, request: JudgeRequest) -> JudgeAnswer | None:
        """One Yes/No call within the decision budget; no answer (late, failed, breaker open) is
        None, and the agent stops as it would without the check."""
        if not request.frontier_xy:
            raise ValueError("a confirm request needs the candidate's position in frontier_xy[0]")
        if self.breaker.state == "open":
            self.last_status = "breaker_open"
            return None
        try:
            body = self.prepare_confirm(request)
            budget = self.v.decision_budget_s
            deadline = None if self.simulated else self.clock() + budget
            kind, value, source, latency = self._stage("confirm", body, [], deadline)
        except Exception as exc:  # never let the VLM take the control loop down
            log.exception("vlm confirm failed unexpectedly")
            self.last_status = f"error:{type(exc).__name__}"
            return None
        if kind == "ok" and latency > budget:
            kind = "late"
        self.last_detail = {
            "latency_s": {"confirm": latency},
            "sources": {"confirm": source} if source else {},
        }
        if kind != "ok":
            self.last_status = "late" if kind == "late" else f"failed:{kind}"
            return None
        self.last_status = "ok"
        return JudgeAnswer(request.decision_id, (), float(value), "vlm")

    def run_chain(self, request: JudgeRequest, deadline: float) -> ChainResult:
        prep = self.prepare(request)
        result = ChainResult(marked=prep.marked)
        if not prep.marked:
            result.failures["select"] = "no_frontiers"
            return result
        bodies = prep.bodies
        if self.breaker.state == "half_open":  # one probe: make it the stage the decision needs
            bodies = {"select": bodies["select"]}
        budget = self.v.decision_budget_s
        if self.simulated:
            return self._run_simulated(bodies, prep.letters, result, budget)
        t0 = self.clock()
        # With late answers applied, the feeding stages may run past the budget (up to the horizon).
        late_deadline = deadline - budget + self.horizon_s
        futures: dict[str, Future] = {
            st: self._pool.submit(
                self._stage, st, body, prep.letters, late_deadline if st in VLM_FEEDING_STAGES else deadline
            )
            for st, body in bodies.items()
        }
        required = [futures[s] for s in REQUIRED]
        wait(required, timeout=max(0.0, deadline - self.clock()), return_when=FIRST_EXCEPTION)
        # Optional stages may still finish inside the budget; never wait past it.
        wait(list(futures.values()), timeout=max(0.0, deadline - self.clock()))
        result.wait_s = self.clock() - t0
        for st, fut in futures.items():
            if not fut.done():
                result.late.append(st)
                if self.apply_late and st in VLM_FEEDING_STAGES:
                    result.inflight[st] = fut
                continue
            _take(result, st, *fut.result())
        return result

    def _run_simulated(self, bodies: dict, letters: list[str], result: ChainResult, budget: float):
        """Every call answers at once (real HTTP); which answers fit the budget, and when the late
        ones arrive, follows from the latencies the server reports."""
        futures = {st: self._pool.submit(self._stage, st, body, letters, None) for st, body in bodies.items()}
        wait(list(futures.values()))  # the server answers at once; the HTTP timeouts bound this
        waited = 0.0
        for st, fut in futures.items():
            kind, value, source, latency = fut.result()
            if kind == "ok" and latency <= budget:
                _take(result, st, kind, value, source, latency)
                waited = max(waited, latency)
            elif kind in ("ok", "late"):
                result.late.append(st)
                waited = budget
                if self.apply_late and st in VLM_FEEDING_STAGES:
                    result.arriving[st] = (kind, value, source, latency)
            else:
                _take(result, st, kind, value, source, latency)
        result.wait_s = waited
        return result

    def _stage(self, stage: str, body: dict, letters: list[str], deadline: float | None):
        """Worker thread: call with retries inside the deadline, parse; never raises. ``deadline``
        None: simulated clock (the returned latency is simulated seconds)."""
        t0 = self.clock()
        elapsed = 0.0
        try:
            if deadline is None:
                resp, elapsed = self._call_simulated(body)
            else:
                resp = self._call(stage, body, deadline)
                elapsed = self.clock() - t0
            if stage == "caption":
                value, source = message_text(resp).strip(), ""
            elif stage in ("gate", "frontier", "confirm"):
                value, source = yes_probability(resp)
            else:
                value, source = letter_probabilities(resp, letters)
            self._record(stage, t0, "ok", elapsed)
            return "ok", value, source, elapsed
        except BadAnswer as exc:
            elapsed = getattr(exc, "elapsed", 0.0) if deadline is None else self.clock() - t0
            self._record(stage, t0, exc.kind, elapsed)
            return exc.kind, None, "", elapsed

    def _call_simulated(self, body: dict) -> tuple[dict, float]:
        """``_call`` on the simulated clock: (response, simulated seconds from the decision)."""
        v, horizon = self.v, self.horizon_s
        t, attempt = 0.0, 0
        while True:
            if t >= horizon:
                raise _timed(BadAnswer("late"), t)
            if not self.breaker.allow():
                raise _timed(BadAnswer("breaker_open"), t)
            try:
                resp = self.transport.post(body, read_timeout=v.timeout_s)
                latency = resp.get("simulated_latency_s")
                if not isinstance(latency, (int, float)) or isinstance(latency, bool) or latency < 0:
                    # A setup error, not the server's health: no retry, no breaker.
                    raise _timed(BadAnswer("no_simulated_latency", _NO_SIM_LATENCY), t)
                if latency > horizon - t and horizon - t < v.timeout_s:
                    raise _timed(BadAnswer("late", "past the decision deadline"), t + latency)
                if latency > v.timeout_s:
                    t += v.timeout_s
                    raise BadAnswer("timeout", "read")
            except BadAnswer as exc:
                if exc.kind in ("late", "no_simulated_latency"):
                    raise
                self.breaker.record(False)
                attempt += 1
                pause = self.rng.uniform(0.0, v.retry_jitter_s)
                if attempt > v.max_retries or t + pause >= horizon:
                    raise _timed(exc, t) from None
                t += pause
                continue
            self.breaker.record(True)
            return resp, t + float(latency)

    def _call(self, stage: str, body: dict, deadline: float) -> dict:
        attempt = 0
        while True:
            remaining = deadline - self.clock()
            if remaining <= 0:
                raise BadAnswer("late")
            if not self.breaker.allow():
                raise BadAnswer("breaker_open")
            try:
                resp = self.transport.post(body, read_timeout=remaining)
            except BadAnswer as exc:
                if exc.kind == "timeout" and exc.detail != "connect" and remaining < self.v.timeout_s:
                    # Cut by our own deadline, not by the HTTP timeout: the budget is shorter than the
                    # model's latency, which says nothing about the server's health (a late stage
                    # must not open the breaker and silence the judge for every decision after it).
                    raise BadAnswer("late", "read cut at the decision deadline") from None
                self.breaker.record(False)
                attempt += 1
                pause = self.rng.uniform(0.0, self.v.retry_jitter_s)
                if attempt > self.v.max_retries or self.clock() + pause >= deadline:
                    raise
                self.sleep(pause)
                continue
            self.breaker.record(True)
            return resp

    def _record(self, stage: str, t0: float, outcome: str, duration_s: float) -> None:
        if self.telemetry.add(StageRecord(stage, t0, duration_s, outcome)):
            log.warning("vlm %s: %s (logged once per kind; counted in telemetry)", stage, outcome)


_NO_SIM_LATENCY = (
    "the response has no simulated_latency_s: vlm.latency_clock simulated needs the SIMULATED VLM "
    "(sim_harness/sim_vlm.py, clock=sim); a real server runs on vlm.latency_clock wall"
)


def _timed(exc: BadAnswer, elapsed: float) -> BadAnswer:
    exc.elapsed = elapsed
    return exc


def _take(result: ChainResult, stage: str, kind: str, value, source: str, latency: float) -> None:
    """Put a finished stage's outcome into the result."""
    result.latency_s[stage] = latency
    if kind == "ok":
        result.answers[stage] = value
        if source:
            result.sources[stage] = source
    elif kind == "late":  # gave up at the deadline just before the wait did
        if stage not in result.late:
            result.late.append(stage)
    else:
        result.failures[stage] = kind


def _detail(result: ChainResult) -> dict:
    return {
        "caption": result.answers.get("caption"),
        "frontier": result.answers.get("frontier"),
        "sources": dict(result.sources),
        "failures": dict(result.failures),
        "late": list(result.late),
        "latency_s": dict(result.latency_s),
        "marked": list(result.marked),
        "wait_s": result.wait_s,
    }


def _answer(request: JudgeRequest, result: ChainResult) -> JudgeAnswer:
    p = [0.0] * len(request.frontiers)
    for i, pr in zip(result.marked, result.answers["select"], strict=True):
        p[i] = float(pr)
    gate = result.answers.get("gate")
    if gate is None:
        return JudgeAnswer(request.decision_id, tuple(p), None, "vlm")
    judged = judged_frontier(request.pose, request.frontier_xy, result.marked)
    return JudgeAnswer(request.decision_id, tuple(p), float(gate), "vlm", judged)
