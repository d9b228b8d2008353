"""Perception: (RGB, depth, goal) -> what the mapping layer consumes. See ``interface.py``."""

from edge.perception.interface import Perception, PerceptionInput, PerceptionOutput

__all__ = ["Perception", "PerceptionInput", "PerceptionOutput"]
