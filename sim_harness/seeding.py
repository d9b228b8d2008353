"""Seeds that are the same in every process: a keyed digest, never Python's salted ``hash()``.

``hash()`` of a ``str`` changes with ``PYTHONHASHSEED`` from one interpreter to the next, so a seed
built from it makes two runs of the same configuration disagree. Every random stream in the
harness is derived here from the run seed and names (scene, episode, object, purpose).
"""

from __future__ import annotations

import hashlib

import numpy as np


def stable_seed(*parts: object) -> int:
    """A 63-bit seed from the parts' ``repr``s: equal parts give equal seeds in any process."""
    h = hashlib.blake2b("\x1f".join(repr(p) for p in parts).encode(), digest_size=8)
    return int.from_bytes(h.digest(), "little") >> 1


def stable_rng(*parts: object) -> np.random.Generator:
    return np.random.default_rng(stable_seed(*parts))
