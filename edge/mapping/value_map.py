"""The 2D Gaussian Bayesian Value Map (paper Eq. 1): per-cell (mu, var), never reset between goals.

Readings of the paper where it is ambiguous (all configurable, see ``BVMConfig``):

* ``var_obs = 1 - cone_conf(p)`` with cone_conf the cos^2 fall-off from the optical axis to the
  FOV edge, limited to the depth-bounded visible cells. The appendix's "min confidence 0.25
  (lower sigma^2 bound)" is taken literally as a floor on var_obs: no single observation is
  treated as more certain than sigma^2 = 0.25. Without it var_obs reaches 0 on the optical axis,
  Eq. 1 then copies the observation and every later observation is ignored (a lock-in).
* "Update radius 10 px" is the neighbourhood of a projected goal detection that receives the
  detection as an observation: the cells within 10 cells (Euclidean) of a detection cell (the
  paper's belief is over a cell "containing, or in the immediate spatial neighbourhood of, the
  goal").
* Multi-agent fusion: ``fuse`` is Eq. 1 element-wise. Fusing whole agent maps with it would count
  the shared prior once per agent (an unobserved cell would come out with var0 / 2), so
  ``fuse_posteriors`` divides the common prior out: the same closed-form Gaussian product of the
  agents' observations, which for one observation per agent is exactly Eq. 1.
"""

from __future__ import annotations

import numpy as np

from edge.config.schema import BVMConfig
from edge.geometry.grid import GridSpec
from edge.mapping.frame import MapGeometry
from edge.mapping.tiles import Clock, Layer, Rect, TileStore, union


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


def value_layers(cfg: BVMConfig) -> dict[str, Layer]:
    """The value map's tile layers; an absent tile is the prior (mu0, var0)."""
    return {"mu": Layer(np.float32, cfg.mu0), "var": Layer(np.float32, cfg.var0)}


class ValueMap:
    """Per-cell Gaussian belief that the cell holds (or neighbours) the goal, in tiles: a cell no
    view has reached is the prior and is not stored."""

    def __init__(self, geometry: MapGeometry, cfg: BVMConfig, clock: Clock | None = None):
        self.geometry = geometry
        self.cfg = cfg
        self.store = TileStore(geometry.tile, value_layers(cfg), geometry.limit, clock)

    def observe(self, window: Rect, mask: np.ndarray, mu_obs, var_obs) -> None:
        """Fuse one observation into the cells of lattice ``window`` selected by ``mask``.

        ``mu_obs`` and ``var_obs`` are scalars or window-shaped arrays.
        """
        self.observe_many([(window, mask, mu_obs, var_obs)])

    def observe_many(self, observations: list[tuple[Rect, np.ndarray, object, object]]) -> None:
        """Fuse several observations in order (each as ``observe``), reading and writing the tiles once."""
        obs = [o for o in observations if o[0][1] > o[0][0] and o[0][3] > o[0][2] and o[1].any()]
        if not obs:
            return
        rect = obs[0][0]
        for o in obs[1:]:
            rect = union(rect, o[0])
        r0, _, c0, _ = rect
        w = self.store.read(rect)
        changed = np.zeros(w["mu"].shape, dtype=bool)
        for (wr0, wr1, wc0, wc1), mask, mu_obs, var_obs in obs:
            sl = (slice(wr0 - r0, wr1 - r0), slice(wc0 - c0, wc1 - c0))
            m, v = w["mu"][sl], w["var"][sl]
            denom = v + var_obs
            new_mu = (var_obs * m + v * mu_obs) / denom
            new_var = (v * var_obs) / denom
            np.copyto(m, new_mu, where=mask, casting="unsafe")
            np.copyto(v, new_var, where=mask, casting="unsafe")
            changed[sl] |= mask
        self.store.write(rect, w, changed)

    def window(self, rect: Rect) -> tuple[np.ndarray, np.ndarray]:
        """Dense (mu, var) over a lattice rect."""
        w = self.store.read(rect)
        return w["mu"], w["var"]

    def dense(self, grid: GridSpec) -> tuple[np.ndarray, np.ndarray]:
        return self.window(grid.bounds)

    def ucb(self, rect: Rect, beta: float | None = None) -> np.ndarray:
        mu, var = self.window(rect)
        return ucb(mu, var, self.cfg.beta if beta is None else beta)


def fuse_value_maps(maps: list[ValueMap], rect: Rect) -> tuple[np.ndarray, np.ndarray]:
    """The swarm posterior (mu, var) over a lattice rect from agent-local maps (see ``fuse_posteriors``)."""
    first = maps[0]
    for m in maps[1:]:
        if m.geometry.lattice != first.geometry.lattice:
            a, b = first.geometry.lattice, m.geometry.lattice
            raise ValueError(f"cannot fuse value maps of different geometry: {a} vs {b}")
    return fuse_posteriors([m.window(rect) for m in maps], first.cfg.mu0, first.cfg.var0)
