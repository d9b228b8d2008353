"""Map layers stored in fixed-size square tiles keyed by lattice coordinates: a map without edges.

Why tiles rather than a window that re-centres and grows: a tile's key is a lattice coordinate,
so no cell ever moves and nothing is copied when the map extends (a growing window copies the
whole map each time and shifts every index the decision layer holds); only observed tiles exist,
so memory follows the explored area, not the bounding box of the trajectory; and a tile is the
natural unit of change for checkpoints and for a team's map deltas. Each write stamps the tiles it
changed with the store's version clock, so "tiles changed since version v" is one pass over the
keys, and a peer's tile replaces the last one received from that peer (idempotent fusion).

A dense view of any rectangle is assembled on demand (``read``), filled with each layer's prior
where no tile exists; the algorithms above work on such dense crops and write back (``write``).
Cells outside the configured hard limit are never stored: reads return the prior there, writes
drop them.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

Rect = tuple[int, int, int, int]  # lattice r0, r1, c0, c1 (end-exclusive)
Key = tuple[int, int]  # (tile row, tile column)


class Clock:
    """A version counter shared by the stores of one map, so one number says "changed since"."""

    def __init__(self, now: int = 0):
        self.now = now

    def tick(self) -> int:
        self.now += 1
        return self.now


@dataclass(frozen=True)
class Layer:
    dtype: type
    fill: float | bool


def union(a: Rect | None, b: Rect | None) -> Rect | None:
    if a is None:
        return b
    if b is None:
        return a
    return (min(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), max(a[3], b[3]))


def intersect(a: Rect, b: Rect) -> Rect | None:
    r0, r1, c0, c1 = max(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), min(a[3], b[3])
    return (r0, r1, c0, c1) if r0 < r1 and c0 < c1 else None


def grow(rect: Rect, margin: int) -> Rect:
    return (rect[0] - margin, rect[1] + margin, rect[2] - margin, rect[3] + margin)


def mask_bounds(mask: np.ndarray, r0: int = 0, c0: int = 0) -> Rect | None:
    """Lattice bounding box of the true cells of a window-shaped mask whose corner is (r0, c0)."""
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return (r0 + int(rows[0]), r0 + int(rows[-1]) + 1, c0 + int(cols[0]), c0 + int(cols[-1]) + 1)


class TileStore:
    """Named per-cell layers in ``tile`` x ``tile`` tiles; ``limit`` is the storable rectangle."""

    def __init__(self, tile: int, layers: Mapping[str, Layer], limit: Rect, clock: Clock | None = None):
        if tile < 1:
            raise ValueError(f"tile side must be >= 1 cell, got {tile}")
        self.tile = int(tile)
        self.layers = dict(layers)
        self.limit = limit
        self.tiles: dict[Key, dict[str, np.ndarray]] = {}
        self.versions: dict[Key, int] = {}  # the clock's value when the tile last changed
        self.clock = clock or Clock()

    @property
    def version(self) -> int:
        return self.clock.now

    # --- geometry ----------------------------------------------------------------------------

    def tile_rect(self, key: Key) -> Rect:
        t = self.tile
        return (key[0] * t, key[0] * t + t, key[1] * t, key[1] * t + t)

    def keys_over(self, rect: Rect) -> Iterable[Key]:
        t = self.tile
        r0, r1, c0, c1 = rect
        for tr in range(r0 // t, (r1 - 1) // t + 1):
            for tc in range(c0 // t, (c1 - 1) // t + 1):
                yield (tr, tc)

    def _new_tile(self) -> dict[str, np.ndarray]:
        t = self.tile
        return {n: np.full((t, t), lay.fill, dtype=lay.dtype) for n, lay in self.layers.items()}

    # --- dense access ------------------------------------------------------------------------

    def _spans(self, lo: int, hi: int, origin: int) -> list[tuple[int, slice, slice]]:
        """Along one axis, for lattice [lo, hi): (tile index, slice in the tile, slice in a window
        whose first cell is ``origin``)."""
        t = self.tile
        out = []
        k = lo // t
        while k * t < hi:
            a, b = max(lo, k * t), min(hi, k * t + t)
            out.append((k, slice(a - k * t, b - k * t), slice(a - origin, b - origin)))
            k += 1
        return out

    def read(self, rect: Rect, names: Iterable[str] | None = None) -> dict[str, np.ndarray]:
        """Dense copies of ``names`` (default: all layers) over ``rect``; the fill where no tile is."""
        names = list(self.layers) if names is None else list(names)
        r0, r1, c0, c1 = rect
        out = {n: np.full((r1 - r0, c1 - c0), self.layers[n].fill, dtype=self.layers[n].dtype) for n in names}
        if r1 <= r0 or c1 <= c0 or not self.tiles:
            return out
        cols = self._spans(c0, c1, c0)
        tiles = self.tiles
        for tr, rs_t, rs_w in self._spans(r0, r1, r0):
            for tc, cs_t, cs_w in cols:
                tile = tiles.get((tr, tc))
                if tile is not None:
                    for n in names:
                        out[n][rs_w, cs_w] = tile[n][rs_t, cs_t]
        return out

    def write(self, rect: Rect, arrays: Mapping[str, np.ndarray], changed: np.ndarray | None = None) -> None:
        """Store window-shaped ``arrays`` over ``rect`` (as read, then modified).

        A tile that does not exist yet is allocated only where ``changed`` (default: everywhere)
        has a true cell inside the limit; tiles with a changed cell get a new version.
        """
        r0, _, c0, _ = rect
        clipped = intersect(rect, self.limit)
        if clipped is None:
            return
        rows = self._spans(clipped[0], clipped[1], r0)
        cols = self._spans(clipped[2], clipped[3], c0)
        if changed is None:
            touched = np.ones((len(rows), len(cols)), dtype=bool)
        else:
            # Which tiles hold a changed cell: block sums over the tile spans, in one pass.
            rs = np.array([w.start for _, _, w in rows])
            cs = np.array([w.start for _, _, w in cols])
            sub = changed[rows[0][2].start : rows[-1][2].stop, cols[0][2].start : cols[-1][2].stop]
            counts = np.add.reduceat(sub.astype(np.int32), rs - rs[0], axis=0)
            touched = np.add.reduceat(counts, cs - cs[0], axis=1) > 0
        stamp = None
        items = list(arrays.items())
        for i, (tr, rs_t, rs_w) in enumerate(rows):
            for j, (tc, cs_t, cs_w) in enumerate(cols):
                key = (tr, tc)
                tile = self.tiles.get(key)
                hit = bool(touched[i, j])
                if tile is None:
                    if not hit:
                        continue
                    tile = self.tiles[key] = self._new_tile()  # cells beyond the limit keep the fill
                for n, arr in items:
                    tile[n][rs_t, cs_t] = arr[rs_w, cs_w]
                if hit:
                    stamp = stamp or self.clock.tick()
                    self.versions[key] = stamp

    def clear(self) -> None:
        """Drop every tile (the clock moves on, so "changed since" readers notice)."""
        self.tiles.clear()
        self.versions.clear()
        self.clock.tick()

    # --- enumeration, deltas, state ----------------------------------------------------------

    def changed_since(self, version: int) -> list[Key]:
        """Keys of the tiles written after ``version`` (sorted, deterministic)."""
        return sorted(k for k, v in self.versions.items() if v > version)

    def bounds(self) -> Rect | None:
        """Lattice rectangle covered by the stored tiles."""
        if not self.tiles:
            return None
        keys = np.array(list(self.tiles), dtype=np.int64)
        t = self.tile
        return (
            int(keys[:, 0].min()) * t,
            int(keys[:, 0].max()) * t + t,
            int(keys[:, 1].min()) * t,
            int(keys[:, 1].max()) * t + t,
        )

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for tile in self.tiles.values() for a in tile.values())

    def export_tiles(self, keys: Iterable[Key] | None = None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """(keys (n, 2) int64, {layer: (n, tile, tile) array}) of the given (default: all) tiles."""
        keys = sorted(self.tiles) if keys is None else [k for k in keys if k in self.tiles]
        karr = np.array(keys, dtype=np.int64).reshape(-1, 2)
        layers = {
            n: (
                np.stack([self.tiles[k][n] for k in keys])
                if keys
                else np.zeros((0, self.tile, self.tile), dtype=lay.dtype)
            )
            for n, lay in self.layers.items()
        }
        return karr, layers

    def import_tiles(self, keys: np.ndarray, layers: Mapping[str, np.ndarray], where: str = "tiles") -> None:
        """Replace the given tiles (a checkpoint, or the latest tiles of one peer). Checks shapes,
        dtypes and finiteness first, so a bad input never half-applies."""
        keys = np.asarray(keys)
        if keys.ndim != 2 or keys.shape[1] != 2 or not np.issubdtype(keys.dtype, np.integer):
            raise ValueError(f"{where}: keys must be an (n, 2) integer array, got {keys.dtype} {keys.shape}")
        n = keys.shape[0]
        if set(layers) != set(self.layers):
            raise ValueError(f"{where}: layers {sorted(layers)} do not match {sorted(self.layers)}")
        for name, arr in layers.items():
            lay = self.layers[name]
            if arr.shape != (n, self.tile, self.tile):
                raise ValueError(
                    f"{where}: layer '{name}' has shape {arr.shape}, expected {(n, self.tile, self.tile)}"
                )
            if arr.dtype != np.dtype(lay.dtype):
                raise ValueError(
                    f"{where}: layer '{name}' has dtype {arr.dtype}, expected {np.dtype(lay.dtype)}"
                )
            if np.issubdtype(arr.dtype, np.floating) and not np.isfinite(arr).all():
                raise ValueError(f"{where}: layer '{name}' holds NaN or infinite values")
        for tr, tc in keys.tolist():
            if intersect(self.tile_rect((tr, tc)), self.limit) is None:
                raise ValueError(f"{where}: tile {(tr, tc)} lies beyond the map's hard limit")
        stamp = self.clock.tick() if n else None
        for i, (tr, tc) in enumerate(keys.tolist()):
            key = (int(tr), int(tc))
            self.tiles[key] = {name: np.array(arr[i]) for name, arr in layers.items()}
            self.versions[key] = stamp
