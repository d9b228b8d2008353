"""Synthetic worlds and pictures for the demo and the tests (not used by the robot)."""
