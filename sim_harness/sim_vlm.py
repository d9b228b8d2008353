"""SIMULATED VLM: a local OpenAI-compatible ``/v1/chat/completions`` server that answers the
runtime's four-stage chain from the scene's ground truth, with a stated, configurable quality.

Only the model is simulated. The runtime's real client (``edge.vlm``) talks to it over real HTTP on
127.0.0.1 with its real prompts, markers, deadlines, retries and breaker; answers carry first-token
``top_logprobs`` the way vLLM returns them. The server reads what a spatial VLM would read from the
prompt (the robot's pose and each marker's map-frame position, ``edge.vlm.prompts.header``) and
takes the ground truth of the current subtask from the harness in-process (it is the simulator):

- **gate** (is-worth): the frontier judged is the marked one nearest the heading; the truth is
  whether it leads towards the goal by geodesic distance (``calibration.labels``). The model sees a
  latent z = t * m + N(0, 1) with t = +1 / -1 for the truth and m = Phi^-1(gate_accuracy), and
  answers Perception_PR = sigmoid(gate_calibration * 2 m z + gate_bias): with calibration 1 and bias
  0 that is the calibrated posterior, and thresholding it at 0.5 is right ``gate_accuracy`` of the
  time. Calibration > 1 is over-confident, < 1 under-confident; a bias > 0 says Yes more often.
- **select** (A-D): letters are favoured by geodesic distance to the goal. Utilities
  u = -(d - d_min) / (d_max - d_min), beliefs l = u / T + Gumbel noise, the answer is argmax l and
  the logprobs are log softmax(l). The argmax names the geodesically best frontier with probability
  softmax(u / T)[best], so T (the noise temperature) is solved per decision to make that
  ``choice_top1`` with four frontiers (a model that knows with probability s and guesses otherwise:
  1/k + s (1 - 1/k) with k marked), unless ``choice_temperature`` fixes T.
- **confirm** (is the candidate at marker A the goal, asked before a STOP with
  ``vlm.confirm_stops``): the truth is whether A lies within ``calibration.labels.ON_GOAL_M`` of a
  goal instance that is in plain sight from the camera at the prompt's pose (the success rule's
  line-of-sight test, at any heading: a VLM looking at a wall cannot see the goal behind it); the
  same latent model as the gate at ``confirm_accuracy`` (default: the gate's), except that
  ``confirm_persistence`` of the noise variance is drawn once per 1 m cell of the place in the
  subtask, so asking again at the same look-alike repeats much of the mistake.
- **caption** and **frontier** (explore vs revisit) answer plausibly; they only reach the trace.
- **latency** per stage: 0, a fixed number of seconds, or ``paper`` (log-normal fits to the paper's
  per-stage median and P90: caption 0.94/1.15 s, gate 0.14/0.16, frontier 0.18/0.25, select
  0.24/0.38; confirm as the gate), times ``latency_scale``; ``timeout_rate`` holds a request
  past any client deadline, ``error_rate`` answers HTTP 500.
- **clock**: ``sim`` (the default) does not sleep: it answers at once and reports the latency it
  drew in the completion's ``simulated_latency_s`` (a held request reports ``hang_s``), and the
  harness runs the judge on the simulated clock (``vlm.latency_clock: simulated``): which answers
  fit the decision budget, and when a late one arrives, follow from the observation stamps, so runs
  are reproducible and replay exactly. ``wall`` sleeps the latency and holds requests for real
  (deadlines on the wall clock, as on a robot; answers then depend on this machine's timing).

Every draw comes from a generator seeded by (seed, stage, prompt text), so answers do not depend
on thread timing or the order requests arrive in. Reports name it SIMULATED VLM with its parameters.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import sys
import threading
from collections import Counter
from dataclasses import dataclass, fields
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import numpy as np

from calibration.labels import best_index, landed_on_goal, leads_towards
from edge.config.schema import EdgeConfig
from edge.geometry.transforms import Pose2D
from edge.vlm import prompts
from edge.vlm.markers import facing

log = logging.getLogger("sim_harness.sim_vlm")
STAGE_OF_SYSTEM = {
    prompts.CAPTION_SYSTEM: "caption",
    prompts.GATE_SYSTEM: "gate",
    prompts.FRONTIER_SYSTEM: "frontier",
    prompts.SELECT_SYSTEM: "select",
    prompts.CONFIRM_SYSTEM: "confirm",
}
PAPER_LATENCY = {  # stage: (median, P90) seconds, paper Table "Per-stage VLM latency"
    "caption": (0.940, 1.15),
    "gate": (0.140, 0.16),
    "frontier": (0.180, 0.25),
    "select": (0.240, 0.38),
    "confirm": (0.140, 0.16),  # not in the paper: a Yes/No on the view, timed like the gate
}
QUALITY = {  # named presets; "modest" is the default
    "chance": {"gate_accuracy": 0.5, "choice_top1": 0.25},
    "modest": {"gate_accuracy": 0.7, "choice_top1": 0.5},
    "strong": {"gate_accuracy": 0.85, "choice_top1": 0.75},
}
LETTER_MASS = 0.97  # probability mass on the answer tokens; the rest goes to filler tokens
FILLERS = ("The", "**", "Answer", "I", "Based")
MAX_BODY = 32 * 1024 * 1024


@dataclass(frozen=True)
class SimVLMParams:
    gate_accuracy: float = 0.70
    gate_calibration: float = 1.0
    gate_bias: float = 0.0
    choice_top1: float = 0.50
    choice_temperature: float | None = None
    confirm_accuracy: float | None = None  # None: the gate's accuracy
    confirm_persistence: float = 0.5
    latency: str = "0"  # seconds per stage, or "paper"
    latency_scale: float = 1.0
    timeout_rate: float = 0.0
    error_rate: float = 0.0
    hang_s: float = 120.0
    clock: str = "sim"  # "sim": answer at once, report the latency; "wall": sleep it
    seed: int = 0
    model: str = "simulated-vlm"

    def __post_init__(self) -> None:
        checks = {
            "gate_accuracy": (0.5, 0.999),
            "gate_calibration": (0.0, 100.0),
            "gate_bias": (-20.0, 20.0),
            "choice_top1": (0.25, 1.0),
            "confirm_persistence": (0.0, 1.0),
            "latency_scale": (0.0, 100.0),
            "timeout_rate": (0.0, 1.0),
            "error_rate": (0.0, 1.0),
            "hang_s": (0.0, 3600.0),
        }
        for name, (lo, hi) in checks.items():
            v = getattr(self, name)
            if not lo <= v <= hi:
                raise ValueError(f"--vlm sim: {name} must be in [{lo}, {hi}], got {v!r}")
        if self.confirm_accuracy is not None and not 0.5 <= self.confirm_accuracy <= 0.999:
            raise ValueError(
                f"--vlm sim: confirm_accuracy must be in [0.5, 0.999], got {self.confirm_accuracy!r}"
            )
        if self.choice_temperature is not None and not self.choice_temperature > 0:
            raise ValueError(f"--vlm sim: choice_temperature must be > 0, got {self.choice_temperature!r}")
        if self.latency != "paper":
            try:
                ok = float(self.latency) >= 0
            except ValueError:
                ok = False
            if not ok:
                raise ValueError(f"--vlm sim: latency must be 'paper' or seconds >= 0, got {self.latency!r}")
        if self.clock not in ("sim", "wall"):
            raise ValueError(f"--vlm sim: clock must be sim or wall, got {self.clock!r}")

    @property
    def confirm_acc(self) -> float:
        return self.gate_accuracy if self.confirm_accuracy is None else self.confirm_accuracy

    @classmethod
    def parse(cls, text: str) -> SimVLMParams:
        """``key=value,...`` (e.g. ``gate_accuracy=0.8,latency=paper``; ``quality=strong`` first sets
        a preset). Unknown keys and bad values raise ValueError naming them."""
        known = {f.name: f for f in fields(cls)}
        values: dict[str, Any] = {}
        items = [p.strip() for p in text.split(",") if p.strip()]
        for item in items:
            key, sep, raw = item.partition("=")
            key, raw = key.strip(), raw.strip()
            if not sep or not raw:
                raise ValueError(f"--vlm sim: expected key=value, got {item!r}")
            if key == "quality":
                if raw not in QUALITY:
                    raise ValueError(f"--vlm sim: quality must be one of {', '.join(QUALITY)}, got {raw!r}")
                values = {**QUALITY[raw], **values}
                continue
            if key not in known:
                raise ValueError(f"--vlm sim: unknown parameter {key!r}; known: quality, {', '.join(known)}")
            if key in ("latency", "model", "clock"):
                values[key] = raw
            elif key == "seed":
                values[key] = _number(key, raw, int)
            elif key in ("choice_temperature", "confirm_accuracy"):
                values[key] = None if raw == "none" else _number(key, raw, float)
            else:
                values[key] = _number(key, raw, float)
        return cls(**values)

    def summary(self) -> str:
        t = "fitted" if self.choice_temperature is None else f"T {self.choice_temperature:g}"
        lat = "paper" if self.latency == "paper" else f"{float(self.latency):g} s"
        return (
            f"SIMULATED VLM (gate accuracy {self.gate_accuracy:.2f}, calibration {self.gate_calibration:g}, "
            f"bias {self.gate_bias:g}; choice names the geodesic best of 4 {self.choice_top1:.2f} ({t}); "
            f"stop confirmation accuracy {self.confirm_acc:.2f}, persistence {self.confirm_persistence:g}; "
            f"latency {lat} x{self.latency_scale:g}; timeouts {self.timeout_rate:.2f}, "
            f"errors {self.error_rate:.2f}; {self.clock} clock; seed {self.seed})"
        )


def _number(key: str, raw: str, kind):
    try:
        return kind(raw)
    except ValueError:
        raise ValueError(f"--vlm sim: {key} must be a number, got {raw!r}") from None


# --- ground truth ------------------------------------------------------------------------------


@dataclass(frozen=True)
class SubtaskTruth:
    """What the simulator knows about the current subtask. Never given to the runtime."""

    position: int  # the subtask's place in its episode: the runtime's goal_index
    category: str
    distance: Any  # (x, y) -> geodesic metres to where the subtask succeeds; inf if unreachable
    room: Any = None  # (x, y) -> room name or None
    on_goal: Any = None  # (x, y) -> metres to the nearest goal instance (the confirm stage's truth)
    key: str = ""  # names the subtask (scene, episode, place): seeds the confirm stage's persistent error
    # (pose, x, y) -> whether a goal instance within ON_GOAL_M of (x, y) is in plain sight from the
    # camera at pose; None: distance alone (a harness without the scene's geometry)
    in_sight: Any = None


# --- the model ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Prompt:
    stage: str
    subtask: int | None
    pose: Pose2D | None
    markers: tuple[tuple[str, float, float], ...]
    text: str


def read_prompt(body: dict) -> Prompt:
    """The stage (by its system prompt) and what the header says; ValueError when it is not ours."""
    try:
        messages = body["messages"]
        system = messages[0]["content"]
        user = messages[1]["content"]
    except (KeyError, IndexError, TypeError):
        raise ValueError("expected messages [system, user]") from None
    stage = STAGE_OF_SYSTEM.get(system if isinstance(system, str) else "")
    if stage is None:
        raise ValueError("unknown system prompt: this server answers the AnyGoal chain only")
    text = user if isinstance(user, str) else " ".join(c.get("text", "") for c in user if isinstance(c, dict))
    sub = prompts.SUBTASK_RE.search(text)
    pm = prompts.POSE_RE.search(text)
    pose = None
    if pm:
        x, y, heading = (float(v) for v in pm.groups())
        pose = Pose2D(x, y, math.radians(heading))
    markers = tuple((m[0], float(m[1]), float(m[2])) for m in prompts.MARKER_RE.findall(text))
    return Prompt(stage, int(sub.group(1)) - 1 if sub else None, pose, markers, text)


def request_rng(seed: int, stage: str, text: str) -> np.random.Generator:
    digest = hashlib.sha256(f"{seed}\n{stage}\n{text}".encode()).digest()
    return np.random.default_rng(int.from_bytes(digest[:8], "little"))


def normal_ppf(p: float) -> float:
    """Phi^-1 by bisection on erf (exact enough, no scipy)."""
    lo, hi = -10.0, 10.0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if 0.5 * (1 + math.erf(mid / math.sqrt(2))) < p:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def yes_probability(truth: bool, accuracy: float, noise: float, p: SimVLMParams) -> float:
    """P(Yes) from the latent z = t m + noise (noise ~ N(0, 1)), m = Phi^-1(accuracy)."""
    m = normal_ppf(accuracy)
    z = (m if truth else -m) + noise
    logit = p.gate_calibration * 2.0 * m * z + p.gate_bias
    return 1.0 / (1.0 + math.exp(-max(-50.0, min(50.0, logit))))


def gate_probability(truth: bool, p: SimVLMParams, rng: np.random.Generator) -> float:
    return yes_probability(truth, p.gate_accuracy, float(rng.standard_normal()), p)


CONFIRM_PLACE_M = 1.0  # the confirm stage's persistent error is one draw per cell of this size


def confirm_probability(truth: bool, p: SimVLMParams, place_noise: float, rng: np.random.Generator) -> float:
    """The confirm stage's P(Yes): the same latent model as the gate, with the noise split into a
    part drawn once per place (a look-alike a VLM mistakes from one view it tends to mistake from
    the next: ``confirm_persistence`` of the variance) and a part drawn per call."""
    rho = p.confirm_persistence
    noise = math.sqrt(rho) * place_noise + math.sqrt(1.0 - rho) * float(rng.standard_normal())
    return yes_probability(truth, p.confirm_acc, noise, p)


def place_noise(seed: int, key: str, x: float, y: float) -> float:
    """The persistent N(0, 1) draw of the place (x, y) in subtask ``key``."""
    cell = (math.floor(x / CONFIRM_PLACE_M), math.floor(y / CONFIRM_PLACE_M))
    return float(request_rng(seed, "confirm-place", f"{key}\n{cell}").standard_normal())


def target_top1(top1_at_four: float, k: int) -> float:
    skill = (top1_at_four - 0.25) / 0.75
    return 1.0 / k + skill * (1.0 - 1.0 / k)


def _softmax(x: np.ndarray) -> np.ndarray:
    e = np.exp(x - x.max())
    return e / e.sum()


def utilities(distances: list[float]) -> np.ndarray:
    d = np.array(distances, dtype=np.float64)
    finite = np.isfinite(d)
    if not finite.any():
        return np.zeros(d.size)
    lo, hi = d[finite].min(), d[finite].max()
    d = np.where(finite, d, hi + max(hi - lo, 1.0))  # unreachable: worse than the worst reachable
    spread = d.max() - lo
    return np.zeros(d.size) if spread <= 1e-9 else -(d - lo) / spread


def fit_temperature(u: np.ndarray, best: int, target: float) -> float:
    """T with softmax(u / T)[best] = target (it falls from 1 towards 1/k as T grows)."""
    if u.size < 2 or target <= 1.0 / u.size + 1e-9:
        return math.inf
    us = [float(v) for v in u]
    ub = us[best]

    def share(log_t: float) -> float:
        t = math.exp(log_t)
        return 1.0 / sum(math.exp((v - ub) / t) for v in us)

    lo, hi = math.log(1e-3), math.log(1e3)
    if share(lo) <= target:
        return math.exp(lo)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if share(mid) > target:
            lo = mid
        else:
            hi = mid
    return math.exp(0.5 * (lo + hi))


def choice_beliefs(distances: list[float], p: SimVLMParams, rng: np.random.Generator) -> np.ndarray:
    """Noisy letter logits favouring the geodesically best frontier (see the module docstring)."""
    u = utilities(distances)
    best = best_index(distances)
    if p.choice_temperature is not None:
        temp = p.choice_temperature
    else:
        temp = fit_temperature(u, 0 if best is None else best, target_top1(p.choice_top1, u.size))
    gumbel = -np.log(-np.log(rng.uniform(1e-12, 1.0, u.size)))
    return (np.zeros(u.size) if math.isinf(temp) else u / temp) + gumbel


def completion(model: str, tokens: list[tuple[str, float]], text: str | None, top: int) -> dict:
    """A vLLM-shaped chat completion: ``tokens`` are (token, logprob) alternatives for the first
    generated token, best first; with ``top`` > 0 the first token carries ``top_logprobs``."""
    answer = text if text is not None else tokens[0][0]
    choice: dict[str, Any] = {
        "index": 0,
        "message": {"role": "assistant", "content": answer, "tool_calls": []},
        "logprobs": None,
        "finish_reason": "stop",
        "stop_reason": None,
    }
    if top > 0 and tokens:
        alts = [
            {"token": t, "logprob": lp, "bytes": list(t.encode())}
            for t, lp in sorted(tokens, key=lambda a: -a[1])[:top]
        ]
        first = {"token": tokens[0][0], "logprob": tokens[0][1], "bytes": list(tokens[0][0].encode())}
        choice["logprobs"] = {"content": [{**first, "top_logprobs": alts}]}
    n_out = max(1, len(answer.split()))
    return {
        "id": "chatcmpl-sim",
        "object": "chat.completion",
        "created": 0,
        "model": model,
        "choices": [choice],
        "usage": {"prompt_tokens": 0, "completion_tokens": n_out, "total_tokens": n_out},
    }


def _with_fillers(tokens: list[tuple[str, float]], rng: np.random.Generator) -> list[tuple[str, float]]:
    rest = 1.0 - LETTER_MASS
    w = rng.dirichlet(np.ones(len(FILLERS)))
    return tokens + [(f, math.log(rest * float(x) + 1e-12)) for f, x in zip(FILLERS, w, strict=True)]


class SimModel:
    """The answers, as a pure function of (params, truth, prompt); the server adds transport."""

    def __init__(self, params: SimVLMParams):
        self.p = params
        self.stats: Counter[str] = Counter()
        self._lock = threading.Lock()

    def _count(self, *keys: str) -> None:
        with self._lock:
            self.stats.update(keys)

    def answer(self, prompt: Prompt, truth: SubtaskTruth | None, top: int, rng) -> dict:
        grounded = truth is not None and prompt.pose is not None and bool(prompt.markers)
        st = prompt.stage
        self._count(f"{st}:requests", f"{st}:{'grounded' if grounded else 'ungrounded'}")
        if st == "caption":
            room = truth.room(prompt.pose.x, prompt.pose.y) if grounded and truth.room else None
            text = f"Simulated view{' of the ' + room if room else ''}. The target is not clearly visible."
            return completion(self.p.model, [(text.split()[0], -0.01)], text, 0)
        if st == "frontier":
            p_yes = 0.8
            return completion(self.p.model, self._yes_no(p_yes, rng), None, top)
        xy = [(x, y) for _, x, y in prompt.markers]
        if st == "confirm":
            if grounded and truth.on_goal is not None:
                x, y = xy[0]
                on = landed_on_goal(truth.on_goal(x, y))
                if on and truth.in_sight is not None:
                    on = bool(truth.in_sight(prompt.pose, x, y))
                    self._count(f"confirm:out_of_sight_{not on}")
                pr = confirm_probability(on, self.p, place_noise(self.p.seed, truth.key, x, y), rng)
                self._count(f"confirm:truth_{on}", f"confirm:right_{(pr >= 0.5) == on}")
            else:
                pr = 0.5
            return completion(self.p.model, self._yes_no(pr, rng), None, top)
        dist = [truth.distance(x, y) for x, y in xy] if grounded else []
        if st == "gate":
            if grounded:
                judged = facing(prompt.pose, xy)
                towards = leads_towards(dist[judged], truth.distance(prompt.pose.x, prompt.pose.y))
                pr = gate_probability(towards, self.p, rng)
                self._count(f"gate:truth_{towards}", f"gate:right_{(pr >= 0.5) == towards}")
            else:
                pr = 0.5
            return completion(self.p.model, self._yes_no(pr, rng), None, top)
        # select
        letters = [m[0] for m in prompt.markers] or ["A"]
        if grounded:
            logits = choice_beliefs(dist, self.p, rng)
            best = best_index(dist)
            self._count(f"select:k{len(dist)}", f"select:k{len(dist)}_best_{int(np.argmax(logits)) == best}")
        else:
            logits = rng.gumbel(size=len(letters))
        probs = _softmax(logits)
        order = np.argsort(-probs, kind="stable")
        tokens = [(letters[i], math.log(LETTER_MASS * float(probs[i]) + 1e-300)) for i in order]
        return completion(self.p.model, _with_fillers(tokens, rng), None, top)

    def _yes_no(self, p_yes: float, rng) -> list[tuple[str, float]]:
        p_yes = min(max(p_yes, 1e-6), 1 - 1e-6)
        pair = [("Yes", math.log(LETTER_MASS * p_yes)), ("No", math.log(LETTER_MASS * (1 - p_yes)))]
        pair.sort(key=lambda t: -t[1])
        return _with_fillers(pair, rng)

    def latency(self, stage: str, rng) -> float:
        if self.p.latency == "paper":
            median, p90 = PAPER_LATENCY[stage]
            sigma = math.log(p90 / median) / 1.2815515655446004
            return self.p.latency_scale * median * math.exp(sigma * float(rng.standard_normal()))
        return self.p.latency_scale * float(self.p.latency)


# --- the server --------------------------------------------------------------------------------


class _Server(ThreadingHTTPServer):
    daemon_threads = True

    def handle_error(self, request, client_address) -> None:
        """A client that gave up at its deadline resets the connection: that is the protocol, not
        an error worth a traceback. Anything else is logged."""
        exc = sys.exc_info()[1]
        if not isinstance(exc, (ConnectionError, TimeoutError)):
            log.exception("simulated VLM: request from %s failed", client_address)


class SimVLM:
    """The simulated VLM as an endpoint the harness opens, feeds and closes."""

    kind = "sim"

    def __init__(self, params: SimVLMParams | None = None):
        self.params = params or SimVLMParams()
        self.model = SimModel(self.params)
        self._truth: SubtaskTruth | None = None
        self._lock = threading.Lock()
        self._closing = threading.Event()
        self._server: ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None
        self.url = ""

    # --- the endpoint interface the harness uses -----------------------------------------------

    def start(self) -> SimVLM:
        owner = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, *args):  # the harness prints progress; per-request lines are noise
                pass

            def do_GET(self):
                if self.path.rstrip("/") == "/v1/models":
                    owner._send(self, 200, {"object": "list", "data": [{"id": owner.params.model}]})
                elif self.path == "/health":
                    owner._send(self, 200, {})
                else:
                    owner._error(self, 404, f"no route {self.path}")

            def do_POST(self):
                owner._handle(self)

        self._server = _Server(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self._server.server_address[1]}"
        self._thread = threading.Thread(target=self._server.serve_forever, name="sim-vlm", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._closing.set()  # releases requests held to simulate timeouts
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._server = None

    def __enter__(self) -> SimVLM:
        return self.start() if self._server is None else self

    def __exit__(self, *exc) -> None:
        self.close()

    def configure(self, cfg: EdgeConfig) -> EdgeConfig:
        """The runtime's config pointed at this server (everything else as the profile says)."""
        clock = "simulated" if self.params.clock == "sim" else "wall"
        return dataclasses.replace(
            cfg,
            vlm=dataclasses.replace(
                cfg.vlm, enabled=True, base_url=self.url, model=self.params.model, latency_clock=clock
            ),
        )

    def begin_subtask(self, truth: SubtaskTruth) -> None:
        with self._lock:
            self._truth = truth

    def describe(self) -> dict:
        return {
            "name": "SIMULATED VLM",
            "summary": self.params.summary(),
            "params": dataclasses.asdict(self.params),
        }

    def stats(self) -> dict:
        s = dict(self.model.stats)
        gate_n = s.get("gate:right_True", 0) + s.get("gate:right_False", 0)
        out: dict[str, Any] = {"counts": dict(sorted(s.items()))}
        out["gate_right_share"] = s.get("gate:right_True", 0) / gate_n if gate_n else None
        k4 = s.get("select:k4_best_True", 0) + s.get("select:k4_best_False", 0)
        out["choice_best_share_k4"] = s.get("select:k4_best_True", 0) / k4 if k4 else None
        cn = s.get("confirm:right_True", 0) + s.get("confirm:right_False", 0)
        out["confirm_right_share"] = s.get("confirm:right_True", 0) / cn if cn else None
        return out

    # --- HTTP ----------------------------------------------------------------------------------

    def _handle(self, h: BaseHTTPRequestHandler) -> None:
        if h.path.rstrip("/") != "/v1/chat/completions":
            return self._error(h, 404, f"no route {h.path}")
        try:
            n = int(h.headers.get("Content-Length", "0"))
        except ValueError:
            n = -1
        if not 0 < n <= MAX_BODY:
            return self._error(h, 400, "Content-Length missing or too large")
        try:
            body = json.loads(h.rfile.read(n))
            prompt = read_prompt(body)
        except (ValueError, UnicodeDecodeError) as exc:
            return self._error(h, 400, str(exc))
        with self._lock:
            truth = self._truth
        if truth is not None and prompt.subtask is not None and prompt.subtask != truth.position:
            truth = None  # a request from another subtask (a late one): answer it ungrounded
        rng = request_rng(self.params.seed, prompt.stage, prompt.text)
        fault = float(rng.uniform())
        delay = self.model.latency(prompt.stage, rng)
        top = int(body.get("top_logprobs") or 0) if body.get("logprobs") else 0
        answer = self.model.answer(prompt, truth, top, rng)
        if self.params.clock == "sim":
            held = fault < self.params.timeout_rate
            if held:
                self.model._count(f"{prompt.stage}:held")
            elif fault < self.params.timeout_rate + self.params.error_rate:
                self.model._count(f"{prompt.stage}:error")
                return self._error(h, 500, "simulated server error", "InternalServerError")
            self._send(h, 200, {**answer, "simulated_latency_s": self.params.hang_s if held else delay})
            return None
        if fault < self.params.timeout_rate:
            self.model._count(f"{prompt.stage}:held")
            self._closing.wait(self.params.hang_s)
            h.close_connection = True
            return None
        if delay > 0 and self._closing.wait(delay):
            return None
        if fault < self.params.timeout_rate + self.params.error_rate:
            self.model._count(f"{prompt.stage}:error")
            return self._error(h, 500, "simulated server error", "InternalServerError")
        self._send(h, 200, answer)
        return None

    @staticmethod
    def _send(h: BaseHTTPRequestHandler, status: int, doc: dict) -> None:
        payload = json.dumps(doc).encode()
        try:
            h.send_response(status)
            h.send_header("Content-Type", "application/json")
            h.send_header("Content-Length", str(len(payload)))
            h.end_headers()
            h.wfile.write(payload)
        except OSError:  # the client gave up (its deadline): nothing to answer
            h.close_connection = True

    def _error(self, h, status: int, message: str, kind: str = "BadRequestError") -> None:
        self._send(h, status, {"object": "error", "message": message, "type": kind, "code": status})


class RemoteVLM:
    """A real server given by URL: the harness only points the runtime at it."""

    kind = "remote"

    def __init__(self, url: str):
        self.url = url.rstrip("/")

    def configure(self, cfg: EdgeConfig) -> EdgeConfig:
        return dataclasses.replace(cfg, vlm=dataclasses.replace(cfg.vlm, enabled=True, base_url=self.url))

    def begin_subtask(self, truth: SubtaskTruth) -> None:
        pass

    def describe(self) -> dict:
        return {"name": "REMOTE VLM", "summary": f"REMOTE VLM at {self.url}", "params": {"url": self.url}}

    def stats(self) -> dict | None:
        return None

    def close(self) -> None:
        pass


def open_vlm(spec: str) -> SimVLM | RemoteVLM:
    """``sim[:key=value,...]`` starts the simulated VLM on an ephemeral 127.0.0.1 port; an
    ``http(s)://`` URL uses a real server."""
    if spec == "sim" or spec.startswith("sim:"):
        return SimVLM(SimVLMParams.parse(spec[4:])).start()
    if spec.startswith(("http://", "https://")):
        return RemoteVLM(spec)
    raise ValueError(f"--vlm: expected 'sim[:key=value,...]' or an http(s):// URL, got {spec!r}")
