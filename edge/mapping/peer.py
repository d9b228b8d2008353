"""A peer's map as this robot knows it: the latest tile received for each tile key.

A receiver keeps one ``PeerMap`` per peer and replaces tiles as they arrive, so applying the same
delta twice, or deltas of different tiles in any order, gives the same map, and a peer that stops
talking leaves its tiles as last known. ``SharedMap`` fuses ``PeerMap``s with the agent's own
``Mapper`` exactly as the in-process team fuses mappers (the BVM prior counted once). Input is
untrusted: every delta is checked whole before any of it is applied.
"""

from __future__ import annotations

import numpy as np

from edge.config.schema import EdgeConfig
from edge.mapping.frame import MapGeometry
from edge.mapping.goal_projector import CandidateIndex
from edge.mapping.mapper import SHARED_LAYERS, TiledLayers
from edge.mapping.occupancy import LAYERS as OCCUPANCY_LAYERS
from edge.mapping.occupancy import explored_bounds
from edge.mapping.tiles import Clock, Layer, Rect, TileStore
from edge.mapping.value_map import value_layers


class PeerMap(TiledLayers):
    def __init__(self, cfg: EdgeConfig, peer: str = "peer"):
        self.cfg = cfg
        self.peer = peer
        self.geometry = MapGeometry.from_config(cfg.map)
        g, clock = self.geometry, Clock()
        self.stores = {
            "occupancy": TileStore(g.tile, OCCUPANCY_LAYERS, g.limit, clock),
            "value_map": TileStore(g.tile, value_layers(cfg.bvm), g.limit, clock),
            "goals": TileStore(g.tile, {"evidence": Layer(np.float32, 0.0)}, g.limit, clock),
        }
        self.candidates = CandidateIndex(self.stores["goals"], cfg.projector.map_threshold)
        self._bounds: Rect | None = None

    @property
    def bounds(self) -> Rect | None:
        return self._bounds

    def apply_tiles(self, keys: np.ndarray, layers: dict[str, np.ndarray]) -> None:
        """Store a delta (``Mapper.export_tiles`` layout). Raises ValueError naming the problem
        (wrong layers, shapes, dtypes, NaN, a variance that is not positive, a tile beyond the
        hard limit) without changing the map."""
        where = f"tiles from {self.peer}"
        if set(layers) - {"evidence"} != set(SHARED_LAYERS):
            wanted = sorted(SHARED_LAYERS)
            raise ValueError(f"{where}: layers {sorted(layers)} are not {wanted} (and optionally evidence)")
        var = np.asarray(layers["var"])
        if var.size and np.issubdtype(var.dtype, np.floating) and not (var[np.isfinite(var)] > 0).all():
            raise ValueError(f"{where}: layer 'var' holds a variance that is not positive")
        split = {
            "occupancy": {n: np.asarray(layers[n]) for n in OCCUPANCY_LAYERS},
            "value_map": {n: np.asarray(layers[n]) for n in ("mu", "var")},
        }
        if "evidence" in layers:
            ev = np.asarray(layers["evidence"])
            if ev.size and np.issubdtype(ev.dtype, np.floating) and not ((ev >= 0) & (ev <= 1)).all():
                raise ValueError(f"{where}: layer 'evidence' holds values outside [0, 1]")
            split["goals"] = {"evidence": ev}
        for name, arrays in split.items():
            s = self.stores[name]
            TileStore(s.tile, s.layers, s.limit).import_tiles(keys, arrays, where)
        for name, arrays in split.items():
            self.stores[name].import_tiles(keys, arrays, where)
        self._bounds = explored_bounds(self.stores["occupancy"])
