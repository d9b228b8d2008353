"""AnyGoal Edge: the on-robot AnyGoal navigation runtime."""

__version__ = "0.1.0"
