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


@pytest.fixture(scope="session")
def parity_recording(tmp_path_factory):
    """The parity recording of tests/recording_helpers.py, written once; a test that edits one
    takes ``recording_copy``."""
    from recording_helpers import record

    return record(tmp_path_factory.mktemp("rec") / "recording")


@pytest.fixture
def recording_copy(parity_recording, tmp_path):
    import shutil

    dst = tmp_path / "rec"
    shutil.copytree(parity_recording, dst)
    return dst
