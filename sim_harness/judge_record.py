"""The judge's answers as data: recorded beside each step, and played back for a parity replay.

``LoggedJudge`` wraps the live judge and keeps, per step, one record per decision it was asked:
the decision id, how many frontiers it judged, the answer (per-frontier probabilities, the gate,
its source) or None, and the status and detail the agent copies into its trace. ``ReplayJudge``
answers a replayed decision with the recorded answer of the same decision id, so a run that used a
VLM replays identically without one; a decision that asks for an answer nobody recorded, or a
recorded answer nobody asks for, is a parity failure. A late answer (``vlm.late_answers: apply``)
is recorded at the step it was handed to the agent (``"late": true``, the decision it answers, its
status and the answer or None), and the replay hands it over at that same step.
"""

from __future__ import annotations

from typing import Any

from edge.decision.judge import (
    FrontierJudge,
    JudgeAnswer,
    JudgeRequest,
    LateAnswer,
    answer_from_json,
    answer_to_json,
)


def _answer_json(answer: JudgeAnswer | None) -> dict | None:
    return None if answer is None else answer_to_json(answer)


def answer_record(request: JudgeRequest, answer: JudgeAnswer | None, status: str, detail: Any) -> dict:
    return {
        "decision": request.decision_id,
        "n_frontiers": len(request.frontiers),
        "status": status,
        "detail": detail,
        "answer": _answer_json(answer),
    }


def late_record(late: LateAnswer) -> dict:
    n = None if late.answer is None else len(late.answer.p_vlm)
    return {
        "decision": late.decision_id,
        "late": True,
        "n_frontiers": n,
        "status": late.status,
        "detail": late.detail,
        "answer": _answer_json(late.answer),
    }


def _answer_of(decision: int, a: dict | None) -> JudgeAnswer | None:
    return None if a is None else answer_from_json(decision, a)


class LoggedJudge:
    """A FrontierJudge that remembers what it answered since the last ``take()``."""

    def __init__(self, inner: FrontierJudge):
        self.inner = inner
        self.name = getattr(inner, "name", "judge")
        self.records: list[dict] = []

    @property
    def last_status(self) -> str:
        return self.inner.last_status

    @property
    def last_detail(self) -> Any:
        return getattr(self.inner, "last_detail", None)

    def judge(self, request: JudgeRequest) -> JudgeAnswer | None:
        answer = self.inner.judge(request)
        self.records.append(answer_record(request, answer, self.last_status, self.last_detail))
        return answer

    def late_answer(self, now: float) -> LateAnswer | None:
        poll = getattr(self.inner, "late_answer", None)
        late = None if poll is None else poll(now)
        if late is not None:
            self.records.append(late_record(late))
        return late

    def take(self) -> list[dict]:
        out, self.records = self.records, []
        return out

    def close(self) -> None:
        close = getattr(self.inner, "close", None)
        if close is not None:
            close()


class ReplayJudge:
    """Answers from a recording, by decision id; ``problems`` lists every mismatch seen."""

    name = "replay"

    def __init__(self, agent: int):
        self.agent = agent
        self.pending: dict[int, dict] = {}
        self.pending_late: list[dict] = []
        self.problems: list[str] = []
        self.last_status = "idle"
        self.last_detail: Any = None
        self.where = "start"

    def expect(self, records: list[dict], where: str) -> None:
        """The answers recorded for the coming step; any earlier one still pending was never asked."""
        for dec in sorted(self.pending):
            self.problems.append(
                f"{self.where}: agent {self.agent} decision {dec} was recorded but never asked"
            )
        for r in self.pending_late:
            self.problems.append(
                f"{self.where}: agent {self.agent} late answer to decision {r['decision']} was recorded "
                "but never handed over"
            )
        self.pending = {int(r["decision"]): r for r in records if not r.get("late")}
        self.pending_late = [r for r in records if r.get("late")]
        self.where = where

    def late_answer(self, now: float) -> LateAnswer | None:
        """The late answer recorded at this step (the agent polls once per step)."""
        if not self.pending_late:
            return None
        rec = self.pending_late.pop(0)
        self.last_status, self.last_detail = f"late_{rec['status']}", rec["detail"]
        return LateAnswer(
            int(rec["decision"]),
            _answer_of(int(rec["decision"]), rec["answer"]),
            rec["status"],
            rec["detail"],
        )

    def judge(self, request: JudgeRequest) -> JudgeAnswer | None:
        rec = self.pending.pop(request.decision_id, None)
        if rec is None:
            self.problems.append(
                f"{self.where}: agent {self.agent} decision {request.decision_id} asked the judge; "
                "the recording has no answer for it"
            )
            self.last_status, self.last_detail = "no_recorded_answer", None
            return None
        if rec["n_frontiers"] != len(request.frontiers):
            self.problems.append(
                f"{self.where}: agent {self.agent} decision {request.decision_id} judged "
                f"{len(request.frontiers)} frontiers, the recording {rec['n_frontiers']}"
            )
            # An answer to another question (the replay diverged): no answer, as the runtime's
            # replay judge does, rather than one that cannot fit this decision's frontiers.
            self.last_status, self.last_detail = "replay_mismatch", None
            return None
        self.last_status, self.last_detail = rec["status"], rec["detail"]
        return _answer_of(request.decision_id, rec["answer"])

    def drain(self) -> list[str]:
        """Mismatches seen since the last call (after the step's pending answers are checked)."""
        out, self.problems = self.problems, []
        return out
