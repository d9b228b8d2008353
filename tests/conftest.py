from __future__ import annotations

import numpy as np
import pytest
from hypothesis import settings

# No per-example deadline: speed is measured by the benchmarks under bench/, and a deadline is a
# timed assertion that fails on a loaded 2-core CI machine (or inside mutmut's copy), not a bug.
settings.register_profile("anygoal", deadline=None)
settings.load_profile("anygoal")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)
