"""One simulation step of a team of agents on the same runtime code the robot runs.

Agents observe in a fixed order, the shared map is the fusion of their maps, then each decides
in the same order with the targets its predecessors just announced (sequential greedy). The
runner feeds this from a simulator; the parity replay feeds it from a recording; both must get
the same actions and traces.
"""

from __future__ import annotations

from edge.config.schema import EdgeConfig
from edge.decision.agent import Agent, Observation, StepResult
from edge.decision.goals import Goal
from edge.decision.judge import FrontierJudge
from edge.decision.shared_map import SharedMap
from sim_harness.judge_record import LoggedJudge


class Team:
    def __init__(self, cfg: EdgeConfig, n_agents: int, judges: list[FrontierJudge] | None = None):
        """``judges``: one per agent (a replay passes recorded answers); by default each agent
        asks the remote VLM itself when ``vlm.enabled`` (no shared controller), and what it
        answered is kept per step (``judged``) for recordings and logs."""
        if not 1 <= n_agents <= 8:
            raise ValueError(f"agents must be between 1 and 8, got {n_agents}")
        if judges is None and cfg.vlm.enabled:
            from edge.vlm.judge import VLMJudge

            judges = [LoggedJudge(VLMJudge(cfg, seed=i)) for i in range(n_agents)]
        if judges is not None and len(judges) != n_agents:
            raise ValueError(f"Team: {len(judges)} judges for {n_agents} agents")
        self.judges = judges or [None] * n_agents
        self.agents = [Agent(cfg, i, judge=self.judges[i]) for i in range(n_agents)]
        self.judged: list[list[dict]] = [[] for _ in range(n_agents)]

    def start_goal(self, goal: Goal, stamp: float, max_steps: int) -> None:
        for a in self.agents:
            a.start_goal(goal, stamp, max_steps=max_steps)

    def step(self, observations: list[Observation]) -> list[StepResult]:
        for agent, obs in zip(self.agents, observations, strict=True):
            agent.observe(obs)
        shared = SharedMap.from_mappers([a.mapper for a in self.agents])
        results: list[StepResult] = []
        targets: list[tuple[int, int]] = []
        for agent, obs in zip(self.agents, observations, strict=True):
            res = agent.decide(obs, shared, [t for t in targets if t is not None])
            results.append(res)
            targets.append(res.target)
        self.judged = [j.take() if isinstance(j, LoggedJudge) else [] for j in self.judges]
        return results

    def close(self) -> None:
        """Stop the judges' worker threads (an answer still in flight is dropped)."""
        for j in self.judges:
            close = getattr(j, "close", None)
            if close is not None:
                close()
