"""The judge's answers as data: recorded beside each step, and played back for a parity replay.

``LoggedJudge`` wraps the live judge and keeps, per step, one record per decision it was asked:
the decision id, how many frontiers it judged, the answer (per-frontier probabilities, the gate,
its source) or None, and the status and detail the agent copies into its trace. ``ReplayJudge``
answers a replayed decision with the recorded answer of the same decision id, so a run that used a
VLM replays identically without one; a decision that asks for an answer nobody recorded, or a
recorded answer nobody asks for, is a parity failure.
"""

from __future__ import annotations

from typing import Any

from edge.decision.judge import FrontierJudge, JudgeAnswer, JudgeRequest


def answer_record(request: JudgeRequest, answer: JudgeAnswer | None, status: str, detail: Any) -> dict:
    return {
        "decision": request.decision_id,
        "n_frontiers": len(request.frontiers),
        "status": status,
        "detail": detail,
        "answer": None
        if answer is None
        else {"p_vlm": list(answer.p_vlm), "gate": answer.gate, "source": answer.source},
    }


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
        self.pending = {int(r["decision"]): r for r in records}
        self.where = where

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
        self.last_status, self.last_detail = rec["status"], rec["detail"]
        a = rec["answer"]
        if a is None:
            return None
        return JudgeAnswer(request.decision_id, tuple(a["p_vlm"]), a["gate"], a["source"])

    def drain(self) -> list[str]:
        """Mismatches seen since the last call (after the step's pending answers are checked)."""
        out, self.problems = self.problems, []
        return out
