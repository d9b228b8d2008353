"""Judge wrappers for the runtime: record every frontier decision's VLM answer (for MCAP and
replay), and hand recorded answers back in a replay so its actions equal the recorded ones."""

from __future__ import annotations

from collections.abc import Callable, Iterable

from edge.decision.judge import FrontierJudge, JudgeAnswer, JudgeRequest, LateAnswer
from edge.runtime.interfaces import VLMAnswerRecord


def _key(stamp: float) -> int:
    return round(stamp * 1e9)  # stamps travel as integer nanoseconds


class RecordingJudge:
    """Wraps a live judge; ``on_record`` gets one VLMAnswerRecord per decision (from the core
    thread: the runtime posts it to the loop)."""

    name = "recording"

    def __init__(
        self,
        inner: FrontierJudge,
        on_record: Callable[[VLMAnswerRecord], None],
        stamp: Callable[[], float],
    ):
        self.inner = inner
        self.on_record = on_record
        self.stamp = stamp  # the stamp of the frame being decided on

    @property
    def last_status(self) -> str:
        return self.inner.last_status

    @property
    def last_detail(self):
        return getattr(self.inner, "last_detail", None)

    def judge(self, request: JudgeRequest) -> JudgeAnswer | None:
        answer = self.inner.judge(request)
        status = "ok" if answer is not None else self.last_status
        self.on_record(VLMAnswerRecord(request.decision_id, self.stamp(), answer, status, self.last_detail))
        return answer

    def late_answer(self, now: float) -> LateAnswer | None:
        poll = getattr(self.inner, "late_answer", None)
        late = None if poll is None else poll(now)
        if late is not None:
            rec = VLMAnswerRecord(late.decision_id, now, late.answer, late.status, late.detail, late=True)
            self.on_record(rec)
        return late

    def close(self) -> None:
        close = getattr(self.inner, "close", None)
        if close is not None:
            close()


class ReplayJudge:
    """Answers each decision with the recorded answer of the same decision id (a recorded
    "no answer" stays no answer, with its recorded status; an answer for a different number of
    frontiers, once the replay has diverged, is no answer: ``replay_mismatch``)."""

    name = "replay"

    def __init__(self, records: Iterable[VLMAnswerRecord]):
        records = list(records)
        self.records = {r.decision_id: r for r in records if not r.late}
        # Late answers, by the stamp of the frame they were handed over at.
        self.late = {_key(r.stamp): r for r in records if r.late}
        self.last_status = "no_answer"
        self.last_detail = None

    def late_answer(self, now: float) -> LateAnswer | None:
        rec = self.late.pop(_key(now), None)
        if rec is None:
            return None
        self.last_status, self.last_detail = f"late_{rec.status}", rec.detail
        return LateAnswer(rec.decision_id, rec.answer, rec.status, rec.detail)

    def judge(self, request: JudgeRequest) -> JudgeAnswer | None:
        rec = self.records.get(request.decision_id)
        if rec is None:
            self.last_status, self.last_detail = "replay_missing", None
            return None
        if rec.answer is not None and len(rec.answer.p_vlm) != len(request.frontiers):
            # The replay has left the recorded run (a recorded answer to another question): no
            # answer, and the actions that follow show where it went.
            self.last_status, self.last_detail = "replay_mismatch", None
            return None
        self.last_status, self.last_detail = rec.status, rec.detail
        return rec.answer
