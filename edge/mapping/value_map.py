"""The 2D Gaussian Bayesian Value Map (paper Eq. 1): per-cell (mu, var), never reset between goals.

Readings of the paper where it is ambiguous (all configurable, see ``BVMConfig``):

* ``var_obs = 1 - cone_conf(p)`` with cone_conf the cos^2 fall-off from the optical axis to the
  FOV edge, limited to the depth-bounded visible cells. The appendix's "min confidence 0.25
  (lower sigma^2 bound)" is taken literally as a floor on var_obs: no single observation is
  treated as more certain than sigma^2 = 0.25. Without it var_obs reaches 0 on the optical axis,
  Eq. 1 then copies the observation and every later observation is ignored (a lock-in).
* "Update radius 10 px" is the neighbourhood of a projected goal detection that receives the
  detection as an observation (the paper's belief is over a cell "containing, or in the
  immediate spatial neighbourhood of, the goal").
* Multi-agent fusion: ``fuse`` is Eq. 1 element-wise. Fusing whole agent maps with it would count
  the shared prior once per agent (an unobserved cell would come out with var0 / 2), so
  ``fuse_posteriors`` divides the common prior out: the same closed-form Gaussian product of the
  agents' observations, which for one observation per agent is exactly Eq. 1.
"""

from __future__ import annotations

import numpy as np

from edge.config.schema import BVMConfig
from edge.geometry.grid import GridSpec


def fuse(mu_a, var_a, mu_b, var_b) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 1: precision-weighted product of two Gaussians, element-wise."""
    mu_a, var_a, mu_b, var_b = (np.asarray(v, dtype=np.float64) for v in (mu_a, var_a, mu_b, var_b))
    denom = var_a + var_b
    mu = (var_b * mu_a + var_a * mu_b) / denom
    var = (var_a * var_b) / denom
    return mu, var


def ucb(mu, var, beta: float) -> np.ndarray:
    """Eq. 2: mu + beta * sqrt(var)."""
    return np.asarray(mu, dtype=np.float64) + beta * np.sqrt(np.asarray(var, dtype=np.float64))


def observation_variance(cone_conf, min_var: float) -> np.ndarray:
    """var_obs = 1 - cone_conf, floored at ``min_var`` and at most 1."""
    return np.clip(1.0 - np.asarray(cone_conf, dtype=np.float64), min_var, 1.0)


def fuse_posteriors(maps: list[tuple[np.ndarray, np.ndarray]], mu0: float, var0: float):
    """Combine agents' posteriors that share the prior (mu0, var0), counting the prior once.

    In information form each agent contributes (1/var_i - 1/var0) precision and
    (mu_i/var_i - mu0/var0) precision-weighted mean; the sum is commutative and associative.
    """
    if not maps:
        raise ValueError("fuse_posteriors needs at least one map")
    prec = np.full(np.shape(maps[0][0]), 1.0 / var0)
    info = np.full(np.shape(maps[0][0]), mu0 / var0)
    for mu, var in maps:
        var = np.asarray(var, dtype=np.float64)
        prec += 1.0 / var - 1.0 / var0
        info += np.asarray(mu, dtype=np.float64) / var - mu0 / var0
    var = 1.0 / prec
    return info * var, var


class ValueMap:
    """Per-cell Gaussian belief that the cell holds (or neighbours) the goal."""

    def __init__(self, grid: GridSpec, cfg: BVMConfig):
        self.grid = grid
        self.cfg = cfg
        self.mu = np.full(grid.shape, cfg.mu0, dtype=np.float32)
        self.var = np.full(grid.shape, cfg.var0, dtype=np.float32)

    def observe(self, window: tuple[int, int, int, int], mask: np.ndarray, mu_obs, var_obs) -> None:
        """Fuse one observation into the cells of ``grid[window]`` selected by ``mask``.

        ``mu_obs`` and ``var_obs`` are scalars or window-shaped arrays.
        """
        r0, r1, c0, c1 = window
        if r1 <= r0 or c1 <= c0 or not mask.any():
            return
        mu_w = self.mu[r0:r1, c0:c1]
        var_w = self.var[r0:r1, c0:c1]
        m = mu_w[mask]
        v = var_w[mask]
        mo = mu_obs[mask] if np.ndim(mu_obs) else np.float32(mu_obs)
        vo = var_obs[mask] if np.ndim(var_obs) else np.float32(var_obs)
        denom = v + vo
        mu_w[mask] = (vo * m + v * mo) / denom
        var_w[mask] = (v * vo) / denom

    def ucb(self, beta: float | None = None) -> np.ndarray:
        return ucb(self.mu, self.var, self.cfg.beta if beta is None else beta)


def fuse_value_maps(maps: list[ValueMap]) -> ValueMap:
    """The swarm posterior from agent-local maps (see ``fuse_posteriors``)."""
    first = maps[0]
    for m in maps[1:]:
        if m.grid != first.grid:
            raise ValueError(f"cannot fuse value maps of different geometry: {first.grid} vs {m.grid}")
    mu, var = fuse_posteriors([(m.mu, m.var) for m in maps], first.cfg.mu0, first.cfg.var0)
    out = ValueMap(first.grid, first.cfg)
    out.mu[...] = mu
    out.var[...] = var
    return out
