"""The decision layer: frontiers, UCB ⊕ judge scoring, decentralized allocation, FMM planning, DistGate."""

from edge.decision.actions import Action
from edge.decision.agent import Agent, Observation, StepResult
from edge.decision.goals import Goal

__all__ = ["Action", "Agent", "Goal", "Observation", "StepResult"]
