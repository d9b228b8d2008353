"""The mapping layer: log-odds occupancy, the Gaussian Bayesian Value Map, the GoalProjector."""

from edge.mapping.goal_projector import GoalDetection, GoalProjector
from edge.mapping.mapper import Mapper, MappingReport
from edge.mapping.occupancy import OccupancyGrid, fuse_occupancy
from edge.mapping.value_map import ValueMap, fuse, fuse_value_maps, ucb

__all__ = [
    "GoalDetection",
    "GoalProjector",
    "Mapper",
    "MappingReport",
    "OccupancyGrid",
    "ValueMap",
    "fuse",
    "fuse_occupancy",
    "fuse_value_maps",
    "ucb",
]
