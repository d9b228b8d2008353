"""One agent's mapping layer: project a frame once, then update occupancy, value map and goal evidence.

The three layers live in tiles on one lattice and share one version clock, so the map can be
cropped anywhere (``window``), checkpointed (``export_state`` / ``import_state``: JSON metadata plus
plain arrays, no pickle), published as ``nav_msgs/OccupancyGrid`` over its explored bounding box
(``to_ros_occupancy``), and sent to peers as the tiles changed since a version (``changed_tiles``,
``export_tiles``; a receiver stores them in a ``PeerMap``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from edge.config.schema import EdgeConfig
from edge.geometry.grid import GridSpec, dilate_disk
from edge.geometry.intrinsics import Intrinsics
from edge.geometry.transforms import Pose2D
from edge.mapping.frame import FrameProjector, MapGeometry, ProjectedFrame
from edge.mapping.goal_projector import (
    CandidateIndex,
    GoalDetection,
    GoalProjector,
    Projection,
    SourceFrame,
    check_detection,
    evidence_confidence,
)
from edge.mapping.occupancy import OccupancyGrid, RosOccupancy
from edge.mapping.tiles import Clock, Key, Rect, TileStore, union
from edge.mapping.value_map import ValueMap

MAP_FORMAT = "anygoal-map/1"
STORES = ("occupancy", "value_map", "goals")
SHARED_LAYERS = ("logodds", "explored", "visited", "mu", "var")  # what a team shares per tile


@dataclass(frozen=True)
class MappingReport:
    """What the decision layer needs from one update."""

    projection_distance_m: float | None
    projections: tuple[Projection, ...]
    visible_cells: int
    # Other labelled detections (for the object memory), each with its verdict.
    others: tuple[tuple[GoalDetection, Projection], ...] = ()


@dataclass(frozen=True)
class MapWindow:
    """Every layer, dense, over one window of the lattice."""

    grid: GridSpec
    logodds: np.ndarray
    explored: np.ndarray
    visited: np.ndarray
    mu: np.ndarray
    var: np.ndarray
    evidence: np.ndarray


class TiledLayers:
    """What a map made of tiles offers the decision layer, whoever filled the tiles (this agent's
    mapper, or the tiles received from a peer)."""

    geometry: MapGeometry
    stores: dict[str, TileStore]

    @property
    def bounds(self) -> Rect | None:
        raise NotImplementedError

    def window(self, rect: Rect) -> MapWindow:
        occ = self.stores["occupancy"].read(rect)
        val = self.stores["value_map"].read(rect)
        ev = self.stores["goals"].read(rect)
        return MapWindow(
            self.geometry.window(rect),
            occ["logodds"],
            occ["explored"],
            occ["visited"],
            val["mu"],
            val["var"],
            ev["evidence"],
        )

    candidates: CandidateIndex

    def candidate_cells(self) -> tuple[np.ndarray, np.ndarray]:
        """Lattice cells of this map's goal candidates (evidence at or above the map threshold)."""
        return self.candidates.cells()

    @property
    def resident_bytes(self) -> int:
        """Bytes held by the map's tiles (what grows with the explored area)."""
        return sum(s.nbytes for s in self.stores.values())

    @property
    def n_tiles(self) -> int:
        return len(set().union(*(s.tiles for s in self.stores.values())))

    # --- team deltas -------------------------------------------------------------------------

    @property
    def version(self) -> int:
        return max(s.version for s in self.stores.values())

    def changed_tiles(self, since: int, evidence: bool = False) -> list[Key]:
        """Tiles whose occupancy or value map (and, with ``evidence``, goal evidence) changed
        after version ``since`` (sorted). ``version`` after a publication is the next ``since``."""
        keys = set(self.stores["occupancy"].changed_since(since))
        keys |= set(self.stores["value_map"].changed_since(since))
        if evidence:
            keys |= set(self.stores["goals"].changed_since(since))
        return sorted(keys)

    def export_tiles(
        self, keys: list[Key], evidence: bool = False
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """(keys (n, 2), {layer: (n, tile, tile)}) of the shared layers of ``keys``: log-odds,
        explored, visited, mu, var (and, with ``evidence``, the goal evidence, which the
        in-process team also shares); a tile one store lacks carries that store's prior."""
        t = self.geometry.tile
        names = (*SHARED_LAYERS, "evidence") if evidence else SHARED_LAYERS
        out: dict[str, list[np.ndarray]] = {n: [] for n in names}
        for key in keys:
            rect = (key[0] * t, key[0] * t + t, key[1] * t, key[1] * t + t)
            got = {**self.stores["occupancy"].read(rect), **self.stores["value_map"].read(rect)}
            if evidence:
                got.update(self.stores["goals"].read(rect))
            for n in names:
                out[n].append(got[n])
        karr = np.array(keys, dtype=np.int64).reshape(-1, 2)
        layers = {
            n: np.stack(v) if v else np.zeros((0, t, t), dtype=_dtype_of(self, n)) for n, v in out.items()
        }
        return karr, layers


def _dtype_of(m: TiledLayers, name: str):
    for s in m.stores.values():
        if name in s.layers:
            return s.layers[name].dtype
    raise KeyError(name)


class Mapper(TiledLayers):
    def __init__(self, cfg: EdgeConfig, intrinsics: Intrinsics | None = None):
        self.cfg = cfg
        self.geometry = MapGeometry.from_config(cfg.map)
        self.grid = self.geometry.lattice
        self.clock = Clock()
        self.projector = FrameProjector(cfg, intrinsics)
        self.occupancy = OccupancyGrid(self.geometry, cfg.occupancy, self.clock)
        self.value_map = ValueMap(self.geometry, cfg.bvm, self.clock)
        self.goals = GoalProjector(self.geometry, cfg.projector, self.clock)
        self.stores = {
            "occupancy": self.occupancy.store,
            "value_map": self.value_map.store,
            "goals": self.goals.store,
        }
        self.candidates = self.goals.candidates
        self.last_frame: ProjectedFrame | None = None

    @property
    def bounds(self) -> Rect | None:
        """Lattice bounding box of everything explored or stood on."""
        return self.occupancy.bounds

    def update(
        self,
        depth: np.ndarray,
        pose: Pose2D,
        relevance: float | None = None,
        detections: list[GoalDetection] | None = None,
        others: list[GoalDetection] | tuple[GoalDetection, ...] = (),
        detected_on: SourceFrame | None = None,
    ) -> MappingReport:
        """Integrate one depth frame taken at ``pose``.

        ``relevance``: the goal-relevance score of this view in [0, 1] (VLM, CLIP or oracle);
        None means no semantic signal, and the view is observed at the prior mean mu0, which
        leaves the mean neutral but still records coverage in the variance.
        ``detections``: goal masks from the detector; None when it did not run this frame.
        ``others``: detections of other objects, only checked and located (object memory).
        ``detected_on``: the older frame ``detections`` and ``others`` were computed on (an async
        detector's result), posed; they are projected with its depth at its pose, and evidence
        decays in its view. None: they are this frame's.
        """
        if relevance is not None and not 0.0 <= relevance <= 1.0:
            raise ValueError(f"relevance must be in [0, 1] or None, got {relevance!r}")
        if relevance is not None:  # a numpy scalar would promote the float32 map's arithmetic
            relevance = float(relevance)
        frame = self.projector.project(depth, pose)
        self.last_frame = frame
        touched = self.occupancy.integrate(frame, (pose, self.cfg.nav.robot_radius_m))
        seen_on, seen_touched = frame, touched  # the frame the detections were computed on
        if detected_on is not None and (detections is not None or others):
            seen_on, seen_touched = self._source_view(detected_on)
        strided = None
        if detections is not None:
            strided = [
                (self.projector.strided(np.asarray(d.mask, dtype=bool)), evidence_confidence(d))
                for d in detections
            ]
        projections = self.goals.update(seen_on, strided, seen_touched)
        # The view, then each accepted detection (Eq. 1 in that order), in one pass over the tiles.
        observations = [self._view_observation(frame, self.cfg.bvm.mu0 if relevance is None else relevance)]
        observations += [self._goal_observation(p) for p in projections if p.accepted]
        self.value_map.observe_many([o for o in observations if o is not None])
        if others:
            grid, exp = (
                (self.geometry.window(seen_touched[0]), seen_touched[1])
                if seen_touched is not None
                else (self.geometry.window((0, 0, 0, 0)), np.zeros((0, 0), dtype=bool))
            )
            located = tuple(
                (
                    d,
                    check_detection(
                        self.cfg.projector,
                        seen_on,
                        self.projector.strided(np.asarray(d.mask, dtype=bool)),
                        d.confidence,
                        exp,
                        grid,
                    ),
                )
                for d in others
            )
        else:
            located = ()
        return MappingReport(
            projection_distance_m=self.goals.projection_distance(pose),
            projections=tuple(projections),
            visible_cells=int(np.count_nonzero(frame.visible)),
            others=located,
        )

    def _source_view(self, src: SourceFrame) -> tuple[ProjectedFrame, tuple[Rect, np.ndarray] | None]:
        """The detections' own frame, projected at its own pose, and the explored layer over its
        view as the map holds it now (that frame itself may never have been mapped)."""
        if src.pose is None:
            raise ValueError(f"detections of the frame at {src.stamp!r} need that frame's pose")
        frame = self.projector.project(src.depth, src.pose)
        view = frame.view
        if view is None:
            return frame, None
        return frame, (view[0], self.occupancy.store.read(view[0], ("explored",))["explored"])

    def _view_observation(self, frame: ProjectedFrame, mu_obs: float):
        if not frame.visible.size:
            return None
        var_obs = np.clip(
            np.float32(1.0) - frame.cone_conf, np.float32(self.cfg.bvm.min_confidence), np.float32(1.0)
        )
        return frame.window, frame.visible, mu_obs, var_obs

    def _goal_observation(self, p: Projection):
        """The detection, as a confident observation, on its cells and their update radius."""
        r = self.cfg.bvm.update_radius_px
        r0, r1 = int(p.rows.min()) - r, int(p.rows.max()) + r + 1
        c0, c1 = int(p.cols.min()) - r, int(p.cols.max()) + r + 1
        mask = np.zeros((r1 - r0, c1 - c0), dtype=bool)
        mask[p.rows - r0, p.cols - c0] = True
        return (r0, r1, c0, c1), dilate_disk(mask, r), p.confidence, self.cfg.bvm.min_confidence

    def start_goal(self) -> None:
        """A new goal: goal evidence is per goal; occupancy and the value map persist."""
        self.goals.reset()

    # --- exports -----------------------------------------------------------------------------

    def to_ros_occupancy(self) -> RosOccupancy | None:
        """The explored bounding box as ``nav_msgs/OccupancyGrid`` content (None before any update)."""
        return self.occupancy.to_ros_occupancy()

    def export_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """(JSON-able metadata, named arrays) holding the whole lifelong map; ``import_state`` of a
        fresh mapper with the same map config restores it exactly. No pickle: arrays are plain
        numeric (e.g. for ``np.savez``), metadata is plain JSON."""
        meta: dict[str, Any] = {
            "format": MAP_FORMAT,
            "resolution_m": self.geometry.lattice.resolution,
            "tile_cells": self.geometry.tile,
            "limit": list(self.geometry.limit),
            "version": self.clock.now,
            "stores": {},
        }
        arrays: dict[str, np.ndarray] = {}
        for name, store in self.stores.items():
            keys, layers = store.export_tiles()
            meta["stores"][name] = {"tiles": int(keys.shape[0]), "layers": sorted(layers)}
            arrays[f"{name}.keys"] = keys
            for layer, arr in layers.items():
                arrays[f"{name}.{layer}"] = arr
        return meta, arrays

    def import_state(self, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        """Restore a map written by ``export_state``. Raises ValueError naming what does not match
        (format, resolution, tile size, a missing or malformed array) before changing anything."""
        where = "map state"
        if not isinstance(meta, dict) or meta.get("format") != MAP_FORMAT:
            got = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
            raise ValueError(f"{where}: format {got!r} is not {MAP_FORMAT!r}")
        res, tile = self.geometry.lattice.resolution, self.geometry.tile
        if not math.isclose(float(meta.get("resolution_m", -1)), res, rel_tol=1e-9):
            raise ValueError(
                f"{where}: written at map.resolution_m = {meta.get('resolution_m')!r}, this config has {res}"
            )
        if meta.get("tile_cells") != tile:
            raise ValueError(
                f"{where}: written with map.tile_cells = {meta.get('tile_cells')!r}, this config has {tile}"
            )
        staged = {}
        for name, store in self.stores.items():
            key_name = f"{name}.keys"
            if key_name not in arrays:
                raise ValueError(f"{where}: array '{key_name}' is missing")
            layers = {}
            for layer in store.layers:
                full = f"{name}.{layer}"
                if full not in arrays:
                    raise ValueError(f"{where}: array '{full}' is missing")
                layers[layer] = np.asarray(arrays[full])
            staged[name] = (np.asarray(arrays[key_name]), layers)
        # Validate everything on scratch stores first, so a bad checkpoint never half-applies.
        for name, (keys, layers) in staged.items():
            s = self.stores[name]
            TileStore(s.tile, s.layers, s.limit).import_tiles(keys, layers, f"{where} '{name}'")
        for name, (keys, layers) in staged.items():
            self.stores[name].clear()
            self.stores[name].import_tiles(keys, layers, f"{where} '{name}'")
        self.clock.now = max(self.clock.now, int(meta.get("version", 0)))
        self.occupancy.recompute_bounds()
        self.last_frame = None


def union_bounds(sources) -> Rect | None:
    out = None
    for s in sources:
        out = union(out, s.bounds)
    return out
