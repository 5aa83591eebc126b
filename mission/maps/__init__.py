"""3D maps in local NED metres: boxes and vertical cylinders, the grid function M of eq. 2-3."""

from mission.maps.generator import random_map
from mission.maps.grid import MOVES, N_MOVES, allowed_moves
from mission.maps.io import indoor_map, load_map, map_from_dict, map_to_dict, save_map
from mission.maps.model import Box, Cylinder, MapSpec, grid_function, validate

__all__ = [
    "MOVES",
    "N_MOVES",
    "Box",
    "Cylinder",
    "MapSpec",
    "allowed_moves",
    "grid_function",
    "indoor_map",
    "load_map",
    "map_from_dict",
    "map_to_dict",
    "random_map",
    "save_map",
    "validate",
]
