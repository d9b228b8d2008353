"""VLMJudge: the remote VLM as the decision layer's frontier judge, with hard deadlines.

A decision runs the chain's stages concurrently in worker threads and waits at most
``vlm.decision_budget_s``; whatever has not answered by then is abandoned (its result, when it
comes, belongs to a finished decision and is dropped). Failed calls are retried with jitter only
while the budget lasts; K consecutive transport failures open a circuit breaker that skips the
VLM for a back-off period, then lets one probe through. A call cut by the decision deadline
(rather than by the HTTP timeout) is late, not a failure: a budget shorter than the model's
latency says nothing about the server's health. The caller never sees an exception: no
answer means the decision is scored on UCB alone, and ``last_status`` says why.
"""

from __future__ import annotations

import logging
import random
import threading
import time
from collections.abc import Callable
from concurrent.futures import FIRST_EXCEPTION, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field

from edge.config.loader import parse_stages
from edge.config.schema import VLM_REQUIRED_STAGES, VLM_STAGES, EdgeConfig
from edge.decision.judge import JudgeAnswer, JudgeRequest
from edge.vlm import prompts
from edge.vlm.breaker import CircuitBreaker
from edge.vlm.markers import LETTERS, egocentric, pick_marked, top_down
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
        self.clock, self.sleep = clock, sleep
        self.rng = random.Random(seed)
        self.breaker = CircuitBreaker(self.v.breaker_failures, self.v.breaker_backoff_s, clock)
        self.telemetry = Telemetry()
        self.stages = parse_stages(self.v.stages)  # the loader checked it; a hand-built config too
        self._pool = ThreadPoolExecutor(max_workers=len(self.stages), thread_name_prefix="vlm")
        self._lock = threading.Lock()
        self.last_status = "idle"
        self.last_detail: dict | None = None

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)

    # --- the FrontierJudge interface ---------------------------------------------------------

    def judge(self, request: JudgeRequest) -> JudgeAnswer | None:
        self.last_detail = None
        if self.breaker.state == "open":
            self.last_status = "breaker_open"
            return None
        try:
            result = self.run_chain(request, self.clock() + self.v.decision_budget_s)
        except Exception as exc:  # never let the VLM take the control loop down
            log.exception("vlm judge failed unexpectedly")
            self.last_status = f"error:{type(exc).__name__}"
            return None
        self.last_detail = {
            "caption": result.answers.get("caption"),
            "frontier": result.answers.get("frontier"),
            "sources": result.sources,
            "failures": result.failures,
            "late": result.late,
            "latency_s": result.latency_s,
            "marked": result.marked,
        }
        if "select" not in result.answers:
            self.last_status = (
                "late" if "select" in result.late else f"failed:{result.failures.get('select', '?')}"
            )
            return None
        probs = result.answers["select"]
        p = [0.0] * len(request.frontiers)
        for i, pr in zip(result.marked, probs, strict=True):
            p[i] = float(pr)
        gate = result.answers.get("gate")
        self.last_status = "ok"
        return JudgeAnswer(request.decision_id, tuple(p), None if gate is None else float(gate), "vlm")

    # --- the chain ---------------------------------------------------------------------------

    def prepare(self, request: JudgeRequest) -> PreparedDecision:
        """Client-side work before any call: markers, images, request bodies (benchmarked)."""
        v = self.v
        marked = pick_marked(request, self.cfg.bvm.beta)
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
        goal_img = (
            []
            if request.goal.image is None
            else [image_url(request.goal.image, v.image_max_side, v.jpeg_quality)]
        )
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

    def run_chain(self, request: JudgeRequest, deadline: float) -> ChainResult:
        prep = self.prepare(request)
        result = ChainResult(marked=prep.marked)
        if not prep.marked:
            result.failures["select"] = "no_frontiers"
            return result
        bodies = prep.bodies
        if self.breaker.state == "half_open":  # one probe: make it the stage the decision needs
            bodies = {"select": bodies["select"]}
        futures: dict[str, Future] = {
            st: self._pool.submit(self._stage, st, body, prep.letters, deadline)
            for st, body in bodies.items()
        }
        required = [futures[s] for s in REQUIRED]
        wait(required, timeout=max(0.0, deadline - self.clock()), return_when=FIRST_EXCEPTION)
        # Optional stages may still finish inside the budget; never wait past it.
        wait(list(futures.values()), timeout=max(0.0, deadline - self.clock()))
        for st, fut in futures.items():
            if not fut.done():
                result.late.append(st)
                continue
            kind, value, source, latency = fut.result()
            result.latency_s[st] = latency
            if kind == "ok":
                result.answers[st] = value
                if source:
                    result.sources[st] = source
            elif kind == "late":  # gave up at the deadline just before the wait did
                result.late.append(st)
            else:
                result.failures[st] = kind
        return result

    def _stage(self, stage: str, body: dict, letters: list[str], deadline: float):
        """Worker thread: call with retries inside the deadline, parse; never raises."""
        t0 = self.clock()
        try:
            resp = self._call(stage, body, deadline)
            if stage == "caption":
                value, source = message_text(resp).strip(), ""
            elif stage in ("gate", "frontier"):
                value, source = yes_probability(resp)
            else:
                value, source = letter_probabilities(resp, letters)
            self._record(stage, t0, "ok")
            return "ok", value, source, self.clock() - t0
        except BadAnswer as exc:
            self._record(stage, t0, exc.kind)
            return exc.kind, None, "", self.clock() - t0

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

    def _record(self, stage: str, t0: float, outcome: str) -> None:
        if self.telemetry.add(StageRecord(stage, t0, self.clock() - t0, outcome)):
            log.warning("vlm %s: %s (logged once per kind; counted in telemetry)", stage, outcome)
