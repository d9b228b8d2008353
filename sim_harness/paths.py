"""Where the bundled data lies: the default episodes and scenes of every run (the harness's, ``edge
run --source sim``'s, the benchmarks' and the tests'). Imports nothing of the harness."""

from __future__ import annotations

from pathlib import Path

DATA = Path(__file__).parent / "data"
BUNDLED_EPISODES = DATA / "episodes" / "bundled" / "bundled.json.gz"
BUNDLED_SCENES = DATA / "scenes"
