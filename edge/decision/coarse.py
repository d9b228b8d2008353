"""Coarse guidance for far goals: distances over the whole explored area on blocks of cells.

The planner marches at full resolution only inside a local window around the agent; to know which
way out of that window leads to a far goal it asks a coarse field computed here. A block is
traversible when any of its cells is, after inflation (which already makes every wall a band at
least two blocks thick, so nothing leaks through, and keeps every door that a robot fits through
open). Blocks are cached per map tile and recomputed only for tiles whose data (or a neighbour's,
which the inflation can reach) changed since, so a refresh costs what changed plus one coarse
march over the explored area at 1/factor^2 of its cells.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from edge.decision.planner import block_any, distance_field, traversible_map
from edge.decision.shared_map import MapCrop, SharedMap
from edge.mapping.tiles import Rect, TileStore, grow, intersect


@dataclass(frozen=True)
class CoarseField:
    """Distance (in cells) to a goal on blocks of ``factor`` cells over lattice ``rect``."""

    key: bytes
    rect: Rect
    factor: int
    field: np.ndarray
    made_at: int

    def sample(self, rect: Rect) -> np.ndarray:
        """The field on every cell of lattice ``rect`` (inf outside the field's rect)."""
        f = self.factor
        out = np.full((rect[1] - rect[0], rect[3] - rect[2]), np.inf)
        ov = intersect(rect, self.rect)
        if ov is None:
            return out
        b0, b1 = (ov[0] - self.rect[0]) // f, (ov[1] - 1 - self.rect[0]) // f + 1
        d0, d1 = (ov[2] - self.rect[2]) // f, (ov[3] - 1 - self.rect[2]) // f + 1
        blocks = np.repeat(np.repeat(self.field[b0:b1, d0:d1], f, axis=0), f, axis=1)
        rs, cs = ov[0] - (self.rect[0] + b0 * f), ov[2] - (self.rect[2] + d0 * f)
        out[ov[0] - rect[0] : ov[1] - rect[0], ov[2] - rect[2] : ov[3] - rect[2]] = blocks[
            rs : rs + ov[1] - ov[0], cs : cs + ov[3] - ov[2]
        ]
        return out


class CoarseTiles:
    """Per-tile coarse traversibility, cached by the versions of the tiles around each one."""

    def __init__(self, tile: int, factor: int, dilation: int):
        if tile % factor:
            raise ValueError(f"fmm.coarse_factor ({factor}) must divide map.tile_cells ({tile})")
        self.tile, self.factor, self.dilation = tile, factor, dilation
        self._cache: dict[tuple[int, int], tuple[tuple, np.ndarray]] = {}
        self.recomputed = 0  # tiles recomputed (for tests and benchmarks)

    def field(
        self,
        shared: SharedMap,
        region: Rect,
        obstacles: Callable[[MapCrop], np.ndarray],
        own: list[TileStore],
        goal: tuple[np.ndarray, np.ndarray],
        key: bytes,
        step: int,
    ) -> CoarseField:
        """Coarse distances to the lattice ``goal`` cells over the tiles covering ``region``.
        ``own``: stores of the agent's own obstacles (collision marks), part of each signature."""
        t, f = self.tile, self.factor
        tr0, tr1 = region[0] // t, (region[1] - 1) // t + 1
        tc0, tc1 = region[2] // t, (region[3] - 1) // t + 1
        k = t // f
        coarse = np.ones(((tr1 - tr0) * k, (tc1 - tc0) * k), dtype=bool)
        stores = [s.stores["occupancy"] for s in shared.sources] + list(own)
        for tr in range(tr0, tr1):
            for tc in range(tc0, tc1):
                sig = tuple(
                    max(s.versions.get((tr + a, tc + b), 0) for a in (-1, 0, 1) for b in (-1, 0, 1))
                    for s in stores
                )
                hit = self._cache.get((tr, tc))
                if hit is None or hit[0] != sig:
                    hit = (sig, self._tile_blocks(shared, (tr, tc), obstacles, any(sig)))
                    self._cache[(tr, tc)] = hit
                coarse[(tr - tr0) * k : (tr - tr0 + 1) * k, (tc - tc0) * k : (tc - tc0 + 1) * k] = hit[1]
        rect = (tr0 * t, tr1 * t, tc0 * t, tc1 * t)
        target = np.zeros_like(coarse)
        rows, cols = goal
        inside = (rows >= rect[0]) & (rows < rect[1]) & (cols >= rect[2]) & (cols < rect[3])
        target[(rows[inside] - rect[0]) // f, (cols[inside] - rect[2]) // f] = True
        target &= coarse
        return CoarseField(key, rect, f, distance_field(coarse, target, coarse) * f, step)

    def _tile_blocks(self, shared: SharedMap, key, obstacles, known: bool) -> np.ndarray:
        t, f = self.tile, self.factor
        rect = (key[0] * t, key[0] * t + t, key[1] * t, key[1] * t + t)
        if not known:  # nothing mapped around it: unknown space, free for exploration
            crop = shared.crop(rect)
            return block_any(~crop.outside, f)
        self.recomputed += 1
        m = self.dilation + 1
        crop = shared.crop(grow(rect, m))
        trav = traversible_map(obstacles(crop), crop.explored, self.dilation, True, crop.visited)
        return block_any(trav[m:-m, m:-m], f)


def _neighbourhood_versions(store: TileStore, tr0: int, tr1: int, tc0: int, tc1: int) -> np.ndarray:
    """(tr1 - tr0, tc1 - tc0) int64: the newest version among each tile and its neighbours."""
    v = np.zeros((tr1 - tr0 + 2, tc1 - tc0 + 2), dtype=np.int64)
    for (tr, tc), ver in store.versions.items():
        if tr0 - 1 <= tr <= tr1 and tc0 - 1 <= tc <= tc1:
            v[tr - tr0 + 1, tc - tc0 + 1] = ver
    h, w = tr1 - tr0, tc1 - tc0
    return np.max([v[a : a + h, b : b + w] for a in range(3) for b in range(3)], axis=0)
