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
from edge.decision.shared_map import SharedMap


class Team:
    def __init__(self, cfg: EdgeConfig, n_agents: int):
        if not 1 <= n_agents <= 8:
            raise ValueError(f"agents must be between 1 and 8, got {n_agents}")
        judges = [None] * n_agents
        if cfg.vlm.enabled:  # each agent asks the remote judge itself (no shared controller)
            from edge.vlm.judge import VLMJudge

            judges = [VLMJudge(cfg, seed=i) for i in range(n_agents)]
        self.agents = [Agent(cfg, i, judge=judges[i]) for i in range(n_agents)]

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
        return results
